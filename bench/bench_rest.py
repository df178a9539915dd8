"""REST steps per second with durable commits (SQLite, PostgreSQL) beside a bare FastAPI endpoint."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import httpx
from sqlalchemy import create_engine, text

from askloop.backend.core.migrate import upgrade_database
from bench.report import Figure
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import ROOT, free_port, running_server

REQUESTS = 500
ROUNDS = 4
POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432"


def _rate(client: httpx.Client, url: str, bodies: list[dict]) -> float:
    start = time.perf_counter()
    for body in bodies:
        client.post(url, json=body).raise_for_status()
    return len(bodies) / (time.perf_counter() - start)


@contextmanager
def _bare_server():
    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "bench.bare_app", str(port)], cwd=ROOT)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=RESEARCHER_HEADERS) as client:
            for _ in range(100):
                try:
                    client.get("/docs")
                    break
                except httpx.TransportError:
                    time.sleep(0.1)
            yield client
    finally:
        process.terminate()
        process.wait()


def _compare(database_url: str) -> tuple[float, float]:
    """Best rates of askloop's steps and of the bare endpoint, measured in alternating rounds."""
    with (
        running_server(database_url) as base,
        httpx.Client(base_url=base, headers=RESEARCHER_HEADERS) as askloop,
        _bare_server() as bare,
    ):
        created = askloop.post("/api/episodes", json={"env": "alfworld", "seed": 1, "max_steps": 10_000}).json()
        commands = ["look", "inventory", created["admissible_commands"][0], "think: hmm"]
        steps = [{"text": commands[i % len(commands)]} for i in range(REQUESTS)]
        step_url = f"/api/episodes/{created['id']}/steps"
        _rate(askloop, step_url, steps[:50]), _rate(bare, "/echo", steps[:50])  # warm up
        askloop_rates, bare_rates = [], []
        for _ in range(ROUNDS):
            bare_rates.append(_rate(bare, "/echo", steps))
            askloop_rates.append(_rate(askloop, step_url, steps))
        return max(askloop_rates), max(bare_rates)


@contextmanager
def postgres_database():
    name = f"askloop_bench_{uuid.uuid4().hex[:8]}"
    admin = create_engine(f"{POSTGRES}/postgres", isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield f"{POSTGRES}/{name}"
    finally:
        with admin.connect() as connection:
            connection.execute(text(f'DROP DATABASE "{name}" WITH (FORCE)'))
        admin.dispose()


def run() -> list[Figure]:
    figures = []
    with tempfile.TemporaryDirectory() as scratch:
        sqlite_url = f"sqlite:///{Path(scratch) / 'bench.db'}"
        upgrade_database(sqlite_url)
        askloop, bare = _compare(sqlite_url)
        figures.append(
            Figure(
                "REST steps/s, SQLite (WAL, synchronous=FULL)",
                askloop,
                "req/s",
                "bare FastAPI JSON endpoint",
                bare,
                ">= 0.40 of bare",
            )
        )
    with postgres_database() as postgres_url:
        upgrade_database(postgres_url)
        askloop, bare = _compare(postgres_url)
        figures.append(
            Figure("REST steps/s, PostgreSQL", askloop, "req/s", "bare FastAPI JSON endpoint", bare, ">= 0.40 of bare")
        )
    return figures
