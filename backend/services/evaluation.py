"""The evaluator's loop of ``askloop eval``: an agent plays seeded episodes in-process, through the episode service,
and they are stored like those played over the API."""

from __future__ import annotations

import json
import secrets
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter
from sqlalchemy.orm import Session
from tqdm import tqdm

from askloop.agents import check_plays, episode_config, make_agent, recorded_config, rollout
from askloop.agents.llm_calls import LLMCallError
from askloop.agents.prompt_examples import rooms_in_prompt, rooms_in_prompt_error
from askloop.backend.core.db import make_engine, make_session_factory
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.models import Run, utcnow
from askloop.backend.schemas.worlds import EpisodeCreate, WorldOptions
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.run_worker import PlayedEpisode
from askloop.backend.services.runs import code_version
from askloop.backend.store import runs as run_store
from askloop.backend.store.episodes import close_episode
from askloop.sim.errors import AskloopError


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
    run_id: str | None = None
    """The run they were played as (seeded rooms; episodes of ALFWorld's own games are no run)."""

    def line(self) -> str:
        return (
            f"{self.agent} on {self.env}: success {100 * self.successes / self.episodes:.1f}% "
            f"({self.successes}/{self.episodes}), mean length {self.mean_length:.1f} turns, "
            f"{self.actions_per_episode:.1f} actions and {self.questions_per_episode:.1f} questions per episode, "
            f"reward {self.mean_reward:.2f} per episode"
        )

    def stored(self) -> str:
        """Where to find the episodes again: ``stored as episodes 3pK..., x9Q... (GET /api/episodes/{id})``, and the
        run they make up (``askloop report RUN``)."""
        where = f"stored as episodes {', '.join(self.episode_ids)} (GET /api/episodes/{{id}})"
        return where if self.run_id is None else f"{where}, run {self.run_id} (askloop report {self.run_id})"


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
    """One episode request per ALFWorld game (``game.tw-pddl`` with ``traj_data.json`` beside it) under ``directory``,
    in the dialect ``options`` name (the paper's by default), the game's ``seed`` its number (an Ambiguous game's
    wanted instance is drawn from it)."""
    requests = []
    for number, game in enumerate(sorted(directory.rglob("game.tw-pddl"))):
        traj = game.parent / "traj_data.json"
        alfworld_game = {
            "game": json.loads(game.read_text()),
            "traj_data": json.loads(traj.read_text()) if traj.exists() else None,
        }
        requests.append({"dialect": "paper", **options, "alfworld_game": alfworld_game, "seed": number})
    if not requests:
        raise ValueError(f"no game.tw-pddl files under {directory}")
    return requests


class EvalStoppedError(AskloopError, RuntimeError):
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
            run = _local_run(session, agent_name, bodies, configs)
            for number, (request, config) in enumerate(
                tqdm(list(zip(bodies, configs, strict=True)), desc=agent_name, disable=not progress, file=sys.stderr)
            ):
                agent = make_agent(agent_name, **config)
                created = request.model_copy(update={"agent_config": recorded_config(agent)})
                episode, info = service.create(session, created)
                ids.append(episode.public_id)
                if run is not None:
                    run_store.attach_local_episode(session, run.id, number, episode.id)
                try:
                    played.append(
                        rollout(agent, PlayedEpisode(service, session, episode.id, episode.observation, info, agent))
                    )
                except LLMCallError as error:  # the episode ends where it stopped; those played stay stored
                    close_episode(session, episode.id, "abandoned")
                    if run is not None:
                        run_store.fail_local_run(session, run.id, f"the endpoint failed: {error}")
                    raise EvalStoppedError(
                        f"the endpoint failed in episode {episode.public_id} (stored as abandoned), after "
                        f"{len(played)} played: {error}"
                    ) from error
            if run is not None:
                run_store.settle(session, run.id)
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
        run_id=None if run is None else run.id,
    )


LOCAL_WORKER = "askloop eval"
"""The worker that holds a local evaluation's items: this process plays them, never a server's worker."""


def _local_run(
    session: Session, agent_name: str, bodies: list[WorldOptions], configs: list[dict[str, Any]]
) -> Run | None:
    """The run these seeded episodes make up (one room a seed, the agent's seed 0), stored as running with its items
    held by this process; None for ALFWorld's own games, whose rooms a run's episode body cannot name."""
    if any(body.seed is None for body in bodies):
        return None
    agent = make_agent(agent_name, **configs[0])
    config = recorded_config(agent) or {"name": agent_name, **configs[0]}
    episode = bodies[0].model_dump(mode="json", exclude_unset=True, exclude={"seed", "agent", "agent_config"})
    run = Run(
        id=secrets.token_hex(8),
        status="running",
        agent_name=agent_name,
        agent_config=config,
        agent_options=configs[0],
        episode=episode,
        rooms=[body.seed for body in bodies],
        seeds=[0],
        examples_sha256=config.get("examples_sha256"),
        code_version=code_version(),
        started_at=utcnow(),
    )
    return run_store.add_local_run(session, run, LOCAL_WORKER)


def _agent_config(agent_name: str, body: WorldOptions, agent_options: dict[str, Any]) -> dict[str, Any]:
    """The agent's options: the episode's settings it takes (``env``, ``variant``, ...) and ``agent_options``."""
    settings = episode_config(agent_name, **body.agent_settings())
    clashing = sorted(key for key in settings if key in agent_options)
    if clashing:
        raise ValueError(
            f"agent {agent_name!r} takes {', '.join(clashing)} from the episode; "
            f"set {', '.join('--' + key.replace('_', '-') for key in clashing)} instead of --agent-option"
        )
    return {**settings, **agent_options}
