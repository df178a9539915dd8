"""``askloop finetune``: ABA-FT, a LoRA adapter trained on the D_QA and D_pi that ``askloop dataset`` writes."""

from __future__ import annotations

import argparse
import sys

from askloop.backend.cli import arguments


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop finetune``, its options and its handler, to ``commands``."""
    finetune = commands.add_parser(
        "finetune", help="ABA-FT: train a LoRA adapter of a causal LM on D_QA and D_pi (the train extra)"
    )
    finetune.add_argument("--base", required=True, help="the base model: a Hugging Face model folder or hub name")
    finetune.add_argument("--data", required=True, help="the folder of d_qa.jsonl and d_pi.jsonl (askloop dataset)")
    finetune.add_argument("--out", required=True, help="the folder for the adapter, its tokenizer and finetune.json")
    finetune.add_argument("--rank", type=arguments.count, default=16, help="LoRA's rank; default 16, the paper's")
    finetune.add_argument("--epochs", type=arguments.count, default=1, help="passes over the records; default 1")
    finetune.add_argument("--lr", type=_learning_rate, default=1e-5, help="learning rate; default 1e-5, the paper's")
    finetune.add_argument("--max-steps", type=arguments.count, help="stop after this many steps (one record each)")
    finetune.add_argument("--seed", type=arguments.seed, default=0, help="LoRA's initialisation, dropout and order")
    finetune.add_argument(
        "--variant", default="standard", choices=["standard", "ambiguous", "multiround"], help="whose instruction"
    )
    finetune.add_argument(
        "--max-length", type=arguments.count, default=2048, help="tokens a record may take (its prompt's start goes)"
    )
    finetune.add_argument("--merge", action="store_true", help="also write the merged model to OUT/merged, to serve")
    finetune.set_defaults(handler=finetune_command)


def _learning_rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = 0.0
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"expected a learning rate between 0 and 1, like 1e-5, not {text!r}")
    return value


def finetune_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from askloop.agents.finetune import TrainExtraMissingError, TrainingDataError, finetune

    try:
        summary = finetune(
            base=args.base,
            data=Path(args.data),
            out=Path(args.out),
            rank=args.rank,
            epochs=args.epochs,
            lr=args.lr,
            max_steps=args.max_steps,
            seed=args.seed,
            variant=args.variant,
            max_length=args.max_length,
            merge=args.merge,
        )
    except (TrainExtraMissingError, TrainingDataError) as error:
        print(f"askloop finetune: {error}", file=sys.stderr)
        return 2
    trained = summary.records["d_qa"] + summary.records["d_pi"] - summary.records["d_pi_noise"]
    losses = f", loss {summary.losses[0]:.4f} -> {summary.losses[-1]:.4f}" if summary.losses else ""
    print(f"{summary.steps} steps on {trained} records{losses}; adapter in {args.out}")
    if summary.merged:
        print(f"merged model in {summary.merged}")
    return 0
