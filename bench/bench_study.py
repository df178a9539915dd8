"""A study: a run of ``aba`` on 200 rooms, 3 questions each, answered by 50 simulated volunteers (WebSocket clients
answering each question after a random 1-5 s, seeded), its model an endpoint that answers at once
(``bench/instant_openai.py``, replying with the expert asker's turns and questions added before them so that each
episode asks 3 times).

Measured, on SQLite and on PostgreSQL, with the server in this process (uvicorn in a thread, its own run worker of
``ASKLOOP_RUN_CONCURRENCY`` threads, the run's ``max_active`` left to its default, the volunteers connected):

- sampled every 0.1 s while the run plays, beside the episodes waiting for a person at the same samples (what one
  thread, or one connection, per waiting episode would hold): the waiting episodes on a thread of the run worker's
  pool (target: none; an episode that has just asked is on its way to be parked), the server's database connections
  checked out (its whole pool: the requests' and the question desk's too; target: none held by waiting episodes), and
  the episodes moving on in the pool (on a thread or queued for one: what the waiting leave the threads to);
- the run's wall time, from its creation to its end, beside the ideal: the volunteers' answer times divided among
  them (target: within 1.1x); and beside the least time the run can take with at most as many episodes at once as
  there are volunteers, each episode's questions one after another (its answer times scheduled over the volunteers
  in the order the episodes started), which is what the ideal leaves out; with what the time between an answer and
  its episode's next question was, and this process's CPU time and the machine's load.

Then the same study with ``max_active`` at ``BACKLOG`` times the volunteers (a labelled configuration beside the
default, which stays as documented): a backlog of questions keeps every volunteer busy while an episode's next
question is on its way, and the last episodes' questions are spread over more of them; its wall time beside the same
ideal, and beside the least time with that many episodes at once.
"""

from __future__ import annotations

import asyncio
import heapq
import json
import os
import random
import statistics
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import create_engine, text
from websockets.asyncio.client import ClientConnection

from askloop import sim
from askloop.agents import make_agent, rollout
from askloop.agents.rollout import EnvEpisode
from askloop.backend.core.migrate import upgrade_database
from bench.bench_rest import postgres_database
from bench.bench_runs import instant_endpoint
from bench.bench_volunteers import join
from bench.report import Figure
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import app_in_a_thread

ROOMS = 200
VOLUNTEERS = 50
QUESTIONS = 3
"""Each episode's questions: the expert asker's (1 to 3 in these rooms), and as many of ``ADDED`` before them."""
ADDED = ("ask: where should I look first?", "ask: is anything here out of place?", "ask: what should I use?")
ANSWER_S = (1.0, 5.0)
SEED = 21
SAMPLE_S = 0.1
STATUS_POLL_S = 0.25
"""How often the bench asks for the run's status: its end is seen this late at most (under 1% of its wall time), and
the requests take little of the server's interpreter lock."""
EPISODE = {"env": "alfworld", "split": "id", "max_steps": 50}
BACKLOG = 2
"""``max_active`` of the second configuration, in volunteers: with no time between an answer and the next question, a
schedule of these answer times takes 1.20x the ideal at 1 (50 at once), 1.13x at 1.5 and 1.10x at 2 (simulated)."""
RUN_TIMEOUT_S = 600


@dataclass(frozen=True)
class Sample:
    """One look at the server while the run plays."""

    waiting: int
    """The run's questions pending (asked, not yet answered): its episodes waiting for a person."""
    waiting_on_threads: int
    """Of those, the episodes in the run worker's pool (on a thread, or queued for one)."""
    in_pool: int
    """The episodes in the pool, moving on (answered) or not."""
    connections: int


@dataclass(frozen=True)
class Answer:
    episode_id: str
    delay: float
    offered_at: float
    sent_at: float


@dataclass
class Study:
    """What the volunteers and the sampler saw: each answer's episode, delay, and when its question came and its answer
    went (``perf_counter``), in the order answered."""

    answers: list[Answer] = field(default_factory=list)
    samples: list[Sample] = field(default_factory=list)
    wall_s: float = 0.0
    cpu_s: float = 0.0
    """This process's CPU time in the run: the server's, and the volunteers' and the sampler's (a few percent)."""
    load: float = 0.0


def scripts() -> dict[str, list[str]]:
    """Each room's first observation and the turns the instant endpoint replies there: the expert asker's, after
    as many added questions as make ``QUESTIONS``."""
    env = sim.make("alfworld", split=EPISODE["split"], max_turns=EPISODE["max_steps"])
    turns = {}
    for room in range(ROOMS):
        episode = EnvEpisode(env, room)
        played = [turn.text for turn in rollout(make_agent("expert-asker"), episode).turns]
        asked = sum(turn.startswith("ask:") for turn in played)
        turns[episode.observation] = [*ADDED[: QUESTIONS - asked], *played]
        assert len(turns[episode.observation]) < EPISODE["max_steps"], room
    return turns


async def _answer(socket: ClientConnection, rng: random.Random, study: Study) -> None:
    """A volunteer: each question offered answered after a random 1-5 s, until the socket closes."""
    async for raw in socket:
        message = json.loads(raw)
        if message["type"] != "question":
            continue
        offered_at, delay = time.perf_counter(), rng.uniform(*ANSWER_S)
        await asyncio.sleep(delay)
        await socket.send(json.dumps({"type": "answer", "question_id": message["question_id"], "text": "Over there."}))
        study.answers.append(Answer(message["episode_id"], delay, offered_at, time.perf_counter()))


def _sample(app: Any, database_url: str, done: threading.Event, study: Study) -> None:
    """Look at the server every ``SAMPLE_S`` until ``done``: its run worker, its pool, and the questions pending (read
    through an engine of the bench's own, which the server's pool does not count, after the worker's account: a
    question answered meanwhile is not counted as waiting)."""
    worker, engine = app.state.run_worker, app.state.engine
    writer = getattr(engine, "group_commit", None)  # SQLite's writer keeps a connection open, which nobody holds
    reading = create_engine(database_url)
    pending = text("SELECT id FROM questions WHERE status = 'pending'")
    try:
        while not done.wait(SAMPLE_S):
            kept = writer.connections if writer is not None else 0
            connections, in_pool, asked_in_pool = (
                engine.pool.checkedout() - kept,
                worker.moving(),
                worker.asked_in_pool(),
            )
            with reading.connect() as connection:
                waiting = set(connection.execute(pending).scalars())
            study.samples.append(Sample(len(waiting), len(waiting.intersection(asked_in_pool)), in_pool, connections))
    finally:
        reading.dispose()


async def _study(base: str, app: Any, database_url: str, agent: dict[str, Any], max_active: int | None) -> Study:
    study = Study()
    async with httpx.AsyncClient(base_url=base, headers=RESEARCHER_HEADERS, timeout=30) as client:
        sockets = [await join(client, base.replace("http", "ws")) for _ in range(VOLUNTEERS)]
        answering = [
            asyncio.create_task(_answer(socket, random.Random(SEED * 1000 + index), study))
            for index, socket in enumerate(sockets)
        ]
        done = threading.Event()
        sampler = threading.Thread(target=_sample, args=(app, database_url, done, study), daemon=True)
        try:
            started, cpu = time.perf_counter(), time.process_time()
            body = {**EPISODE, "agent": agent, "episodes": ROOMS, "answerer": "volunteer"}
            created = await client.post("/api/runs", json=body | ({"max_active": max_active} if max_active else {}))
            run_id = created.raise_for_status().json()["id"]
            sampler.start()
            deadline = started + RUN_TIMEOUT_S
            while (run := (await client.get(f"/api/runs/{run_id}")).json())["status"] not in ("done", "failed"):
                assert time.perf_counter() < deadline, run["progress"]
                await asyncio.sleep(STATUS_POLL_S)
            study.wall_s, study.cpu_s = time.perf_counter() - started, time.process_time() - cpu
            study.load = os.getloadavg()[0]
            assert run["status"] == "done" and run["progress"]["done"] == ROOMS, run
        finally:
            done.set()
            sampler.join()
            for socket in sockets:
                await socket.close()
            await asyncio.gather(*answering, return_exceptions=True)
    return study


def least_time(answers: list[Answer], lanes: int) -> float:
    """The run's shortest wall time with ``lanes`` episodes at once and nothing but the answers' times: each episode's
    answer times one after another, the episodes given in the order they were first answered to the lane free first."""
    episodes: dict[str, float] = {}
    for answer in answers:
        episodes[answer.episode_id] = episodes.get(answer.episode_id, 0.0) + answer.delay
    free = [0.0] * lanes
    for length in episodes.values():
        heapq.heappush(free, heapq.heappop(free) + length)
    return max(free)


def next_question_gaps(answers: list[Answer]) -> list[float]:
    """Seconds from each answer sent to its episode's next question offered (the episode's last answer has none)."""
    last_sent: dict[str, float] = {}
    gaps = []
    for answer in sorted(answers, key=lambda answer: answer.offered_at):
        if answer.episode_id in last_sent:
            gaps.append(answer.offered_at - last_sent[answer.episode_id])
        last_sent[answer.episode_id] = answer.sent_at
    return gaps


def _played(database_url: str, agent: dict[str, Any], max_active: int | None = None) -> Study:
    upgrade_database(database_url)
    with app_in_a_thread(database_url) as (base, app):
        study = asyncio.run(_study(base, app, database_url, agent, max_active))
    assert len(study.answers) == ROOMS * QUESTIONS, len(study.answers)
    return study


def _beside_ideal(setup: str, study: Study) -> Figure:
    """The run's wall time beside the ideal: the volunteers' answer times divided among them."""
    ideal = sum(answer.delay for answer in study.answers) / VOLUNTEERS
    return Figure(
        f"study wall time, {setup}",
        study.wall_s,
        "s",
        f"ideal (answer times / {VOLUNTEERS} volunteers)",
        ideal,
        "within 1.1x",
    )


def _figures(setup: str, database_url: str, agent: dict[str, Any]) -> list[Figure]:
    study = _played(database_url, agent)
    samples = [sample for sample in study.samples if sample.waiting]
    waiting = f"episodes waiting for a person, mean of {len(samples)} samples"
    waiting_mean = statistics.fmean(sample.waiting for sample in samples)

    def mean_and_max(what: str, values: list[int], target: str = "") -> list[Figure]:
        mean = Figure(f"{what}, {setup}, mean", statistics.fmean(values), "", waiting, waiting_mean, target)
        return [mean, Figure(f"{what}, {setup}, max", max(values), "")]

    gaps = statistics.quantiles(next_question_gaps(study.answers), n=100, method="inclusive")
    return [
        *mean_and_max("waiting episodes on a worker thread", [s.waiting_on_threads for s in samples], "none"),
        *mean_and_max("database connections checked out", [s.connections for s in samples], "none held by waiting"),
        *mean_and_max("episodes moving on in the worker's pool", [s.in_pool for s in samples]),
        wall := _beside_ideal(setup, study),
        replace(
            wall,
            baseline_name=f"least with {VOLUNTEERS} at once",
            baseline=least_time(study.answers, VOLUNTEERS),
            target="",
        ),
        Figure(f"answer sent -> the episode's next question, {setup}, p50", gaps[49] * 1000, "ms"),
        Figure(f"answer sent -> the episode's next question, {setup}, p99", gaps[98] * 1000, "ms"),
        Figure(f"CPU of this process in the run, {setup}", study.cpu_s, "s", "the run's wall time", study.wall_s),
        Figure(f"load average (1 minute) at the run's end, {setup}", study.load, ""),
    ]


def run() -> Iterator[Figure]:
    with tempfile.TemporaryDirectory() as scratch:
        turns_file = Path(scratch) / "turns.json"
        turns_file.write_text(json.dumps(scripts()))
        for setup, databases in (("SQLite", partial(_sqlite_file, scratch)), ("PostgreSQL", postgres_database)):
            with instant_endpoint(turns_file) as (base_url, _pid):
                agent = {"name": "aba", "base_url": base_url, "model": "instant", "timeout": 30.0}
                with databases() as database_url:
                    figures = _figures(setup, database_url, agent)
                    yield from figures
                with databases() as database_url:
                    backlog = BACKLOG * VOLUNTEERS
                    study = _played(database_url, agent, max_active=backlog)
                default = next(figure for figure in figures if figure.name.startswith("study wall time"))
                wall = _beside_ideal(f"max_active {backlog}, {setup}", study)
                yield wall
                yield replace(
                    wall, baseline_name=f"default max_active ({VOLUNTEERS})", baseline=default.value, target=""
                )


@contextmanager
def _sqlite_file(scratch: str) -> Iterator[str]:
    """A new SQLite database file in ``scratch``."""
    yield f"sqlite:///{Path(scratch) / f'study-{uuid.uuid4().hex[:8]}.db'}"


if __name__ == "__main__":
    for figure in run():
        print(figure.line(), flush=True)
