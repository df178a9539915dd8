"""The worker that plays evaluation runs: it claims run items from the database and plays each as a stored episode.

Any number of worker processes share the runs of one PostgreSQL database (``run_store.claim`` skips
rows another worker has locked); the server runs one in its own process by default, and
``askloop worker`` runs one alone. Each worker moves at most ``concurrency`` episodes at once, one
pool thread each, through the one rollout loop (``Stepper``), every turn committed as it is taken.

An episode whose question waits for a person is *parked*: its agent and stepper stay in memory, and it holds no
thread, no database connection and no place of ``concurrency``. The worker learns of the answer from the notifier
(``question:ID``, in this process or, on PostgreSQL, from any) or, if that wake-up is lost, from its periodic look at
its parked questions (every heartbeat), and the episode moves on in the pool.

Its heartbeat renews the leases on the items it holds, parked ones too: a person may take their time. An item whose
lease lapses (its worker was killed) is claimed again, and its unfinished episode is carried on from the stored turns
(``_carry_on``): a fresh agent replays them (an LLM agent's calls answered by their stored replies), and a pending
question stays the one asked. Only an episode that cannot be replayed (its agent takes another turn) is closed as
``abandoned`` and played again. Finished episodes are never played again: an episode's last turn ends its item in the
same transaction.
"""

from __future__ import annotations

import logging
import os
import secrets
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from askloop.agents import Agent, calls_behind_last_turn, make_agent, recorded_config
from askloop.agents.base import Photo
from askloop.agents.llm_client import LLMClient, ReplayingClient, StoredReply
from askloop.agents.rollout import Step, StepLike, Stepper
from askloop.backend.models import Episode, Run
from askloop.backend.schemas.episodes import StepResult
from askloop.backend.services.answer_types import PendingQuestion
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.notifier import LocalNotifier
from askloop.backend.services.runs import agent_seed, episode_options
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import open_world as open_store
from askloop.backend.store import questions as question_store
from askloop.backend.store import runs as run_store
from askloop.backend.store.runs import ClaimedItem
from askloop.sim.open_world import first_observation

log = logging.getLogger("askloop.runs")
HEARTBEAT_S = 1.0
"""The most seconds between a worker's heartbeats: it renews its leases, learns of cancelled runs and looks at its
parked questions this often."""
MAX_ATTEMPTS = 3
"""An item whose episode fails (the endpoint down for longer than the client retries) is tried this many times."""


class ItemStopped(Exception):
    """The item is no longer this worker's (its run was cancelled, or its lease lapsed and another took it)."""


class PlayedEpisode:
    """A stored episode of the ``EpisodeService`` as the rollout loop's ``Episode``: every turn is committed, with
    the ``agent``'s model calls behind it (``askloop eval`` in-process).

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


@dataclass(frozen=True)
class Opening:
    """An episode's first observation, as the stepper starts from it (the worker takes each turn itself), and where the
    photos stored with its observations are read when an agent that sees photos acts on one (the open world's, as
    ``RestEpisode`` fetches them over REST)."""

    observation: str
    admissible_commands: list[str] = field(default_factory=list)
    episode_row_id: int | None = None
    sessions: sessionmaker[Session] | None = None

    def photos(self, step: StepLike | None) -> list[Photo]:
        """The photos stored with ``step``'s observation (None: the first observation's)."""
        # a turn's ``StepResult`` has its index; a replayed turn's ``Step`` carries it in its info
        index = (
            -1 if step is None else step.info.get("index") if isinstance(step, Step) else getattr(step, "index", None)
        )
        if self.sessions is None or self.episode_row_id is None or index is None:
            return []
        with self.sessions() as session:
            stored = open_store.photos_of_turn(session, self.episode_row_id, index)
        return [Photo(photo.media_type, photo.data) for photo in stored]


@dataclass(eq=False)
class Playing:
    """An item this worker holds, and its episode in play: the agent and its stepper (None until the first observation,
    in the open world a person's ``look``), and the question it waits on (None: it can move)."""

    item: ClaimedItem
    stopped: threading.Event = field(default_factory=threading.Event)
    episode_row_id: int | None = None
    task: str = ""
    agent: Agent | None = None
    stepper: Stepper | None = None
    waiting: int | None = None


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(3)}"


class RunWorker:
    """Claims and plays run items until stopped; ``poke()`` when a run is created to claim at once.

    ``notifier`` (the server's): questions asked are told to the question desks, and answers wake this worker."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        episodes: EpisodeService,
        *,
        concurrency: int = 8,
        lease_s: float = 30.0,
        poll_s: float = 1.0,
        name: str | None = None,
        notifier: LocalNotifier | None = None,
    ) -> None:
        self.sessions, self.episodes, self.notifier = sessions, episodes, notifier
        self.concurrency, self.lease_s, self.poll_s = concurrency, lease_s, poll_s
        self.name = name or worker_name()
        self._active: dict[int, Playing] = {}  # by item id: every item held, moving or parked
        self._moving: set[int] = set()  # the items in the pool now
        self._awaited: set[str] = set()  # the notifier's topics of the parked questions
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._claim_now = True
        """Claim without waiting for the poll: a place may have come free for an item (a run was created or resumed,
        an episode ended here, or one was parked while items may wait for a thread). An answer frees none."""
        self._may_wait_for_threads = False
        """The last claim took as many items as there were free threads: more may wait for one."""
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._pool = ThreadPoolExecutor(max_workers=concurrency, thread_name_prefix="askloop-run")
        if notifier is not None:
            notifier.on_delivered(self._delivered)

    def start(self) -> None:
        self._thread = threading.Thread(target=self.serve, name="askloop-run-worker", daemon=True)
        self._thread.start()

    def poke(self) -> None:
        self._claim_now = True
        self._wake.set()

    def moving(self) -> int:
        """How many episodes are in the pool now, on a thread or queued for one (those waiting for people are not)."""
        with self._lock:
            return len(self._moving)

    def asked_in_pool(self) -> list[int]:
        """The questions of the episodes in the pool that have not taken their answer: each answered a moment ago, or
        asked a moment ago by an episode on its way to be parked (one whose question is still pending holds a thread)."""
        with self._lock:
            return [waiting for key in self._moving if (waiting := self._active[key].waiting) is not None]

    def parked(self) -> int:
        """How many episodes wait for a person's answer, off the pool."""
        with self._lock:
            return sum(playing.waiting is not None for key, playing in self._active.items() if key not in self._moving)

    def stop(self, timeout: float = 10.0) -> None:
        """Stop claiming, stop the episodes in play at their next turn (their items go back to the queue), and wait.

        Parked episodes are left as they are: their items' leases lapse, and another worker carries them on."""
        self._stopping.set()
        self._wake.set()
        with self._lock:
            for playing in self._active.values():
                playing.stopped.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._pool.shutdown(wait=True, cancel_futures=True)

    def serve(self, *, until_idle: bool = False) -> None:
        """Claim and play until stopped (or, with ``until_idle``, until no open run has anything to claim)."""
        renewed = looked_at = time.monotonic()
        while not self._stopping.is_set():
            # Read before claiming: an item given back after the claim's look would otherwise be left queued.
            with self._lock:
                idle = not self._active
                claiming, self._claim_now = idle or self._claim_now, False
            claimed = 0
            try:
                if time.monotonic() - renewed >= min(self.lease_s / 3, HEARTBEAT_S):
                    self._renew()
                    renewed = time.monotonic()
                self._move_answered()
                if claiming or time.monotonic() - looked_at >= self.poll_s:  # the poll: other workers' places
                    claimed, looked_at = self._claim(), time.monotonic()
                    if claimed:  # more may be free
                        self._claim_now = True
            except Exception:  # the database away for a moment: try again on the next round
                log.exception("run worker %s: claiming failed", self.name)
                self._claim_now, looked_at = True, time.monotonic()  # tried again in a heartbeat
            if until_idle and idle and not claimed:
                return
            poll_in = looked_at + self.poll_s - time.monotonic()
            self._wake.wait(0.05 if claimed else min(max(poll_in, 0.0), HEARTBEAT_S))
            self._wake.clear()

    def _delivered(self, topics: tuple[str, ...]) -> None:
        """The notifier's wake-ups (on its event loop: only a flag is set here)."""
        with self._lock:
            awaited = not self._awaited.isdisjoint(topics)
        if awaited:
            self._wake.set()

    def _claim(self) -> int:
        with self._lock:
            free = self.concurrency - len(self._moving)
        if free <= 0 or self._stopping.is_set():
            self._may_wait_for_threads = True
            return 0
        with self.sessions() as session:
            items = run_store.claim(session, self.name, free, self.lease_s)
        self._may_wait_for_threads = len(items) == free
        for item in items:
            self._move(Playing(item))
        return len(items)

    def _move(self, playing: Playing) -> None:
        with self._lock:
            self._active[playing.item.id] = playing
            self._moving.add(playing.item.id)
            self._awaited.discard(f"question:{playing.waiting}")
        self._pool.submit(self._advance, playing)

    def _parked(self) -> list[Playing]:
        with self._lock:
            return [playing for key, playing in self._active.items() if key not in self._moving]

    def _move_answered(self) -> None:
        """Parked episodes whose questions are answered move on (one query for all)."""
        parked = [playing for playing in self._parked() if playing.waiting is not None]
        if not parked:
            return
        with self.sessions() as session:
            questions = question_store.read_questions(session, [playing.waiting for playing in parked])  # type: ignore[misc]
        for playing in parked:
            question = questions.get(playing.waiting)  # type: ignore[arg-type]
            if question is None or question.status != "pending" or playing.stopped.is_set():
                self._move(playing)

    def _renew(self) -> None:
        with self._lock:
            held = list(self._active)
        with self.sessions() as session:
            lost = run_store.renew(session, self.name, held, self.lease_s)
        for playing in self._parked():
            if playing.item.id in lost:
                playing.stopped.set()
                self._move(playing)  # to be stopped in the pool, as a moving one is
        with self._lock:
            for item_id in lost:
                if item_id in self._active:
                    self._active[item_id].stopped.set()

    def _advance(self, playing: Playing) -> None:
        """Move the episode on until it ends (its item ends with it) or waits for a person (it is parked)."""
        item, ended = playing.item, True
        try:
            if playing.stopped.is_set():
                raise ItemStopped
            with self.sessions() as session:  # closed before parking: a parked episode holds no connection
                if playing.episode_row_id is None:
                    self._begin(session, playing)
                elif playing.waiting is not None:
                    self._take_answer(session, playing)
                ended = self._play_on(session, playing)
        except ItemStopped:
            self._stop(item, playing.episode_row_id, None)
        except Exception as error:
            self._stop(item, playing.episode_row_id, f"{type(error).__name__}: {error}")
        finally:
            with self._lock:
                if self._active.get(item.id) is playing:  # not a newer claim of the item (its run resumed meanwhile)
                    self._moving.discard(item.id)
                    if ended:
                        self._active.pop(item.id)
                    else:
                        self._awaited.add(f"question:{playing.waiting}")
            if ended:
                self._settle(item.run_id)
            if ended or self._may_wait_for_threads:
                self._claim_now = True
            self._wake.set()

    def _settle(self, run_id: str) -> None:
        """End the run if its items are all finished; its study may be over then, which the question desks tell its
        volunteers in their next round (now, not at their longest nap)."""
        try:
            with self.sessions() as session:
                ended = run_store.settle(session, run_id)
        except Exception:
            log.exception("run %s: settling failed", run_id)
            return
        if ended is not None and self.notifier is not None:
            self.notifier.publish("questions")

    def _begin(self, session: Session, playing: Playing) -> None:
        """Start the item's episode, or carry on the one a worker killed left waiting for a person."""
        item = playing.item
        run = run_store.read_run(session, item.run_id)
        assert run is not None
        if item.episode_id is not None:
            if self._carry_on(session, run, playing):
                return
            episode_store.close_episode(session, item.episode_id, "abandoned")
        agent = self._agent(run, item)
        options = episode_options(run.episode, item.room, run.agent_name)
        options = options.model_copy(update={"agent_config": recorded_config(agent)})

        def attach(session: Session, episode: Episode) -> None:
            """The episode and its item's link to it are committed together: a kill leaves no orphan."""
            if not run_store.attach_episode(session, item, self.name, episode.id):
                raise ItemStopped

        episode, info = self.episodes.create(
            session, options, run_id=run.id, owner_key_id=run.owner_key_id, with_it=attach
        )
        playing.episode_row_id, playing.agent, playing.task = episode.id, agent, episode.task
        if options.env == "open":  # its first observation is a person's: the look asked at its creation
            playing.waiting = question_store.pending_question_id(session, episode.id)
            self._asked(episode.id)
        else:
            playing.stepper = Stepper(agent, self._opening(episode.id, episode.observation, info))

    def _carry_on(self, session: Session, run: Run, playing: Playing) -> bool:
        """Carry on the item's unfinished episode from its stored turns; False if it cannot be.

        A fresh agent is reset on the stored first observation and replays the stored turns, each reply the stored one.
        An LLM agent's model calls are served from its stored replies (``ReplayingClient``), so the model is not asked
        again and the agent's state is the one it had; a scripted agent takes the same turns again. Each turn it takes
        must be the stored one (else the episode is abandoned and played anew). The question pending stays the same
        row: the agent's next turn must be its text, and the episode parks on it, never asking it twice."""
        item = playing.item
        assert item.episode_id is not None
        stored = episode_store.read_stored(session, item.episode_id)
        if stored is None or not stored.running:
            return False
        agent = self._agent(run, item)
        waiting = question_store.pending_question_id(session, stored.id)
        playing.episode_row_id, playing.agent = stored.id, agent
        playing.task = self.episodes.get(session, stored.id).task
        if stored.env == "open" and not stored.turns and waiting is not None and not stored.observation:
            playing.waiting = waiting  # its first look waits still
            return True
        real = getattr(agent, "client", None)
        if isinstance(real, LLMClient):
            replies = episode_store.agent_chat_replies(session, stored.id)
            agent.client = ReplayingClient(real, [StoredReply(*reply) for reply in replies])  # type: ignore[attr-defined]
        try:
            stepper = self._replayed(session, stored, agent, playing.task, waiting)
        finally:
            if isinstance(real, LLMClient):
                agent.client = real  # type: ignore[attr-defined]
        if stepper is None:
            return False
        playing.stepper, playing.waiting = stepper, waiting
        log.info("run %s item %s: episode %s carried on after %s turns", run.id, item.id, stored.id, len(stored.turns))
        return True

    def _opening(self, episode_row_id: int | None, observation: str, info: dict[str, Any] | None = None) -> Opening:
        commands = (info or {}).get("admissible_commands", [])
        return Opening(observation, commands, episode_row_id, self.sessions)

    def _replayed(
        self, session: Session, stored: episode_store.StoredEpisode, agent: Agent, task: str, waiting: int | None
    ) -> Stepper | None:
        """A stepper of ``agent`` that has replayed the stored turns (each with its photos) and the pending question's;
        None if the agent took another turn than the stored one."""
        first = first_observation(task, stored.observation) if stored.env == "open" else stored.observation
        stepper = Stepper(agent, self._opening(stored.id, first))
        for index, turn in enumerate(stored.turns):
            if stepper.next_text() != turn.text:
                return None
            stepper.took(Step(turn.kind, turn.reply, 0.0, False, False, {"index": index}))
        if waiting is not None:
            question = question_store.read_question(session, waiting)
            if question is None or stepper.next_text() != question.text:
                return None
        return stepper

    @staticmethod
    def _agent(run: Run, item: ClaimedItem) -> Agent:
        return make_agent(run.agent_name, **run.agent_options, **agent_seed(run.agent_name, item.seed))

    def _take_answer(self, session: Session, playing: Playing) -> None:
        """The answer to the question the episode waits on, given to its agent."""
        question = question_store.read_question(session, playing.waiting)  # type: ignore[arg-type]
        if question is None:
            raise LookupError(f"question {playing.waiting} is gone (its episode was erased)")
        if question.status == "pending" or question.result is None:
            return  # woken early: it parks again
        assert playing.agent is not None
        if question.kind == "look":
            opening = first_observation(playing.task, question.result["observation"])
            playing.stepper = Stepper(playing.agent, self._opening(playing.episode_row_id, opening))
        else:
            assert playing.stepper is not None
            playing.stepper.took(StepResult.model_validate(question.result))
        playing.waiting = None

    def _play_on(self, session: Session, playing: Playing) -> bool:
        """Take the agent's turns until the episode is done (True) or waits for a person (False)."""
        while playing.waiting is None:
            assert playing.stepper is not None and playing.episode_row_id is not None
            if playing.stepper.done:
                return True
            if playing.stopped.is_set():
                raise ItemStopped
            session.close()  # the agent's model call holds no connection (reading the answer left a transaction open)
            text = playing.stepper.next_text()
            calls = calls_behind_last_turn(playing.stepper.agent)
            result = self.episodes.take(session, playing.episode_row_id, text, llm_calls=calls)
            if isinstance(result, PendingQuestion):
                playing.waiting = result.question_id
                self._asked(playing.episode_row_id)
            else:
                playing.stepper.took(result)
        return False

    def _asked(self, episode_row_id: int) -> None:
        """A question is stored: the question desks route it now, not at their next round."""
        if self.notifier is not None:
            self.notifier.publish("questions", f"episode:{episode_row_id}")

    def _stop(self, item: ClaimedItem, episode_row_id: int | None, error: str | None) -> None:
        """The item stopped: its episode cancelled if its run was (an endpoint failing after the cancel included); else
        after an ``error`` abandoned and the item given back with it; else (taken from this worker, or the worker
        stopping) the episode left running between turns, for whoever holds the item next to carry on."""
        if self._cancelled(item.run_id):
            # nothing to give back: the cancel ended the item, and once the episode is closed the run may be resumed
            # and the item claimed anew (by this worker too), which is not this play's to give back
            self._close(episode_row_id, "cancelled")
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
            run_store.finish_item(session, item, self.name, "queued" if retry else "failed", error)
