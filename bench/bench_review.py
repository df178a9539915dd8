"""The review pages' episodes table over 100,000 stored episodes, on SQLite and PostgreSQL.

The rows are made up (worlds, variants, splits, agents, answerers, outcomes, runs, volunteers and
dates spread as in a study, three turns each, a few rare words in the dialogue) and bulk-inserted
(``executemany`` on SQLite, ``COPY`` on PostgreSQL) into a database built by the migrations, whose
planner statistics are then gathered (``ANALYZE``). Each page of the table is read from its route
(``GET /api/review/episodes`` in process: one statement for the page's rows and turn counts, from
a cursor for a page deeper in), for each filter and sort in turn; each page's p95, and the
p95 over all of them, is set beside a bare indexed ``SELECT`` of one page (newest 50) in the same
run. ``ASKLOOP_BENCH_TURNS`` sets the turns per episode (default 3; 10 is a long run of a million
turns)."""

from __future__ import annotations

import json
import os
import random
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import Engine, create_engine, insert, select
from sqlalchemy.orm import Session

from askloop.backend.core.config import Settings
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.main import create_app
from askloop.backend.models import Episode, Run, Turn
from askloop.backend.schemas.filters import EpisodeFilters
from askloop.backend.services.review import Cursor
from askloop.backend.store.filters import SEARCH_TABLE, apply
from askloop.backend.store.review import Sort, key_columns
from bench.bench_rest import postgres_database
from bench.report import Figure
from tests.support.auth import RESEARCHER_HEADERS

EPISODES = 100_000
TURNS = int(os.environ.get("ASKLOOP_BENCH_TURNS", "3"))
REPEATS = 20
PAGE = 50
VOLUNTEERS = [f"v-{n:016x}" for n in range(200)]
AGENTS = ["expert-asker", "explorer", "aba", "react", "arm-expert"]
RUNS = [f"run-{n:02d}" for n in range(20)]
"""Evaluation runs: one episode in ten was played in one of them."""
RARE = "zanzibar"
"""A word in the dialogue of one episode in a thousand."""
START = datetime(2026, 1, 1, tzinfo=UTC)
TARGET = "p95 < 100 ms"

PAGES: list[tuple[str, dict[str, Any], Sort, bool, int]] = [
    ("newest", {}, "created", True, 0),
    ("page 1,000 (after 49,950)", {}, "created", True, 49_950),
    ("world", {"env": "arm"}, "created", True, 0),
    ("variant", {"variant": "ambiguous"}, "created", True, 0),
    ("split", {"split": "ood"}, "created", True, 0),
    ("agent", {"agent": "react"}, "created", True, 0),
    ("answerer", {"answerer": "volunteer"}, "created", True, 0),
    ("outcome", {"outcome": "won"}, "created", True, 0),
    ("run", {"run": RUNS[3]}, "created", True, 0),
    ("volunteer", {"volunteer": VOLUNTEERS[7]}, "created", True, 0),
    ("a week", {"date_from": "2026-02-01", "date_to": "2026-02-07"}, "created", True, 0),
    ("a common text", {"text": "drawer"}, "created", True, 0),
    ("a rare text", {"text": RARE}, "created", True, 0),
    ("a common text, page 200", {"text": "drawer"}, "created", True, 9_950),
    ("four filters, by reward", {"env": "alfworld", "variant": "ambiguous", "outcome": "lost"}, "reward", True, 0),
    ("by reward, page 1,000", {}, "reward", True, 49_950),
    ("by agent, oldest first, page 20", {}, "agent", False, 950),
    ("by outcome, the running (no outcome) next", {}, "outcome", True, 94_990),
    ("a run by world, oldest first", {"run": RUNS[5]}, "world", False, 0),
    ("agent and outcome, by agent, page 100", {"agent": "aba", "outcome": "won"}, "agent", True, 4_950),
]
"""Label, filters, sort, descending, and how many matching episodes come before the page (its cursor follows
the last of them)."""


def _rows(seed: int = 0) -> Iterator[tuple[dict[str, Any], list[dict[str, Any]]]]:
    """Each episode and its turns, made up but shaped as the server stores them."""
    rng = random.Random(seed)
    for n in range(1, EPISODES + 1):
        arm = rng.random() < 0.2
        answerer = rng.choice(["model", "model", "volunteer", "volunteer_then_model"])
        if arm:
            config = {"env": "arm", "task": rng.choice(["task1", "task2", "task3"]), "params": {}, "pace": "fast"}
        else:
            variant = rng.choice(["standard", "ambiguous", "multiround"])
            config = {
                "env": "alfworld",
                "dialect": "paper",
                "variant": variant,
                "split": rng.choice(["train", "id", "ood"]),
            }
        created = START + timedelta(seconds=n * 90)
        finished = rng.random() < 0.95
        episode = {
            "id": n,
            "public_id": f"e{n:015d}",
            "run_id": RUNS[n // 10 % len(RUNS)] if n % 10 == 0 else None,
            "env": config["env"],
            "seed": n,
            "seed_chosen": True,
            "task": "put some mug on the desk." if not arm else "move the red block into the green bowl.",
            "observation": "You are in the middle of a room.",
            "config": config,
            "public_settings": config,
            "answerer": answerer,
            "agent": "arm-expert" if arm else rng.choice(AGENTS[:4]),
            "status": "finished" if finished else "running",
            "outcome": rng.choice(["won", "won", "lost", "truncated"]) if finished else None,
            "total_reward": float(rng.random() < 0.5),
            "created_at": created,
            "ended_at": created + timedelta(seconds=60) if finished else None,
        }
        rare = f" near the {RARE} lamp" if n % 1000 == 0 else ""
        turns = []
        for index in range(TURNS):
            kind = ("think", "ask", "act")[index % 3]
            volunteer = rng.choice(VOLUNTEERS) if kind == "ask" and answerer != "model" else None
            said = {
                "think": f"think: I need to find the mug{rare}.",
                "ask": "ask: Where is the mug?",
                "act": f"go to {rng.choice(['drawer', 'cabinet', 'shelf', 'countertop'])} {rng.randint(1, 9)}",
            }[kind]
            turns.append(
                {
                    "episode_id": n,
                    "index": index,
                    "kind": kind,
                    "text": said,
                    "reply": "OK." if kind == "think" else f"The mug {rng.randint(1, 3)} is in cabinet {index}.",
                    "actor": "volunteer" if volunteer else ("model" if kind == "ask" else "env"),
                    "volunteer": volunteer,
                    "reward": 0.0,
                    "created_at": created,
                    "replied_at": created,
                }
            )
        yield episode, turns


def _runs() -> list[dict[str, Any]]:
    return [
        {
            "id": run,
            "status": "done",
            "agent_name": "aba",
            "agent_config": {},
            "agent_options": {},
            "episode": {"env": "alfworld"},
            "rooms": [],
            "seeds": [],
            "code_version": "bench",
            "created_at": START,
        }
        for run in RUNS
    ]


def _fill_sqlite(engine: Engine) -> None:
    """Bulk-load as a migration finds rows already there: the search index is built once, after the turns."""
    trigger = f"{SEARCH_TABLE}_insert"
    with engine.begin() as connection:
        connection.exec_driver_sql("PRAGMA synchronous = OFF")  # a bulk load: durability is not what is measured
        create = connection.exec_driver_sql(f"SELECT sql FROM sqlite_master WHERE name = '{trigger}'").scalar_one()
        connection.exec_driver_sql(f"DROP TRIGGER {trigger}")
        episodes, turns = [], []
        for episode, its_turns in _rows():
            episodes.append(episode)
            turns.extend(its_turns)
        connection.execute(insert(Run), _runs())
        connection.execute(insert(Episode), episodes)
        connection.execute(insert(Turn), turns)
        connection.exec_driver_sql(f"INSERT INTO {SEARCH_TABLE}({SEARCH_TABLE}) VALUES ('rebuild')")
        connection.exec_driver_sql(create)
        connection.exec_driver_sql("ANALYZE")  # the planner's statistics, as PRAGMA optimize keeps them in the server


def _quoted(columns: list[str]) -> str:
    return ", ".join(f'"{column}"' for column in columns)


def _fill_postgres(engine: Engine) -> None:
    episode_columns = list(next(_rows())[0])
    turn_columns = list(next(_rows())[1][0])
    with engine.begin() as connection:
        connection.execute(insert(Run), _runs())
    raw = engine.raw_connection()
    try:
        cursor = raw.cursor()
        with cursor.copy(f"COPY episodes ({_quoted(episode_columns)}) FROM STDIN") as episodes:  # type: ignore[attr-defined]
            turns: list[dict[str, Any]] = []
            for episode, its_turns in _rows():
                stored = {**episode, "config": json.dumps(episode["config"])}
                stored["public_settings"] = stored["config"]
                episodes.write_row([stored[c] for c in episode_columns])
                turns.extend(its_turns)
        with cursor.copy(f"COPY turns ({_quoted(turn_columns)}) FROM STDIN") as copy:  # type: ignore[attr-defined]
            for turn in turns:
                copy.write_row([turn[c] for c in turn_columns])
        cursor.execute("SELECT setval('episodes_id_seq', (SELECT max(id) FROM episodes))")
        cursor.execute("ANALYZE")
        raw.commit()
    finally:
        raw.close()


def _timed(call: Callable[[], object]) -> list[float]:
    call()  # warm the caches and the statement cache once
    samples = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        call()
        samples.append((time.perf_counter() - start) * 1000)
    return samples


def _p95(samples: list[float]) -> float:
    return statistics.quantiles(samples, n=20, method="inclusive")[18]


def _cursor(session: Session, filters: EpisodeFilters, sort: Sort, descending: bool, depth: int) -> Cursor | None:
    """The cursor after the ``depth``-th matching episode (none: the first page)."""
    if not depth:
        return None
    columns = key_columns(sort)
    order = [column.desc() if descending else column.asc() for column in columns]
    key = session.execute(apply(select(*columns), filters).order_by(*order).offset(depth - 1).limit(1)).one()
    return Cursor(sort, descending, False, tuple(key))


def _measure(url: str, fill: Callable[[Engine], None], name: str) -> list[Figure]:
    upgrade_database(url)
    engine = create_engine(url)
    app = create_app(Settings(database_url=url))
    try:
        start = time.perf_counter()
        fill(engine)
        filled = time.perf_counter() - start
        with Session(engine) as session, TestClient(app, headers=RESEARCHER_HEADERS) as client:
            bare = _p95(_timed(lambda: session.execute(select(Episode).order_by(Episode.id.desc()).limit(PAGE)).all()))
            samples: dict[str, list[float]] = {}
            for label, filters, sort, descending, depth in PAGES:
                cursor = _cursor(session, EpisodeFilters.model_validate(filters), sort, descending, depth)
                query = {**filters, "sort": sort, "order": "desc" if descending else "asc", "limit": PAGE}
                if cursor is not None:
                    query["cursor"] = cursor.token()
                samples[label] = _timed(
                    lambda query=query: client.get("/api/review/episodes", params=query).raise_for_status()
                )
    finally:
        app.state.engine.dispose()
        engine.dispose()
    everything = [ms for page in samples.values() for ms in page]
    return [
        Figure(f"{name}: {EPISODES:,} episodes, {EPISODES * TURNS:,} turns stored in", filled, "s"),
        Figure(f"{name}: review table page p95, all {len(PAGES)}", _p95(everything), "ms", "bare page", bare, TARGET),
        *(Figure(f"{name}: {label}", _p95(page), "ms", "bare page", bare, TARGET) for label, page in samples.items()),
    ]


def run() -> list[Figure]:
    figures = []
    with tempfile.TemporaryDirectory() as scratch:
        figures += _measure(f"sqlite:///{Path(scratch) / 'bench.db'}", _fill_sqlite, "SQLite")
    with postgres_database() as url:
        figures += _measure(url, _fill_postgres, "PostgreSQL")
    return figures


if __name__ == "__main__":
    for figure in run():
        print(figure.line(), flush=True)
