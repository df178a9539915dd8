"""``askloop dataset``: noisy expert trajectories and the ABA-FT datasets D_QA and D_pi, written to files."""

from __future__ import annotations

import argparse

from askloop.backend.cli import arguments


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop dataset``, its options and its handler, to ``commands``."""
    dataset = commands.add_parser("dataset", help="write noisy expert trajectories and the ABA-FT datasets D_QA, D_pi")
    dataset.add_argument("--out", required=True, help="directory for trajectories.jsonl, d_qa.jsonl, d_pi.jsonl")
    dataset.add_argument("--episodes", type=arguments.count, default=100, help="how many rooms to play; default 100")
    dataset.add_argument("--seed", type=arguments.seed, default=0, help="the first room's seed; default 0")
    dataset.add_argument(
        "--noise", type=arguments.probability, default=0.2, help="probability of a noisy action before a turn"
    )
    dataset.add_argument(
        "--variant", default="standard", choices=["standard", "ambiguous", "multiround"], help="household variant"
    )
    dataset.add_argument("--split", default="train", choices=["train", "id", "ood"], help="household rooms")
    dataset.add_argument("--max-steps", type=arguments.count, default=60, help="turns an episode may take; default 60")
    dataset.set_defaults(handler=dataset_command)


def dataset_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from askloop.agents.dataset import collect, write_dataset

    trajectories = collect(
        episodes=args.episodes,
        seed=args.seed,
        noise=args.noise,
        variant=args.variant,
        split=args.split,
        max_turns=args.max_steps,
    )
    counts = write_dataset(trajectories, Path(args.out))
    print(", ".join(f"{count} {name}" for name, count in counts.items()) + f" written to {args.out}")
    return 0
