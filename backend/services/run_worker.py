"""The worker that plays evaluation runs: it claims run items from the database and plays each as a stored episode.

Any number of worker processes share the runs of one PostgreSQL database (``run_store.claim`` skips
rows another worker has locked); the server runs one in its own process by default, and
``askloop worker`` runs one alone. Each worker plays at most ``concurrency`` episodes at once, one
thread each, through the one rollout loop, every turn committed as it is taken. Its heartbeat
renews the leases on the items it holds; an item whose lease lapses (its worker was killed) is
claimed again, and the episode it left unfinished is closed as ``abandoned`` before a new one
starts. Finished episodes are never played again.
"""

from __future__ import annotations

import logging
import os
import secrets
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from askloop.agents import Agent, calls_behind_last_turn, make_agent, recorded_config, rollout
from askloop.backend.models import Episode
from askloop.backend.schemas.episodes import StepResult
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.runs import agent_seed, episode_options
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import runs as run_store
from askloop.backend.store.runs import ClaimedItem

log = logging.getLogger("askloop.runs")
HEARTBEAT_S = 1.0
"""The most seconds between a worker's heartbeats: it renews its leases and learns of cancelled runs this often."""
MAX_ATTEMPTS = 3
"""An item whose episode fails (the endpoint down for longer than the client retries) is tried this many times."""


class ItemStopped(Exception):
    """The item is no longer this worker's (its run was cancelled, or its lease lapsed and another took it)."""


class PlayedEpisode:
    """A stored episode of the ``EpisodeService`` as the rollout loop's ``Episode``: every turn is committed, with
    the ``agent``'s model calls behind it.

    ``stopped`` (when given) is checked before each turn: once set, the next turn raises ``ItemStopped``.
    """

    def __init__(
        self,
        service: EpisodeService,
        session: Session,
        episode_row_id: int,
        observation: str,
        info: dict[str, Any],
        agent: Agent,
        stopped: threading.Event | None = None,
    ) -> None:
        self.service, self.session, self.id, self.agent = service, session, episode_row_id, agent
        self.observation = observation
        self.admissible_commands: list[str] = info.get("admissible_commands", [])
        self.stopped = stopped

    def step(self, text: str) -> StepResult:
        if self.stopped is not None and self.stopped.is_set():
            raise ItemStopped
        return self.service.step(self.session, self.id, text, llm_calls=calls_behind_last_turn(self.agent))


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(3)}"


class RunWorker:
    """Claims and plays run items until stopped; ``poke()`` when a run is created to claim at once."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        episodes: EpisodeService,
        *,
        concurrency: int = 8,
        lease_s: float = 30.0,
        poll_s: float = 1.0,
        name: str | None = None,
    ) -> None:
        self.sessions, self.episodes = sessions, episodes
        self.concurrency, self.lease_s, self.poll_s = concurrency, lease_s, poll_s
        self.name = name or worker_name()
        self._active: dict[int, threading.Event] = {}  # item id -> its stop flag
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._pool = ThreadPoolExecutor(max_workers=concurrency, thread_name_prefix="askloop-run")

    def start(self) -> None:
        self._thread = threading.Thread(target=self.serve, name="askloop-run-worker", daemon=True)
        self._thread.start()

    def poke(self) -> None:
        self._wake.set()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop claiming, stop the episodes in play at their next turn (their items go back to the queue), and wait."""
        self._stopping.set()
        self._wake.set()
        with self._lock:
            for stopped in self._active.values():
                stopped.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._pool.shutdown(wait=True, cancel_futures=True)

    def serve(self, *, until_idle: bool = False) -> None:
        """Claim and play until stopped (or, with ``until_idle``, until no open run has anything to claim)."""
        renewed = time.monotonic()
        while not self._stopping.is_set():
            try:
                if time.monotonic() - renewed >= min(self.lease_s / 3, HEARTBEAT_S):
                    self._renew()
                    renewed = time.monotonic()
                claimed = self._claim()
            except Exception:  # the database away for a moment: try again on the next round
                log.exception("run worker %s: claiming failed", self.name)
                claimed = 0
            with self._lock:
                idle = not self._active
            if until_idle and idle and not claimed:
                return
            self._wake.wait(min(self.poll_s, HEARTBEAT_S) if not claimed else 0.05)
            self._wake.clear()

    def _claim(self) -> int:
        with self._lock:
            free = self.concurrency - len(self._active)
        if free <= 0:
            return 0
        with self.sessions() as session:
            items = run_store.claim(session, self.name, free, self.lease_s)
        for item in items:
            stopped = threading.Event()
            with self._lock:
                self._active[item.id] = stopped
            self._pool.submit(self._play, item, stopped)
        return len(items)

    def _renew(self) -> None:
        with self._lock:
            held = list(self._active)
        with self.sessions() as session:
            lost = run_store.renew(session, self.name, held, self.lease_s)
        with self._lock:
            for item_id in lost:
                if item_id in self._active:
                    self._active[item_id].set()

    def _play(self, item: ClaimedItem, stopped: threading.Event) -> None:
        episode_row_id: int | None = None
        try:
            with self.sessions() as session:
                if item.episode_id is not None:
                    episode_store.close_episode(session, item.episode_id, "abandoned")
                run = run_store.read_run(session, item.run_id)
                assert run is not None
                agent = make_agent(run.agent_name, **run.agent_options, **agent_seed(run.agent_name, item.seed))
                options = episode_options(run.episode, item.room, run.agent_name)
                options = options.model_copy(update={"agent_config": recorded_config(agent)})

                def attach(session: Session, episode: Episode) -> None:
                    """The episode and its item's link to it are committed together: a kill leaves no orphan."""
                    if not run_store.attach_episode(session, item.id, self.name, episode.id):
                        raise ItemStopped

                episode, info = self.episodes.create(
                    session, options, run_id=run.id, owner_key_id=run.owner_key_id, with_it=attach
                )
                episode_row_id = episode.id
                played = PlayedEpisode(self.episodes, session, episode.id, episode.observation, info, agent, stopped)
                rollout(agent, played)
                run_store.finish_item(session, item.id, self.name, "done")
        except ItemStopped:
            self._stop(item, episode_row_id, None)
        except Exception as error:
            self._stop(item, episode_row_id, f"{type(error).__name__}: {error}")
        finally:
            with self._lock:
                self._active.pop(item.id, None)
            try:
                with self.sessions() as session:
                    run_store.settle(session, item.run_id)
            except Exception:
                log.exception("run %s: settling failed", item.run_id)
            self._wake.set()

    def _stop(self, item: ClaimedItem, episode_row_id: int | None, error: str | None) -> None:
        """End the item's episode: cancelled if its run was (an endpoint failing after the cancel included), else
        abandoned, the item given back with its ``error`` (None: it was taken from this worker)."""
        if self._cancelled(item.run_id):
            self._close(episode_row_id, "cancelled")
            self._give_back(item, None)
            return
        if error is not None:
            log.warning("run %s item %s (attempt %s) failed: %s", item.run_id, item.id, item.attempts, error)
        self._close(episode_row_id, "abandoned")
        self._give_back(item, error)

    def _cancelled(self, run_id: str) -> bool:
        with self.sessions() as session:
            run = run_store.read_run(session, run_id)
            return run is None or run.status == "cancelled"

    def _close(self, episode_row_id: int | None, outcome: str) -> None:
        if episode_row_id is not None:
            with self.sessions() as session:
                episode_store.close_episode(session, episode_row_id, outcome)

    def _give_back(self, item: ClaimedItem, error: str | None) -> None:
        """An item stopped or failed: queued again (a failure, if attempts remain), else failed; only if still held."""
        retry = error is None or item.attempts < MAX_ATTEMPTS
        with self.sessions() as session:
            run_store.finish_item(session, item.id, self.name, "queued" if retry else "failed", error)
