"""Evaluation runs: an agent played on many rooms under several seeds, by worker processes (``run_worker``).

Creating a run checks everything a worker would need before anything is stored: the agent exists
and plays the world, its options build it (an LLM agent's examples load, its key variable is set),
the world builds. The run stores the agent's configuration (``config()``, minus secrets), the
examples' hash and the code version. The SQL is in ``run_store``.
"""

from __future__ import annotations

import json
import secrets
import statistics
import subprocess
from collections.abc import Callable
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError
from sqlalchemy.orm import Session

from askloop.agents import AgentWorldError, UnknownAgentError, check_plays, episode_config, make_agent
from askloop.agents.prompt_examples import rooms_in_prompt, rooms_in_prompt_error
from askloop.backend.models import Run
from askloop.backend.schemas.runs import RunCreateBody, RunCreated, RunProgress, RunPublic, RunSettingsPublic
from askloop.backend.schemas.worlds import ArmEpisodeCreate, EpisodeCreate, HouseholdEpisodeCreate, WorldOptions
from askloop.backend.services.idempotency import Reply, RequestKey
from askloop.backend.services.result_answerers import answerer_label
from askloop.backend.services.results import Results, results_of_episodes
from askloop.backend.store import runs as run_store
from askloop.sim.arm.tasks import validate
from askloop.sim.errors import AskloopError

NOT_OVER_REST = {
    "client": "a client object cannot be sent as JSON",
    "examples": "the server reads no file a caller names; run askloop eval --agent-option examples=FILE locally",
}
_EPISODES = TypeAdapter(EpisodeCreate)


class RunNotFoundError(AskloopError, LookupError):
    status = 404

    def __init__(self, run_id: str) -> None:
        super().__init__(f"run {run_id!r} does not exist")


class InvalidRunError(AskloopError, ValueError):
    status = 422
    """The run cannot be played as asked; the message says why."""


class RunStatusError(AskloopError, RuntimeError):
    status = 409

    def __init__(self, run_id: str, status: str, doing: str, why: str) -> None:
        super().__init__(f"run {run_id!r} is {status}: there is nothing to {doing}, {why}")


class RunFinishedError(AskloopError, RuntimeError):
    status = 409

    def __init__(self, run_id: str, status: str) -> None:
        super().__init__(f"run {run_id!r} has ended ({status}); there is nothing to cancel")


@cache
def code_version() -> str:
    """askloop's version, and the git commit of the source when it runs from a checkout (``+dirty`` if edited)."""
    try:
        text = f"askloop {version('askloop')}"
    except PackageNotFoundError:
        text = "askloop (not installed)"
    source = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "-C", str(source), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=5
        )
        dirty = subprocess.run(
            ["git", "-C", str(source), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return text
    if commit.returncode != 0:
        return text
    return f"{text} {commit.stdout.strip()}{'+dirty' if dirty.stdout.strip() else ''}"


def episode_options(episode: dict[str, Any], room: int, agent: str | None) -> WorldOptions:
    """The options of one of a run's episodes: the run's episode body in room ``room`` (in the open world, the task at
    that position of its ``tasks``)."""
    body = {**episode, "seed": room, "agent": agent}
    if "tasks" in body:
        body["task"] = body.pop("tasks")[room]
    return _EPISODES.validate_python(body)


def agent_seed(name: str, seed: int) -> dict[str, Any]:
    """``{"seed": seed}`` for an agent that takes a seed (an LLM's sampling seed), else nothing."""
    return episode_config(name, seed=seed)


def prepare(body: RunCreateBody) -> tuple[Run, list[tuple[int, int]]]:
    """The run to store and its ``(room, seed)`` items; ``InvalidRunError`` if it cannot be played."""
    name, options = body.agent.name, body.agent.options()
    try:
        json.dumps(body.model_dump(), allow_nan=False)
    except ValueError:
        raise InvalidRunError("the request holds NaN or infinite numbers, which cannot be stored") from None
    try:
        check_plays(name, body.env)
    except (UnknownAgentError, AgentWorldError) as error:
        raise InvalidRunError(f"agent: {error}") from None
    for option, why in NOT_OVER_REST.items():
        if option in options:
            raise InvalidRunError(f"agent.{option}: {why}")
    episode = body.episode_body()
    rooms = body.room_list()
    try:
        first = episode_options(episode, rooms[0], name)
    except ValidationError as error:  # the run's fields are an episode's: this only fails if the two schemas drift
        raise InvalidRunError(str(error)) from None
    settings = episode_config(name, **first.agent_settings())
    from_run = sorted(key for key in [*settings, *agent_seed(name, 0)] if key in options)
    if from_run:
        raise InvalidRunError(
            f"agent {name!r} takes {', '.join(from_run)} from the run: set "
            f"{', '.join('seeds' if key == 'seed' else key for key in from_run)} beside agent, not inside it"
        )
    agent_options = {**settings, **options}
    try:
        first.build_world()
    except ValueError as error:
        raise InvalidRunError(str(error)) from None
    try:
        agent = make_agent(name, **agent_options)
    except (ValueError, TypeError) as error:  # ExamplesError, an unset key variable, an option of the wrong type...
        raise InvalidRunError(f"agent: {error}") from None
    if shown := rooms_in_prompt(agent, first.model_dump(), rooms):
        raise InvalidRunError(rooms_in_prompt_error(shown, first.env))
    config = agent.config() if callable(getattr(agent, "config", None)) else {"name": name, **agent_options}  # type: ignore[attr-defined]
    run = Run(
        id=secrets.token_hex(8),
        status="queued",
        agent_name=name,
        agent_config={**config, "seed": None} if agent_seed(name, 0) else config,
        agent_options=agent_options,
        episode=episode,
        rooms=rooms,
        seeds=list(body.seeds),
        examples_sha256=config.get("examples_sha256"),
        code_version=code_version(),
        max_active=body.max_active,
    )
    return run, [(room, seed) for seed in body.seeds for room in rooms]


def create(
    session: Session, body: RunCreateBody, owner_key_id: int | None = None, request: RequestKey | None = None
) -> Run:
    """Store a run (started by the evaluator key ``owner_key_id``, if given) and its items, with the reply to the
    request's ``Idempotency-Key`` if it had one (``created``)."""
    run, items = prepare(body)
    run.owner_key_id = owner_key_id
    reply = None if request is None else (lambda run: Reply(request, 202, created(run).model_dump_json()))
    return run_store.add_run(session, run, items, reply)


def created(run: Run) -> RunCreated:
    """The reply to the request that created the run."""
    return RunCreated(id=run.id, status=run.status, episodes=len(run.rooms) * len(run.seeds))


def get(session: Session, run_id: str, owner_key_id: int | None = None) -> Run:
    """The run; another evaluator's is "not found", like one that does not exist."""
    run = run_store.read_run(session, run_id)
    if run is None or (owner_key_id is not None and run.owner_key_id != owner_key_id):
        raise RunNotFoundError(run_id)
    return run


def page(session: Session, *, limit: int, offset: int) -> list[Run]:
    """A page of the runs, newest first."""
    return run_store.list_runs(session, limit=limit, offset=offset)


def progress(session: Session, run_id: str) -> dict[str, int]:
    """How many of the run's items are in each state (``claimed`` ones as ``running``), and the total."""
    return run_store.progress(session, run_id)


def progresses(session: Session, run_ids: list[str]) -> dict[str, dict[str, int]]:
    """``progress`` of each of these runs, in one query."""
    return run_store.progresses(session, run_ids)


def public(session: Session, run: Run) -> RunPublic:
    ended = run.status in ("done", "failed")
    return RunPublic(
        **RunSettingsPublic.of(run),
        id=run.id,
        status=run.status,
        agent=run.agent_config,
        progress=RunProgress(**run_store.progress(session, run.id)),
        created_at=run.created_at,
        started_at=run.started_at,
        ended_at=run.ended_at,
        results=results(session, run.id) if ended else None,
    )


def cancel(session: Session, run_id: str) -> Run:
    get(session, run_id)  # 404 first
    if not run_store.cancel(session, run_id):
        raise RunFinishedError(run_id, get(session, run_id).status)
    return get(session, run_id)


def pause(session: Session, run_id: str) -> Run:
    """Pause the run: it starts no new episode; those waiting for people go on waiting, and their answers still reach
    their agents."""
    run = get(session, run_id)
    if not run_store.pause(session, run_id):
        raise RunStatusError(run_id, run.status, "pause", "it is not playing")
    return get(session, run_id)


def resume(session: Session, run_id: str, reopening: Callable[[int], None] | None = None) -> Run:
    """Play a paused run again, or a failed or cancelled one: its unfinished episodes are played again, its finished
    ones kept. ``reopening``, given the number of episodes a failed or cancelled run queues anew, runs in the
    transaction that reopens it and may refuse it by raising (a quota's check: the run is not ended again)."""
    run = get(session, run_id)
    if run.status == "cancelled" and run_store.stopping(session, run_id):
        raise RunStatusError(run_id, run.status, "resume yet", "its episodes are still stopping: try again in a second")
    if run_store.resume(session, run_id):
        return get(session, run_id)
    if reopening is not None and run.status in ("failed", "cancelled"):
        reopening(run_store.reopened_items(session, run_id))
    if not run_store.reopen(session, run_id):
        raise RunStatusError(run_id, run.status, "resume", "it is not paused, failed or cancelled")
    return get(session, run_id)


def results(session: Session, run_id: str) -> dict[str, Any]:
    """The run's counts over its played episodes (overall, per seed, mean and std across seeds), and the paper's
    ``tables`` over them (``results.results_of_episodes``: success per task type, lengths, Multiround reward, arm)."""
    played = [item for item in run_store.played_items(session, run_id) if item.status == "done"]
    per_seed = []
    for seed in run_store.seeds(session, run_id):
        mine = [item for item in played if item.seed == seed]
        wins = sum(item.outcome == "won" for item in mine)
        per_seed.append(
            {"seed": seed, "episodes": len(mine), "successes": wins, "success_rate": wins / len(mine) if mine else None}
        )
    rates = [entry["success_rate"] for entry in per_seed if entry["success_rate"] is not None]
    wins = sum(item.outcome == "won" for item in played)

    def mean(values: list[float]) -> float | None:
        return statistics.fmean(values) if values else None

    return {
        "episodes": len(played),
        "failed": run_store.progress(session, run_id)["failed"],
        "successes": wins,
        "success_rate": wins / len(played) if played else None,
        "success_rate_mean": mean(rates),
        "success_rate_std": statistics.pstdev(rates) if rates else None,  # population, as every std reported
        "mean_reward": mean([item.reward for item in played]),
        "mean_length": mean([float(item.turns) for item in played]),
        "actions_per_episode": mean([float(item.actions) for item in played]),
        "questions_per_episode": mean([float(item.questions) for item in played]),
        "per_seed": per_seed,
        "episode_ids": [item.public_id for item in played],
        "tables": _paper_results(session, played).model_dump(mode="json"),
    }


def paper_results(session: Session, *run_ids: str) -> Results:
    """The paper's tables over the runs' played episodes together (one run's: as ``results()["tables"]`` has them),
    so that runs of the same agent answered by different answerers give rows side by side."""
    played = [item for run_id in run_ids for item in run_store.played_items(session, run_id) if item.status == "done"]
    return _paper_results(session, played)


def _paper_results(session: Session, played: list[run_store.PlayedItem]) -> Results:
    return results_of_episodes(session, [item.episode_id for item in played if item.episode_id is not None])


def world_label(episode: dict[str, Any]) -> str:
    """The world of a run's episodes (its episode body), with the defaults the body left out: ``alfworld/standard/id``,
    ``arm/task3 x=4, y=3``, ``arm/task1 x∈{3,4,5}`` (a parameter each room draws)."""
    options = episode_options(episode, 0, None)
    if isinstance(options, HouseholdEpisodeCreate):
        return f"{options.env}/{options.variant}/{options.split}"
    if isinstance(options, ArmEpisodeCreate):
        choices = validate(options.task, {str(key): value for key, value in options.params.items()})
        return f"{options.env}/{options.task} " + ", ".join(
            f"{key}={values[0]}" if len(values) == 1 else f"{key}∈{{{','.join(map(str, values))}}}"
            for key, values in sorted(choices.items())
        )
    return options.env


def answerer_of(episode: dict[str, Any]) -> str:
    """Who answers a run's questions (its episode body), as the results' tables name it (``model``,
    ``llm_model / gpt-4o``, ``volunteer_then_model / 60 s``)."""
    options = episode_options(episode, 0, None)
    return answerer_label(options.answerer, options.model_dump(mode="json"))


def model_of(agent_config: dict[str, Any]) -> str | None:
    """The model an LLM agent's configuration names (None for a scripted agent)."""
    endpoint = agent_config.get("endpoint")
    model = endpoint.get("model") if isinstance(endpoint, dict) else None
    return model if isinstance(model, str) else None


SUMMARY_COLUMNS = (
    "run",
    "agent",
    "answerer",
    "world",
    "episodes",
    "success",
    "success (mean ± std over seeds)",
    "reward",
    "length",
    "actions",
    "questions",
)


def summary_row(run: dict[str, Any]) -> list[str]:
    """A run's figures as text under ``SUMMARY_COLUMNS``, from ``GET /api/runs/{id}`` with ``results()`` in it."""
    results = run["results"]

    def number(value: float | None, digits: int = 2) -> str:
        return "" if value is None else f"{value:.{digits}f}"

    spread = (
        f"{100 * results['success_rate_mean']:.1f} ± {100 * results['success_rate_std']:.1f}%"
        if results["success_rate_mean"] is not None
        else ""
    )
    return [
        run["id"],
        run["agent"].get("name", ""),
        answerer_of(run["episode"]),
        world_label(run["episode"]),
        str(results["episodes"]),
        f"{results['successes']}/{results['episodes']}",
        spread,
        number(results["mean_reward"]),
        number(results["mean_length"], 1),
        number(results["actions_per_episode"], 1),
        number(results["questions_per_episode"], 1),
    ]
