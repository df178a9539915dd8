"""Exports on PostgreSQL: ``askloop export`` of N turns, its rate beside a plain ``COPY ... TO STDOUT`` of the same
rows, and its peak memory beside the same export of one episode's turns (constant memory: a ratio near 1).

The turns are bulk-loaded with ``COPY ... FROM STDIN`` (episodes through SQLAlchemy, so that every column the
models fill gets its value). The export runs as the CLI, in a subprocess: its rate counts from the first byte it
writes to the last (start-up aside), its peak RSS comes from ``wait4``. The default run exports 100,000 turns;
``python -m bench.bench_export --turns 1000000`` gives the figures in bench/README.md.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from datetime import UTC, datetime, timedelta

import psycopg
from sqlalchemy import create_engine, insert

from askloop.backend.core.migrate import upgrade_database
from askloop.backend.models import Episode, Turn
from bench.bench_rest import postgres_database
from bench.report import Figure
from tests.support.serving import ROOT

TURNS = 100_000
TURNS_PER_EPISODE = 50
LOAD_BLOCK = 10_000
COLUMNS = [c.name for c in Turn.__table__.columns if c.name != "motion"]  # what the export of turns writes
LOADED = ("episode_id", "index", "kind", "text", "reply", "actor", "volunteer", "reward", "created_at", "replied_at")
_SAYINGS = [
    (
        "think",
        "think: To solve the task, I need to find and take a mug, then put it in the coffeemachine.",
        "OK.",
        "env",
    ),
    ("ask", "ask: Where is the mug?", "mug 1 is in countertop 2, mug 2 is in cabinet 4.", "model"),
    ("act", "go to countertop 2", "On the countertop 2, you see a mug 1, a peppershaker 3, and a spatula 1.", "env"),
    ("act", "take mug 1 from countertop 2", "You pick up the mug 1 from the countertop 2.", "env"),
]


def load(database_url: str, turns: int) -> None:
    """``turns`` turns in episodes of ``TURNS_PER_EPISODE``."""
    episodes = -(-turns // TURNS_PER_EPISODE)
    start = datetime(2026, 12, 15, tzinfo=UTC)
    engine = create_engine(database_url)
    with engine.begin() as connection:
        rows = [
            {"env": "alfworld", "seed": n, "task": "put a mug in coffeemachine.", "observation": "You are in a room.",
             "config": {"variant": "standard"}, "public_settings": {}, "answerer": "model", "status": "finished",
             "outcome": "won", "created_at": start}
            for n in range(episodes)
        ]  # fmt: skip
        connection.execute(insert(Episode), rows)
    engine.dispose()
    with psycopg.connect(_libpq(database_url)) as connection, connection.cursor() as cursor:
        first = cursor.execute("SELECT min(id) FROM episodes").fetchone()[0]  # type: ignore[index]
        fields = ", ".join(f'"{c}"' for c in LOADED)
        with cursor.copy(f"COPY turns ({fields}) FROM STDIN") as copy:
            for block in range(0, turns, LOAD_BLOCK):
                lines = []
                for n in range(block, min(block + LOAD_BLOCK, turns)):
                    kind, text, reply, actor = _SAYINGS[n % len(_SAYINGS)]
                    at = (start + timedelta(seconds=n)).isoformat()
                    episode, index = divmod(n, TURNS_PER_EPISODE)
                    lines.append(f"{first + episode}\t{index}\t{kind}\t{text}\t{reply}\t{actor}\t\\N\t0\t{at}\t{at}\n")
                copy.write("".join(lines))  # COPY's text format, a block at a time: no per-row adaptation


def _libpq(database_url: str) -> str:
    return database_url.replace("postgresql+psycopg://", "postgresql://")


def export_run(database_url: str, fmt: str, *filters: str) -> tuple[int, float, float]:
    """Run ``askloop export --table turns``: (bytes written, seconds from its first byte to its last, peak RSS MiB)."""
    command = [sys.executable, "-m", "askloop.backend", "export", "--table", "turns", "--format", fmt, *filters]
    env = {**os.environ, "ASKLOOP_DATABASE_URL": database_url}
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE)
    assert process.stdout is not None
    size = len(process.stdout.read(1))  # blocks until the export starts writing
    began = time.perf_counter()
    while chunk := process.stdout.read1(1 << 20):
        size += len(chunk)
    seconds = time.perf_counter() - began
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    assert process.returncode == 0, f"askloop export failed ({process.returncode})"
    return size, seconds, usage.ru_maxrss / 1024


def copy_rate(database_url: str, query: str, rows: int) -> float:
    """Rows per second of ``COPY (query) TO STDOUT`` read through psycopg."""
    with psycopg.connect(_libpq(database_url)) as connection, connection.cursor() as cursor:
        began = time.perf_counter()
        with cursor.copy(f"COPY ({query}) TO STDOUT WITH (FORMAT csv, HEADER)") as copy:
            for _ in copy:
                pass
        return rows / (time.perf_counter() - began)


def run(turns: int = TURNS) -> list[Figure]:
    with postgres_database() as url:
        upgrade_database(url)
        began = time.perf_counter()
        load(url, turns)
        loaded = turns / (time.perf_counter() - began)
        quoted = ", ".join(f'"{c}"' for c in COLUMNS)
        select = f"SELECT {quoted} FROM turns ORDER BY id"
        as_json = f"SELECT row_to_json(t) FROM ({select}) t"
        figures = [Figure(f"bulk load of {turns:,} turns (COPY FROM STDIN)", loaded, "rows/s")]
        for fmt, baseline, baseline_name in (
            ("csv", select, "COPY (SELECT ...) TO STDOUT, CSV"),
            ("jsonl", as_json, "COPY (SELECT row_to_json(...)) TO STDOUT"),
        ):
            _, seconds, peak = export_run(url, fmt)
            name = f"askloop export --table turns --format {fmt}, {turns:,} turns"
            figures.append(Figure(name, turns / seconds, "rows/s", baseline_name, copy_rate(url, baseline, turns)))
            _, _, small_peak = export_run(url, fmt, "--env", "arm")  # selects no episode
            figures.append(
                Figure(f"  its peak RSS ({fmt})", peak, "MiB", "an export of no row", small_peak, "ratio ≈ 1: flat")
            )
        return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--turns", type=int, default=TURNS)
    for figure in run(parser.parse_args().turns):
        print(figure.line(), flush=True)
