"""Soak: 2,000 abandoned episodes of both worlds against one server; its memory, threads and files level off.

Each episode is created, given one turn (an arm episode one move, which its live 3D viewer plays)
and never touched again. The server runs with ``ASKLOOP_IDLE_EPISODE_S`` = ``IDLE_S``, so an
abandoned world and its viewer (viser servers, player thread, ports) leave memory a few seconds
later. The server's resident memory, threads and open files are read from ``/proc`` at each
checkpoint, beside the figure after the first ``CHECKPOINTS[0]`` episodes.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

from askloop.backend.core.migrate import upgrade_database
from bench.report import Figure
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import running_server

CHECKPOINTS = (200, 500, 1000, 2000)
IDLE_S = 3.0
HOUSEHOLD = {"env": "alfworld", "max_steps": 100}
ARM = {"env": "arm", "task": "task1", "params": {"x": 3}, "seed": 3, "max_steps": 100}
MISS = "move_to(0.26, 0.48, 0.3, 0.45)"  # nothing there (seed 3): the arm moves, the episode goes on


def _server_pid() -> int:
    """The pid of the ``askloop serve`` this process started."""
    children = Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").read_text().split()
    for pid in children:
        if b"serve" in Path(f"/proc/{pid}/cmdline").read_bytes():
            return int(pid)
    raise RuntimeError("no askloop server among this process's children")


def _usage(pid: int) -> tuple[float, int, int]:
    """Resident memory (MiB), threads and open file descriptors of process ``pid``."""
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    rss_mib = int(status["VmRSS"].split()[0]) / 1024
    return rss_mib, int(status["Threads"]), len(os.listdir(f"/proc/{pid}/fd"))


@contextmanager
def _soak_server(database_url: str) -> Iterator[str]:
    before = os.environ.get("ASKLOOP_IDLE_EPISODE_S")
    os.environ["ASKLOOP_IDLE_EPISODE_S"] = str(IDLE_S)
    try:
        with running_server(database_url) as base:
            yield base
    finally:
        if before is None:
            del os.environ["ASKLOOP_IDLE_EPISODE_S"]
        else:
            os.environ["ASKLOOP_IDLE_EPISODE_S"] = before


def _abandon(client: httpx.Client, n: int) -> None:
    """Start episode ``n`` (household or arm, in turn), take one turn, and leave it."""
    body, turn = ({**HOUSEHOLD, "seed": n}, "look") if n % 2 == 0 else (ARM, MISS)
    created = client.post("/api/episodes", json=body)
    created.raise_for_status()
    client.post(f"/api/episodes/{created.json()['id']}/steps", json={"text": turn}).raise_for_status()


def run() -> list[Figure]:
    readings: dict[int, tuple[float, int, int]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        url = f"sqlite:///{Path(scratch) / 'soak.db'}"
        upgrade_database(url)
        with _soak_server(url) as base, httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=60) as client:
            pid = _server_pid()
            for n in range(CHECKPOINTS[-1]):
                _abandon(client, n)
                if n + 1 in CHECKPOINTS:
                    readings[n + 1] = _usage(pid)
    first = CHECKPOINTS[0]
    base_rss, base_threads, base_fds = readings[first]
    figures = []
    for count, (rss, threads, fds) in readings.items():
        baseline = f"after {first}"
        figures += [
            Figure(f"soak: server RSS after {count} abandoned episodes", rss, "MiB", baseline, base_rss, "flat"),
            Figure(f"soak: server threads after {count}", threads, "threads", baseline, base_threads, "flat"),
            Figure(f"soak: server open files after {count}", fds, "fds", baseline, base_fds, "flat"),
        ]
    return figures
