"""The ``askloop`` command: serve the API, evaluate agents in-process through the same service, manage API keys."""

from __future__ import annotations

import argparse
import gc
import json
import logging
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from pydantic import TypeAdapter, ValidationError

from askloop.backend.core.config import get_settings
from askloop.sim.household.layout import TASK_TYPES

if TYPE_CHECKING:
    import httpx

    from askloop.backend.schemas.worlds import WorldOptions
    from askloop.backend.services.results import Results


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
    episode_ids: list[str] = field(default_factory=list)
    """The episodes' public ids, in the order they were played."""

    def line(self) -> str:
        return (
            f"{self.agent} on {self.env}: success {100 * self.successes / self.episodes:.1f}% "
            f"({self.successes}/{self.episodes}), mean length {self.mean_length:.1f} turns, "
            f"{self.actions_per_episode:.1f} actions and {self.questions_per_episode:.1f} questions per episode, "
            f"reward {self.mean_reward:.2f} per episode"
        )

    def stored(self) -> str:
        """Where to find the episodes again: ``stored as episodes 3pK..., x9Q... (GET /api/episodes/{id})``."""
        return f"stored as episodes {', '.join(self.episode_ids)} (GET /api/episodes/{{id}})"


def run_eval(
    *,
    agent_name: str,
    options: dict,
    episodes: int,
    seed: int,
    database_url: str,
    progress: bool = True,
    agent_options: dict[str, Any] | None = None,
) -> EvalSummary:
    """Run ``episodes`` seeded episodes of ``agent_name`` and store them; returns the summary."""
    return run_episodes(
        agent_name=agent_name,
        requests=[{**options, "seed": seed + number} for number in range(episodes)],
        database_url=database_url,
        progress=progress,
        agent_options=agent_options,
    )


def alfworld_game_requests(directory: Path, options: dict) -> list[dict]:
    """One episode request per ALFWorld game (``game.tw-pddl`` with ``traj_data.json`` beside it) under ``directory``."""
    requests = []
    for number, game in enumerate(sorted(directory.rglob("game.tw-pddl"))):
        traj = game.parent / "traj_data.json"
        alfworld_game = {
            "game": json.loads(game.read_text()),
            "traj_data": json.loads(traj.read_text()) if traj.exists() else None,
        }
        requests.append({**options, "dialect": "alfworld-0.4", "alfworld_game": alfworld_game, "seed": number})
    if not requests:
        raise ValueError(f"no game.tw-pddl files under {directory}")
    return requests


class EvalStoppedError(RuntimeError):
    """An in-process evaluation stopped part way: the agent's endpoint failed for good."""


def run_episodes(
    *,
    agent_name: str,
    requests: list[dict],
    database_url: str,
    progress: bool = True,
    agent_options: dict[str, Any] | None = None,
) -> EvalSummary:
    """Run one episode of ``agent_name`` per request body and store them; returns the summary."""
    from tqdm import tqdm

    from askloop.agents import check_plays, make_agent, recorded_config, rollout
    from askloop.agents.llm_client import LLMCallError
    from askloop.agents.prompt_examples import rooms_in_prompt, rooms_in_prompt_error
    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.core.migrate import upgrade_database
    from askloop.backend.schemas import EpisodeCreate
    from askloop.backend.services.episodes import EpisodeService
    from askloop.backend.services.run_worker import PlayedEpisode
    from askloop.backend.services.store import close_episode

    adapter = TypeAdapter(EpisodeCreate)
    bodies = [adapter.validate_python({**body, "agent": agent_name}) for body in requests]
    for env in {body.env for body in bodies}:
        check_plays(agent_name, env)
    configs = [_agent_config(agent_name, body, agent_options or {}) for body in bodies]
    # refuse what cannot be played before storing anything: options the agent does not take, worlds that cannot be built,
    # rooms whose solution is in its prompt
    shown = []
    for body, config in zip(bodies, configs, strict=True):
        agent = make_agent(agent_name, **config)
        if body.seed is not None:  # else a room of its own (an ALFWorld game)
            shown += rooms_in_prompt(agent, body.model_dump(), [body.seed])
        body.build_world()
    if shown:
        raise ValueError(rooms_in_prompt_error(shown, bodies[0].env))
    upgrade_database(database_url)
    engine = make_engine(database_url)
    factory = make_session_factory(engine)
    service = EpisodeService()
    played, ids = [], []
    try:
        with factory() as session:
            for request, config in tqdm(
                list(zip(bodies, configs, strict=True)), desc=agent_name, disable=not progress, file=sys.stderr
            ):
                agent = make_agent(agent_name, **config)
                created = request.model_copy(update={"agent_config": recorded_config(agent)})
                episode, info = service.create(session, created)
                ids.append(episode.public_id)
                try:
                    played.append(
                        rollout(agent, PlayedEpisode(service, session, episode.id, episode.observation, info, agent))
                    )
                except LLMCallError as error:  # the episode ends where it stopped; those played stay stored
                    close_episode(session, episode.id, "abandoned")
                    raise EvalStoppedError(
                        f"the endpoint failed in episode {episode.public_id} (stored as abandoned), after "
                        f"{len(played)} played: {error}"
                    ) from error
    finally:
        engine.dispose()
    return EvalSummary(
        agent=agent_name,
        env=requests[0]["env"],
        episodes=len(requests),
        successes=sum(p.won for p in played),
        mean_length=statistics.fmean(len(p.turns) for p in played),
        actions_per_episode=statistics.fmean(p.count("act") for p in played),
        questions_per_episode=statistics.fmean(p.count("ask") for p in played),
        mean_reward=statistics.fmean(p.reward for p in played),
        episode_ids=ids,
    )


def _agent_config(agent_name: str, body: WorldOptions, agent_options: dict[str, Any]) -> dict[str, Any]:
    """The agent's options: the episode's settings it takes (``env``, ``variant``, ...) and ``agent_options``."""
    from askloop.agents import episode_config
    from askloop.backend.schemas.worlds import HouseholdEpisodeCreate

    variant = body.variant if isinstance(body, HouseholdEpisodeCreate) else "standard"
    settings = episode_config(agent_name, env=body.env, variant=variant, max_steps=body.max_steps)
    clashing = sorted(key for key in settings if key in agent_options)
    if clashing:
        raise ValueError(
            f"agent {agent_name!r} takes {', '.join(clashing)} from the episode; "
            f"set {', '.join('--' + key.replace('_', '-') for key in clashing)} instead of --agent-option"
        )
    return {**settings, **agent_options}


def _eval(args: argparse.Namespace) -> int:
    from askloop.agents import UnknownAgentError, check_plays

    options: dict = {"env": args.env, "max_steps": args.max_steps}
    if args.env == "alfworld":
        options.update(variant=args.variant, split=args.split, dialect=args.dialect)
        if args.task_type:
            options["task_types"] = args.task_type
    else:
        options.update(task=args.task, params=dict(args.param or []))
    if args.server:
        return _eval_on_server(args, options)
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
        print(f"askloop eval: {one_line(error)}", file=sys.stderr)
        return 2
    except (UnknownAgentError, ValueError) as error:
        print(f"askloop eval: {error}", file=sys.stderr)
        return 2
    except EvalStoppedError as error:
        print(f"askloop eval: {error}", file=sys.stderr)
        return 1
    print(summary.line())
    print(summary.stored())
    return 0


def _server_client(args: argparse.Namespace) -> httpx.Client:
    import os

    import httpx

    token = args.token or os.environ.get("ASKLOOP_TOKEN") or ""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=args.server.rstrip("/"), headers=headers, timeout=30)


def _refusal(response: httpx.Response) -> str:
    try:
        return str(response.json()["detail"])
    except (ValueError, KeyError, TypeError):
        return f"HTTP {response.status_code}: {response.text[:200]}"


def _eval_on_server(args: argparse.Namespace, options: dict[str, Any]) -> int:
    """Start a run on the server (``POST /api/runs``), show its progress, and print its summary."""
    import time

    import httpx
    from tqdm import tqdm

    if args.alfworld_games:
        print(
            "askloop eval: --alfworld-games plays locally; a server never reads files a caller names", file=sys.stderr
        )
        return 2
    body = {
        **options,
        "agent": {"name": args.agent, **dict(args.agent_option or [])},
        "rooms": list(range(args.seed, args.seed + args.episodes)),
        "seeds": args.seeds or [0],
    }
    try:
        with _server_client(args) as client:
            created = client.post("/api/runs", json=body)
            if created.status_code != 202:
                print(f"askloop eval: the server refused the run: {_refusal(created)}", file=sys.stderr)
                return 2
            run_id, total = created.json()["id"], created.json()["episodes"]
            with tqdm(total=total, desc=f"run {run_id}", disable=args.quiet, file=sys.stderr) as bar:
                while True:
                    run = client.get(f"/api/runs/{run_id}").raise_for_status().json()
                    finished = run["progress"]["done"] + run["progress"]["failed"]
                    bar.update(finished - bar.n)
                    if run["status"] not in ("queued", "running"):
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


def _read_runs(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[tuple[str, Results]]]:
    """Each run as ``GET /api/runs/{id}`` gives it, with its results so far, and the paper's tables: over all the
    runs' episodes at once from the database, or each run's from ``--server``."""
    from askloop.backend.services.results import Results

    if args.server:
        with _server_client(args) as client:
            runs = []
            for run_id in args.run_ids:
                response = client.get(f"/api/runs/{run_id}")
                if response.status_code != 200:
                    raise ValueError(f"run {run_id}: {_refusal(response)}")
                run = response.json()
                run["results"] = client.get(f"/api/runs/{run_id}/results").raise_for_status().json()
                runs.append(run)
        return runs, [(f"run {run['id']}", Results.model_validate(run["results"]["tables"])) for run in runs]
    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.services import runs as run_service
    from askloop.backend.services.results import results_of_episodes

    engine = make_engine(get_settings().database_url)
    try:
        with make_session_factory(engine)() as session:
            found = []
            for run_id in args.run_ids:
                try:
                    public = run_service.public(session, run_service.get(session, run_id))
                except run_service.RunNotFoundError as error:
                    raise ValueError(str(error)) from None
                found.append({**public.model_dump(mode="json"), "results": run_service.results(session, run_id)})
            episodes = [episode for run_id in args.run_ids for episode in run_service.episode_rows(session, run_id)]
            title = f"run{'s' if len(found) > 1 else ''} {', '.join(args.run_ids)}"
            return found, [(title, results_of_episodes(session, episodes))]
    finally:
        engine.dispose()


def _report(args: argparse.Namespace) -> int:
    """A summary row per run, then the paper's tables (Markdown); ``--csv`` writes those tables, ``--png`` their charts."""
    import httpx

    from askloop.backend.services.results import charts, to_csv, to_markdown
    from askloop.backend.services.runs import SUMMARY_COLUMNS, summary_row

    try:
        runs, tables = _read_runs(args)
    except (ValueError, httpx.HTTPError) as error:
        print(f"askloop report: {error}", file=sys.stderr)
        return 2
    print("| " + " | ".join(SUMMARY_COLUMNS) + " |")
    print("|" + "---|" * len(SUMMARY_COLUMNS))
    for run in runs:
        print("| " + " | ".join(summary_row(run)) + " |")
    for title, results in tables:
        print(f"\n## {title}\n\n{to_markdown(results)}")
    if args.csv:
        written = [to_csv(results).splitlines() for _, results in tables]
        Path(args.csv).write_text("\n".join(written[0][:1] + [row for rows in written for row in rows[1:]]) + "\n")
    if args.png:
        directory = Path(args.png)
        directory.mkdir(parents=True, exist_ok=True)
        for title, results in tables:
            prefix = "" if len(tables) == 1 else title.removeprefix("run ") + "-"
            for name, png in charts(results).items():
                (directory / f"{prefix}{name}").write_bytes(png)
    return 0


def _worker(args: argparse.Namespace) -> int:
    import signal
    import threading

    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.core.migrate import upgrade_database
    from askloop.backend.services.episodes import EpisodeService
    from askloop.backend.services.run_worker import RunWorker

    settings = get_settings()
    upgrade_database(settings.database_url)
    engine = make_engine(settings.database_url)
    worker = RunWorker(
        make_session_factory(engine),
        EpisodeService(idle_s=settings.idle_episode_s),
        concurrency=args.concurrency or settings.run_concurrency or 1,
        lease_s=settings.run_lease_s,
    )
    print(f"askloop worker {worker.name}: playing up to {worker.concurrency} episodes at once", flush=True)
    if args.until_idle:
        worker.serve(until_idle=True)
    else:
        stopping = threading.Event()
        for signum in (signal.SIGTERM, signal.SIGINT):
            signal.signal(signum, lambda *_: stopping.set())
        worker.start()
        stopping.wait()
    worker.stop()
    engine.dispose()
    return 0


def one_line(error: ValidationError) -> str:
    """A pydantic error as one line: ``params.x: Input should be a valid integer``."""

    def where(loc: tuple[int | str, ...]) -> str:
        return ".".join(str(part) for part in loc[1:] or loc if part != "[key]")  # loc[0] is the env tag

    return "; ".join(f"{where(problem['loc'])}: {problem['msg']}" for problem in error.errors())


def _dataset(args: argparse.Namespace) -> int:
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


def _audit(args: argparse.Namespace) -> int:
    from askloop.sim.household.audit import audit

    print(audit(rooms=args.rooms, questions=args.questions, seed=args.seed).line())
    return 0


def _export(args: argparse.Namespace) -> int:
    from askloop.backend.core.db import make_engine
    from askloop.backend.services.episode_filters import EpisodeFilters
    from askloop.backend.services.exports import ExportError, export

    given = {name: getattr(args, name) for name in EpisodeFilters.model_fields if getattr(args, name) is not None}
    try:
        filters = EpisodeFilters.model_validate(given)
    except ValidationError as error:
        print(f"askloop export: {one_line(error)}", file=sys.stderr)
        return 2
    engine = make_engine(get_settings().database_url)
    try:
        for chunk in export(engine, args.table, args.format, filters):
            sys.stdout.buffer.write(chunk)
        sys.stdout.buffer.flush()
    except ExportError as error:
        print(f"askloop export: {error}", file=sys.stderr)
        return 2
    finally:
        engine.dispose()
    return 0


def _serve(args: argparse.Namespace) -> int:
    from askloop.backend.core.config import WeakTokenError, check_token_for_host, is_loopback, stored_token

    settings = get_settings()
    host, port = args.host or settings.host, args.port or settings.port
    made = False
    unset = "researcher_token" not in settings.model_fields_set or (not settings.researcher_token and is_loopback(host))
    if unset:  # none of the operator's: this server's own (beyond loopback an empty one is refused below)
        token, made = stored_token(settings.token_file)
        settings = settings.model_copy(update={"researcher_token": token})
    try:
        check_token_for_host(settings.researcher_token, host)
    except WeakTokenError as error:
        print(f"askloop serve: {error}", file=sys.stderr)
        return 2

    import uvicorn

    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.core.migrate import upgrade_database
    from askloop.backend.main import create_app
    from askloop.backend.services import invitations

    upgrade_database(settings.database_url)
    base = f"http://{host}:{port}"
    print(f"askloop serving on {base} (API docs at {base}/docs)", flush=True)
    if made:
        print(f"made a researcher token, kept in {settings.token_file} (owner-only)", flush=True)
    token = settings.researcher_token
    print(f"  play an episode:  {base}/?token={token}", flush=True)
    print(f"  review:           {base}/review (sign in with the researcher token)", flush=True)
    print(f"  the REST API:     curl -H 'Authorization: Bearer {token}' {base}/api/episodes", flush=True)
    if is_loopback(host):  # an invitation for trying the volunteer's page here; a study makes its own
        engine = make_engine(settings.database_url)
        with make_session_factory(engine)() as session:
            _, code = invitations.create(session)
        engine.dispose()
        print(f"  volunteer (local trials): {base}/volunteer?invite={code}", flush=True)
    app = create_app(settings)
    # What is loaded by now (some 250,000 objects: modules, routes, the worlds' data) lives as long as the process.
    # Frozen out of the garbage collector, it is not walked by each full collection, a pause of 100-200 ms for every
    # request in flight.
    gc.collect()
    gc.freeze()
    # uvloop (where it installs: not on Windows) and httptools, a C event loop and HTTP parser: less CPU per request
    # than asyncio and h11.
    # Without per-message compression: the messages are small, and compressing each cost more of the server's time than
    # anything else about a volunteer's socket.
    uvicorn.run(
        app, host=host, port=port, log_level="warning", loop="auto", http="httptools", ws_per_message_deflate=False
    )
    return 0


def _keys(args: argparse.Namespace) -> int:
    from askloop.backend.core import auth
    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.core.migrate import upgrade_database

    database_url = get_settings().database_url
    upgrade_database(database_url)
    engine = make_engine(database_url)
    try:
        with make_session_factory(engine)() as session:
            if args.action == "create":
                row, key = auth.create_key(session, args.name)
                print(f"evaluator key {row.id} ({row.name}); it is shown this once:\n{key}")
            elif args.action == "list":
                for row in auth.list_keys(session):
                    revoked = f"revoked {row.revoked_at:%Y-%m-%d %H:%M}" if row.revoked_at else "active"
                    print(f"{row.id}\t{row.name}\tcreated {row.created_at:%Y-%m-%d %H:%M}\t{revoked}")
            else:
                revoked_key = auth.revoke_key(session, args.key_id)
                if revoked_key is None:
                    print(f"askloop keys: there is no key {args.key_id}", file=sys.stderr)
                    return 2
                print(f"evaluator key {revoked_key.id} ({revoked_key.name}) is revoked")
    finally:
        engine.dispose()
    return 0


def _param(text: str) -> tuple[str, int]:
    name, _, value = text.partition("=")
    try:
        return name, int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected name=integer, like x=4, not {text!r}") from None


def _agent_option(text: str) -> tuple[str, Any]:
    """``key=value``; the value is read as JSON when it is JSON (``recall=true``, ``temperature=0.2``), else as text."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected key=value, like recall=true, not {text!r}")
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value


def _key_name(text: str) -> str:
    if not 1 <= len(text) <= 64 or not text.isprintable():
        raise argparse.ArgumentTypeError(f"a key's name is 1 to 64 printable characters, not {text!r}")
    return text


def _count(text: str, least: int = 1) -> int:
    try:
        number = int(text)
    except ValueError:
        number = least - 1
    if number < least:
        raise argparse.ArgumentTypeError(f"expected an integer of at least {least}, not {text!r}")
    return number


def _seed(text: str) -> int:
    return _count(text, least=0)


class _Parser(argparse.ArgumentParser):
    """A bad option gets one line naming the problem, not the usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def parser() -> argparse.ArgumentParser:
    root = _Parser(prog="askloop", description=__doc__)
    commands = root.add_subparsers(dest="command", required=True)

    serve = commands.add_parser("serve", help="serve the API and pages")
    serve.add_argument("--host")
    serve.add_argument("--port", type=_seed)
    serve.set_defaults(handler=_serve)

    keys = commands.add_parser("keys", help="evaluator API keys: create, list, revoke")
    key_actions = keys.add_subparsers(dest="action", required=True)
    create_key = key_actions.add_parser("create", help="make a key and print it (once)")
    create_key.add_argument("--name", required=True, type=_key_name, help="who holds the key")
    key_actions.add_parser("list", help="every key, without the keys themselves")
    revoke = key_actions.add_parser("revoke", help="refuse a key from now on")
    revoke.add_argument("key_id", type=_count, help="the key's id (askloop keys list)")
    keys.set_defaults(handler=_keys)

    evaluate = commands.add_parser("eval", help="run seeded episodes of an agent, store them and report its success")
    evaluate.add_argument("--env", choices=["alfworld", "arm"], default="alfworld")
    evaluate.add_argument("--agent", default="expert-asker")
    evaluate.add_argument(
        "--agent-option",
        action="append",
        type=_agent_option,
        metavar="KEY=VALUE",
        help="an option of the agent (repeatable), e.g. recall=true; values are JSON or text",
    )
    evaluate.add_argument("--episodes", type=_count, default=50)
    evaluate.add_argument("--seed", type=_seed, default=0)
    evaluate.add_argument("--max-steps", type=_count, default=50)
    evaluate.add_argument("--variant", default="standard", choices=["standard", "ambiguous", "multiround"])
    evaluate.add_argument("--split", default="train", choices=["train", "id", "ood"])
    evaluate.add_argument("--dialect", default="paper", choices=["paper", "alfworld-0.4"])
    evaluate.add_argument("--task-type", action="append", choices=TASK_TYPES, help="household task type (repeatable)")
    evaluate.add_argument(
        "--alfworld-games",
        metavar="DIR",
        help="play ALFWorld's own games (every game.tw-pddl under DIR) instead of generated rooms",
    )
    evaluate.add_argument("--task", default="task1", choices=["task1", "task2", "task3"], help="arm task")
    evaluate.add_argument("--param", action="append", type=_param, help="arm task parameter, e.g. x=4")
    evaluate.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_server_options(evaluate, "start the run on this askloop server (POST /api/runs) instead of in-process")
    evaluate.add_argument(
        "--seeds", type=_seed_list, help="with --server: the agent's seeds, e.g. 0,1,2 (each room is played per seed)"
    )
    evaluate.set_defaults(handler=_eval)

    report = commands.add_parser(
        "report", help="the results of evaluation runs: the paper's tables as Markdown (and CSV, PNG charts)"
    )
    report.add_argument("run_ids", nargs="+", metavar="RUN_ID")
    report.add_argument("--csv", metavar="FILE", help="also write the paper's tables as CSV")
    report.add_argument(
        "--png", metavar="DIR", help="also draw the paper's charts (success.png, multiround.png, arm.png)"
    )
    _add_server_options(report, "read the runs from this askloop server instead of the database")
    report.set_defaults(handler=_report)

    worker = commands.add_parser("worker", help="play the episodes of evaluation runs stored in the database")
    worker.add_argument("--concurrency", type=_count, help="episodes at once (default ASKLOOP_RUN_CONCURRENCY)")
    worker.add_argument("--until-idle", action="store_true", help="exit when no run has episodes left to play")
    worker.set_defaults(handler=_worker)

    dataset = commands.add_parser("dataset", help="write noisy expert trajectories and the ABA-FT datasets D_QA, D_pi")
    dataset.add_argument("--out", required=True, help="directory for trajectories.jsonl, d_qa.jsonl, d_pi.jsonl")
    dataset.add_argument("--episodes", type=_count, default=100)
    dataset.add_argument("--seed", type=_seed, default=0)
    dataset.add_argument("--noise", type=_probability, default=0.2, help="probability of a noisy action before a turn")
    dataset.add_argument("--variant", default="standard", choices=["standard", "ambiguous", "multiround"])
    dataset.add_argument("--split", default="train", choices=["train", "id", "ood"])
    dataset.add_argument("--max-steps", type=_count, default=60)
    dataset.set_defaults(handler=_dataset)

    audit = commands.add_parser(
        "human-model-audit",
        help="score the rule-based human model against the world's own facts, on questions phrased in many ways",
    )
    audit.add_argument("--rooms", type=_count, default=8)
    audit.add_argument("--questions", type=_count, default=5)
    audit.add_argument("--seed", type=_seed, default=0)
    audit.set_defaults(handler=_audit)

    from askloop.backend.services.episode_filters import EpisodeFilters
    from askloop.backend.services.exports import TABLES

    exporting = commands.add_parser(
        "export", help="write the rows of a table for the episodes the filters select to stdout (JSONL or CSV)"
    )
    exporting.add_argument("--table", required=True, choices=TABLES, help="aba-ft: the ABA-FT records (JSONL)")
    exporting.add_argument("--format", default="jsonl", choices=["jsonl", "csv"])
    for name, filter_field in EpisodeFilters.model_fields.items():
        exporting.add_argument(f"--{name.replace('_', '-')}", dest=name, help=filter_field.description)
    exporting.set_defaults(handler=_export)
    return root


def _add_server_options(command: argparse.ArgumentParser, server_help: str) -> None:
    command.add_argument("--server", metavar="URL", help=server_help)
    command.add_argument("--token", help="the server's researcher token (default: ASKLOOP_TOKEN)")


def _seed_list(text: str) -> list[int]:
    return [_seed(part.strip()) for part in text.split(",")]


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability from 0 to 1, not {text!r}")
    return value


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = parser().parse_args(argv)
    sys.exit(args.handler(args))
