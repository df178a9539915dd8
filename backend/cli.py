"""The ``askloop`` command: serve the API, or evaluate agents in-process through the same service."""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

from pydantic import TypeAdapter, ValidationError

from askloop.backend.core.config import get_settings


@dataclass
class EvalSummary:
    agent: str
    env: str
    episodes: int
    successes: int
    mean_length: float
    actions_per_episode: float
    questions_per_episode: float
    mean_reward: float

    def line(self) -> str:
        return (
            f"{self.agent} on {self.env}: success {100 * self.successes / self.episodes:.1f}% "
            f"({self.successes}/{self.episodes}), mean length {self.mean_length:.1f} turns, "
            f"{self.actions_per_episode:.1f} actions and {self.questions_per_episode:.1f} questions per episode, "
            f"reward {self.mean_reward:.2f} per episode"
        )


def run_eval(*, agent_name: str, options: dict, episodes: int, seed: int, database_url: str, progress: bool = True) -> EvalSummary:
    """Run ``episodes`` seeded episodes of ``agent_name`` and store them; returns the summary."""
    return run_episodes(
        agent_name=agent_name,
        requests=[{**options, "seed": seed + number} for number in range(episodes)],
        database_url=database_url,
        progress=progress,
    )


def alfworld_game_requests(directory: Path, options: dict) -> list[dict]:
    """One episode request per ALFWorld game (``game.tw-pddl`` with ``traj_data.json`` beside it) under ``directory``."""
    requests = []
    for number, game in enumerate(sorted(directory.rglob("game.tw-pddl"))):
        traj = game.parent / "traj_data.json"
        alfworld_game = {"game": json.loads(game.read_text()), "traj_data": json.loads(traj.read_text()) if traj.exists() else None}
        requests.append({**options, "dialect": "alfworld-0.4", "alfworld_game": alfworld_game, "seed": number})
    if not requests:
        raise ValueError(f"no game.tw-pddl files under {directory}")
    return requests


def run_episodes(*, agent_name: str, requests: list[dict], database_url: str, progress: bool = True) -> EvalSummary:
    """Run one episode of ``agent_name`` per request body and store them; returns the summary."""
    from tqdm import tqdm

    from askloop.agents import make_agent
    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.core.migrate import upgrade_database
    from askloop.backend.schemas import EpisodeCreate
    from askloop.backend.services.episodes import EpisodeService

    upgrade_database(database_url)
    engine = make_engine(database_url)
    factory = make_session_factory(engine)
    service = EpisodeService()
    adapter = TypeAdapter(EpisodeCreate)
    lengths, actions, questions, rewards, successes = [], [], [], [], 0
    with factory() as session:
        for body in tqdm(requests, desc=agent_name, disable=not progress, file=sys.stderr):
            request = adapter.validate_python({**body, "agent": agent_name})
            episode, _ = service.create(session, request)
            agent = make_agent(agent_name)
            observation = episode.observation
            agent.reset(observation)
            kinds = []
            while True:
                result = service.step(session, episode.id, agent.act(observation))
                observation = result.observation
                kinds.append(result.kind)
                if result.done:
                    break
            successes += result.won
            lengths.append(len(kinds))
            actions.append(kinds.count("act"))
            questions.append(kinds.count("ask"))
            rewards.append(service.get(session, episode.id).total_reward)
    engine.dispose()
    return EvalSummary(
        agent=agent_name,
        env=requests[0]["env"],
        episodes=len(requests),
        successes=successes,
        mean_length=statistics.fmean(lengths),
        actions_per_episode=statistics.fmean(actions),
        questions_per_episode=statistics.fmean(questions),
        mean_reward=statistics.fmean(rewards),
    )


def _eval(args: argparse.Namespace) -> int:
    options: dict = {"env": args.env, "max_steps": args.max_steps}
    if args.env == "alfworld":
        options.update(variant=args.variant, split=args.split, dialect=args.dialect)
        if args.task_type:
            options["task_types"] = args.task_type
    else:
        options.update(task=args.task, params=dict(args.param or []))
    try:
        if args.alfworld_games:
            requests = alfworld_game_requests(Path(args.alfworld_games), options)
        else:
            requests = [{**options, "seed": args.seed + number} for number in range(args.episodes)]
        summary = run_episodes(
            agent_name=args.agent, requests=requests, database_url=get_settings().database_url, progress=not args.quiet
        )
    except (KeyError, ValidationError, ValueError) as error:
        print(f"askloop eval: {error}", file=sys.stderr)
        return 2
    print(summary.line())
    return 0


def _dataset(args: argparse.Namespace) -> int:
    from pathlib import Path

    from askloop.agents.dataset import collect, write_dataset

    trajectories = collect(episodes=args.episodes, seed=args.seed, noise=args.noise, variant=args.variant,
                           split=args.split, max_turns=args.max_steps)
    counts = write_dataset(trajectories, Path(args.out))
    print(", ".join(f"{count} {name}" for name, count in counts.items()) + f" written to {args.out}")
    return 0


def _audit(args: argparse.Namespace) -> int:
    from askloop.sim.household.audit import audit

    print(audit(rooms=args.rooms, questions=args.questions, seed=args.seed).line())
    return 0


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from askloop.backend.core.migrate import upgrade_database
    from askloop.backend.main import create_app

    settings = get_settings()
    upgrade_database(settings.database_url)
    host, port = args.host or settings.host, args.port or settings.port
    print(f"askloop serving on http://{host}:{port} (API docs at http://{host}:{port}/docs)", flush=True)
    uvicorn.run(create_app(settings), host=host, port=port, log_level="warning")
    return 0


def _param(text: str) -> tuple[str, int]:
    name, _, value = text.partition("=")
    return name, int(value)


def parser() -> argparse.ArgumentParser:
    root = argparse.ArgumentParser(prog="askloop", description=__doc__)
    commands = root.add_subparsers(dest="command", required=True)

    serve = commands.add_parser("serve", help="serve the API and pages")
    serve.add_argument("--host")
    serve.add_argument("--port", type=int)
    serve.set_defaults(run=_serve)

    evaluate = commands.add_parser("eval", help="run seeded episodes of an agent and report its success")
    evaluate.add_argument("--env", choices=["alfworld", "arm"], default="alfworld")
    evaluate.add_argument("--agent", default="expert-asker")
    evaluate.add_argument("--episodes", type=int, default=50)
    evaluate.add_argument("--seed", type=int, default=0)
    evaluate.add_argument("--max-steps", type=int, default=50)
    evaluate.add_argument("--variant", default="standard", choices=["standard", "ambiguous", "multiround"])
    evaluate.add_argument("--split", default="train", choices=["train", "id", "ood"])
    evaluate.add_argument("--dialect", default="paper", choices=["paper", "alfworld-0.4"])
    evaluate.add_argument("--task-type", action="append", help="household task type (repeatable)")
    evaluate.add_argument("--alfworld-games", metavar="DIR",
                          help="play ALFWorld's own games (every game.tw-pddl under DIR) instead of generated rooms")
    evaluate.add_argument("--task", default="task1", help="arm task: task1, task2 or task3")
    evaluate.add_argument("--param", action="append", type=_param, help="arm task parameter, e.g. x=4")
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")
    evaluate.set_defaults(run=_eval)

    dataset = commands.add_parser("dataset", help="write noisy expert trajectories and the ABA-FT datasets D_QA, D_pi")
    dataset.add_argument("--out", required=True, help="directory for trajectories.jsonl, d_qa.jsonl, d_pi.jsonl")
    dataset.add_argument("--episodes", type=int, default=100)
    dataset.add_argument("--seed", type=int, default=0)
    dataset.add_argument("--noise", type=float, default=0.2, help="probability of a noisy action before a turn")
    dataset.add_argument("--variant", default="standard", choices=["standard", "ambiguous", "multiround"])
    dataset.add_argument("--split", default="train", choices=["train", "id", "ood"])
    dataset.add_argument("--max-steps", type=int, default=60)
    dataset.set_defaults(run=_dataset)

    audit = commands.add_parser("human-model-audit", help="score the human model's answers to the standard questions")
    audit.add_argument("--rooms", type=int, default=8)
    audit.add_argument("--questions", type=int, default=5)
    audit.add_argument("--seed", type=int, default=0)
    audit.set_defaults(run=_audit)
    return root


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = parser().parse_args(argv)
    sys.exit(args.run(args))
