"""Routing with a backlog: 10,000 questions waiting, a few volunteers answering each question as it comes; from an answer
sent to the volunteer's next question on their socket, beside the same with 100 waiting, in the same run. With one
volunteer, and with five, whose answers come at the same moments and wait for one another's to be stored.

The questions answered are asked through the server, the oldest; the backlog behind them is copied in the database from
the last of them (rows, not requests: 10,000 episodes asking through REST would take minutes), each copy its own
episode, at its first turn, with its question waiting.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any, cast

import httpx
from sqlalchemy import Table, create_engine, insert, select

from askloop.backend.core.migrate import upgrade_database
from askloop.backend.models import Episode, Question
from bench.bench_rest import postgres_database
from bench.bench_volunteers import join, percentiles
from bench.report import Figure
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import server_process

BACKLOG = 10_000
BASELINE_BACKLOG = 100
VOLUNTEERS = (1, 5)
ANSWERS = 400
"""Timed answers in all, after each volunteer's first question."""
TIMEOUT_S = 30
TARGET = "p99 < 20 ms"

EPISODES = cast(Table, Episode.__table__)
QUESTIONS = cast(Table, Question.__table__)


def _fill_backlog(database_url: str, base: str, asked: int, backlog: int) -> None:
    """``asked`` episodes whose volunteers' question waits, asked through the server (the oldest: the ones answered),
    and behind them ``backlog`` more, copies of the last one made in the database."""
    with httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=TIMEOUT_S) as client:
        for seed in range(asked):
            created = client.post("/api/episodes", json={"env": "alfworld", "seed": seed, "answerer": "volunteer"})
            episode_id = created.raise_for_status().json()["id"]
            asking = client.post(f"/api/episodes/{episode_id}/steps?wait=0", json={"text": "ask: where is the mug?"})
            asking.raise_for_status()
    engine = create_engine(database_url)
    with engine.begin() as connection:
        episode = dict(connection.execute(select(EPISODES).where(EPISODES.c.public_id == episode_id)).mappings().one())
        question = dict(
            connection.execute(select(QUESTIONS).where(QUESTIONS.c.episode_id == episode["id"])).mappings().one()
        )
        copies = [
            {**{k: v for k, v in episode.items() if k != "id"}, "public_id": f"{episode_id[:20]}{n:06d}"}
            for n in range(backlog)
        ]
        ids = connection.scalars(insert(EPISODES).returning(EPISODES.c.id, sort_by_parameter_order=True), copies).all()
        rows = [{**{k: v for k, v in question.items() if k != "id"}, "episode_id": i} for i in ids]
        connection.execute(insert(QUESTIONS), rows)
    engine.dispose()


async def _next_question_latencies(base: str, volunteers: int) -> list[float]:
    """From each answer sent to the same volunteer's next question, over ANSWERS timed answers."""
    latencies: list[float] = []

    async def answer_all(socket: Any) -> None:
        sent_at: float | None = None
        while len(latencies) < ANSWERS:
            message = json.loads(await asyncio.wait_for(socket.recv(), TIMEOUT_S))
            if message["type"] != "question":
                continue
            if sent_at is not None:
                latencies.append(time.perf_counter() - sent_at)
            sent_at = time.perf_counter()
            await socket.send(json.dumps({"type": "answer", "question_id": message["question_id"], "text": "Here."}))

    async with httpx.AsyncClient(base_url=base, headers=RESEARCHER_HEADERS, timeout=TIMEOUT_S) as client:
        sockets = [await join(client, base.replace("http", "ws")) for _ in range(volunteers)]
        try:
            await asyncio.gather(*(answer_all(socket) for socket in sockets))
        finally:
            for socket in sockets:
                await socket.close()
    return latencies[:ANSWERS]


@contextmanager
def _sqlite_database() -> Iterator[str]:
    with tempfile.TemporaryDirectory() as scratch:
        url = f"sqlite:///{Path(scratch) / 'routing.db'}"
        upgrade_database(url)
        yield url


@contextmanager
def _postgres_database() -> Iterator[str]:
    with postgres_database() as url:
        upgrade_database(url)
        yield url


def _percentiles(
    databases: Callable[[], AbstractContextManager[str]], backlog: int, volunteers: int
) -> tuple[float, float]:
    """The p50 and p99 in milliseconds, on a new database with ``backlog`` questions waiting behind those answered."""
    with databases() as database_url, server_process(database_url) as (base, _process):
        _fill_backlog(database_url, base, ANSWERS + volunteers, backlog)
        return percentiles(asyncio.run(_next_question_latencies(base, volunteers)))


def run() -> Iterator[Figure]:
    for setup, databases in (("SQLite", _sqlite_database), ("PostgreSQL", _postgres_database)):
        for volunteers in VOLUNTEERS:
            loaded = _percentiles(databases, BACKLOG, volunteers)
            baseline = _percentiles(databases, BASELINE_BACKLOG, volunteers)
            answering = "1 volunteer" if volunteers == 1 else f"{volunteers} volunteers"
            for name, at, target in (("p50", 0, ""), ("p99", 1, TARGET)):
                yield Figure(
                    f"answer -> next question, {BACKLOG:,} waiting, {answering}, 1 process, {setup}, {name}",
                    loaded[at],
                    "ms",
                    f"{BASELINE_BACKLOG} waiting",
                    baseline[at],
                    target,
                )
