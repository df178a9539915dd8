"""``askloop eval``: an agent plays seeded episodes in-process (``services.evaluation``), or as a run on a server."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from askloop.backend.cli import arguments, remote
from askloop.backend.core.config import get_settings
from askloop.sim.household.layout import TASK_TYPES

if TYPE_CHECKING:
    from askloop.backend.services.evaluation import EvalSummary


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop eval``, its options and its handler, to ``commands``."""
    evaluate = commands.add_parser("eval", help="run seeded episodes of an agent, store them and report its success")
    evaluate.add_argument(
        "--env",
        choices=["alfworld", "arm", "open"],
        default="alfworld",
        help="the world: alfworld (the household, as ALFWorld's), arm (the tabletop arm) or open (a person carries out "
        "the actions; with --server and --instruction); default alfworld",
    )
    evaluate.add_argument(
        "--agent",
        default="expert-asker",
        metavar="NAME|MODULE:CLASS",
        help="a registered or installed agent (aba, react, expert-asker, ...; default expert-asker), or a class of "
        "your own: my_agent:Fetcher (a module beside you) or path/to/my_agent.py:Fetcher",
    )
    evaluate.add_argument(
        "--agent-option",
        action="append",
        type=arguments.agent_option,
        metavar="KEY=VALUE",
        help="an option of the agent (repeatable), e.g. recall=true; values are JSON or text",
    )
    evaluate.add_argument(
        "--episodes", type=arguments.count, default=50, help="how many episodes (rooms) to play; default 50"
    )
    evaluate.add_argument(
        "--seed", type=arguments.seed, default=0, help="the first room's seed; the others follow it; default 0"
    )
    evaluate.add_argument("--max-steps", type=arguments.count, default=50, help="turns an episode may take; default 50")
    evaluate.add_argument(
        "--variant",
        default="standard",
        choices=["standard", "ambiguous", "multiround"],
        help="household variant: standard, ambiguous (several of an object) or multiround (tasks in a row)",
    )
    evaluate.add_argument(
        "--split", default="train", choices=["train", "id", "ood"], help="household rooms: train, id or ood"
    )
    evaluate.add_argument(
        "--dialect",
        default="paper",
        choices=["paper", "alfworld-0.4"],
        help="household commands as the paper writes them, or as alfworld 0.4 does",
    )
    evaluate.add_argument(
        "--human-facts",
        default="initial",
        choices=["initial", "current"],
        help="what the human model reads: the room's initial placement (the paper's; default) or where things are now",
    )
    evaluate.add_argument(
        "--task-type",
        action="append",
        choices=TASK_TYPES,
        metavar="TYPE",
        help=f"household task type (repeatable): {', '.join(TASK_TYPES)}",
    )
    evaluate.add_argument(
        "--alfworld-games",
        metavar="DIR",
        help="play ALFWorld's own games (every game.tw-pddl under DIR) instead of generated rooms",
    )
    evaluate.add_argument("--task", default="task1", choices=["task1", "task2", "task3"], help="arm task")
    evaluate.add_argument("--param", action="append", type=arguments.param, help="arm task parameter, e.g. x=4")
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")
    remote.add_server_options(evaluate, "start the run on this askloop server (POST /api/runs) instead of in-process")
    evaluate.add_argument(
        "--resume",
        metavar="RUN",
        help="with --server: play a paused, failed or cancelled run again (its unfinished episodes; the finished kept)",
    )
    evaluate.add_argument(
        "--seeds",
        type=arguments.seed_list,
        help="with --server: the agent's seeds, e.g. 0,1,2 (each room is played per seed)",
    )
    evaluate.add_argument(
        "--answerer",
        choices=["model", "volunteer", "volunteer_then_model"],
        help="who answers the agent's questions: the human model (default), or with --server the volunteers "
        "(volunteer_then_model: the human model after --answer-timeout-s)",
    )
    evaluate.add_argument(
        "--answer-timeout-s", type=arguments.count, help="with volunteer_then_model: seconds before the model answers"
    )
    evaluate.add_argument(
        "--max-active", type=arguments.count, help="with volunteers: the most episodes played at once"
    )
    evaluate.add_argument(
        "--instruction",
        action="append",
        metavar="TEXT",
        help="with --env open: a task for the person, as they would be told it (repeatable: one episode each)",
    )
    evaluate.set_defaults(handler=eval_command)


def eval_command(args: argparse.Namespace) -> int:
    from askloop.agents import UnknownAgentError, check_plays, load_agent_class
    from askloop.backend.services.evaluation import EvalStoppedError, alfworld_game_requests, run_episodes

    options: dict = {"env": args.env, "max_steps": args.max_steps}
    if args.env == "alfworld":
        options.update(variant=args.variant, split=args.split, dialect=args.dialect, human_facts=args.human_facts)
        if args.task_type:
            options["task_types"] = args.task_type
    elif args.env == "arm":
        options.update(task=args.task, params=dict(args.param or []))
    people = {"answerer": args.answerer, "answer_timeout_s": args.answer_timeout_s, "max_active": args.max_active}
    options.update({key: value for key, value in people.items() if value is not None})
    if args.server:
        return _eval_on_server(args, options)
    if args.resume:
        print("askloop eval: --resume needs --server (it resumes a run there)", file=sys.stderr)
        return 2
    if args.env == "open" or args.answerer not in (None, "model"):
        print("askloop eval: people answer a run on a server: give --server", file=sys.stderr)
        return 2
    if ":" in args.agent:
        try:
            args.agent = load_agent_class(args.agent)
        except ValueError as error:
            print(f"askloop eval: {error}", file=sys.stderr)
            return 2
    if args.seeds:
        print("askloop eval: --seeds needs --server (a run's agent seeds)", file=sys.stderr)
        return 2
    try:
        check_plays(args.agent, args.env)
        if args.alfworld_games:
            requests = alfworld_game_requests(Path(args.alfworld_games), options)
        else:
            requests = [{**options, "seed": args.seed + number} for number in range(args.episodes)]
        summary = run_episodes(
            agent_name=args.agent,
            requests=requests,
            database_url=get_settings().database_url,
            progress=not args.quiet,
            agent_options=dict(args.agent_option or []),
        )
    except ValidationError as error:
        print(f"askloop eval: {arguments.one_line(error)}", file=sys.stderr)
        return 2
    except UnknownAgentError as error:
        print(
            f"askloop eval: {error}; or a class of your own, as module:Class or path/to/file.py:Class", file=sys.stderr
        )
        return 2
    except ValueError as error:
        print(f"askloop eval: {error}", file=sys.stderr)
        return 2
    except EvalStoppedError as error:
        print(f"askloop eval: {error}", file=sys.stderr)
        return 1
    print(summary.line())
    print(summary.stored())
    return 0


def _eval_on_server(args: argparse.Namespace, options: dict[str, Any]) -> int:
    """Start a run on the server (``POST /api/runs``), or resume one (``POST /api/runs/{id}/resume``), show its
    progress, and print its summary."""
    import time
    from urllib.parse import quote

    import httpx
    from tqdm import tqdm

    from askloop.agents.rest_episode import post_retried

    if args.alfworld_games or ":" in args.agent:
        what = "--alfworld-games" if args.alfworld_games else "a class of your own (--agent MODULE:CLASS)"
        print(
            f"askloop eval: {what} plays locally; a server never reads files or imports modules a caller names",
            file=sys.stderr,
        )
        return 2
    rooms = (
        {"tasks": args.instruction or []}
        if args.env == "open"
        else {"rooms": list(range(args.seed, args.seed + args.episodes))}
    )
    body = {
        **options,
        **rooms,
        "agent": {"name": args.agent, **dict(args.agent_option or [])},
        "seeds": args.seeds or [0],
    }
    try:
        with remote.server_client(args) as client:
            if args.resume:
                resumed = client.post(f"/api/runs/{quote(args.resume, safe='')}/resume")
                if resumed.status_code != 200:
                    print(
                        f"askloop eval: the server did not resume the run: {remote.refusal(resumed)}", file=sys.stderr
                    )
                    return 2
                run = resumed.json()
                run_id, total = args.resume, run["progress"]["total"]
                args.agent, args.env = run["agent"].get("name", args.agent), run["episode"]["env"]
            else:
                created = post_retried(client, "/api/runs", body)  # with a key: a lost reply starts no second run
                if created.status_code != 202:
                    print(f"askloop eval: the server refused the run: {remote.refusal(created)}", file=sys.stderr)
                    return 2
                run_id, total = created.json()["id"], created.json()["episodes"]
            with tqdm(total=total, desc=f"run {run_id}", disable=args.quiet, file=sys.stderr) as bar:
                while True:
                    run = client.get(f"/api/runs/{run_id}").raise_for_status().json()
                    finished = run["progress"]["done"] + run["progress"]["failed"]
                    bar.update(finished - bar.n)
                    if run["status"] not in ("queued", "running", "paused"):
                        break
                    time.sleep(0.5)
    except httpx.HTTPError as error:
        print(f"askloop eval: {args.server}: {error}", file=sys.stderr)
        return 1
    results = run["results"] or {}
    if results.get("episodes"):
        print(_summary(args.agent, args.env, results).line())
    print(f"run {run_id} {run['status']}{': ' + run['error'] if run['error'] else ''} (GET /api/runs/{run_id})")
    return 0 if run["status"] == "done" else 1


def _summary(agent: str, env: str, results: dict[str, Any]) -> EvalSummary:
    from askloop.backend.services.evaluation import EvalSummary

    return EvalSummary(
        agent=agent,
        env=env,
        episodes=results["episodes"],
        successes=results["successes"],
        mean_length=results["mean_length"],
        actions_per_episode=results["actions_per_episode"],
        questions_per_episode=results["questions_per_episode"],
        mean_reward=results["mean_reward"],
        episode_ids=results["episode_ids"],
    )
