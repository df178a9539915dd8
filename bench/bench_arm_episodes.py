"""Live arm episodes nobody watches, from one evaluator key: the server's memory and threads with 500 of them beside 50.

The researcher sets the key's quotas (``PATCH /api/keys/{id}``) to allow 500 live arm episodes; each episode is
created with the key and given one move, then left running (nobody opens its 3D view). A live arm episode nobody
watches should hold its world and nothing more: no viser server, no player thread, no port. The server's resident
memory and threads are read from ``/proc`` before the first episode and after the 50th and the 500th; the 501st is
over the key's quota, a 429 naming it.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import httpx

from askloop.backend.core.migrate import upgrade_database
from bench.bench_soak import ARM, MISS, _server_pid, _usage
from bench.report import Figure
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import running_server

CHECKPOINTS = (50, 500)
QUOTAS = {"live_arm_episodes": CHECKPOINTS[-1], "live_episodes": 1_000, "episodes_per_minute": 1_000}
"""The key's, set by the researcher: its live arm episodes are the quota reached (of its live episodes, every one
is an arm episode), made faster than the server's default quota of episodes a minute allows."""


def evaluator_key(researcher: httpx.Client) -> dict[str, str]:
    """A new evaluator key with ``QUOTAS``, set by the researcher: its headers."""
    made = researcher.post("/api/keys", json={"name": "arm bench"}).raise_for_status().json()
    researcher.patch(f"/api/keys/{made['id']}", json={"quotas": QUOTAS}).raise_for_status()
    return {"Authorization": f"Bearer {made['key']}"}


def live_arm_episodes(client: httpx.Client, count: int) -> None:
    """Start ``count`` arm episodes, one move each, and leave them running."""
    for n in range(count):
        created = client.post("/api/episodes", json={**ARM, "seed": n % 8})
        created.raise_for_status()
        client.post(f"/api/episodes/{created.json()['id']}/steps", json={"text": MISS}).raise_for_status()


def readings() -> tuple[tuple[float, int, int], dict[int, tuple[float, int, int]]]:
    """The server's (RSS MiB, threads, open files) before any episode, and at each checkpoint."""
    with tempfile.TemporaryDirectory() as scratch:
        url = f"sqlite:///{Path(scratch) / 'arm.db'}"
        upgrade_database(url)
        with running_server(url) as base, httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=60) as api:
            api.headers.update(evaluator_key(api))
            pid = _server_pid()
            live_arm_episodes(api, 1)  # the first arm world loads MuJoCo and its worker threads
            before, taken, at = _usage(pid), 1, {}
            for checkpoint in CHECKPOINTS:
                live_arm_episodes(api, checkpoint - taken)
                taken = checkpoint
                at[checkpoint] = _usage(pid)
            over = api.post("/api/episodes", json=ARM)
            if over.status_code != 429 or over.json().get("quota") != "live_arm_episodes":
                raise RuntimeError(f"the episode past the key's quota was not refused: {over.status_code} {over.text}")
    return before, at


def run() -> list[Figure]:
    before, at = readings()
    (rss_small, threads_small, _), (rss_large, threads_large, _) = at[CHECKPOINTS[0]], at[CHECKPOINTS[-1]]
    small, large = CHECKPOINTS
    return [
        Figure(f"{large} live arm episodes: server RSS growth", rss_large - before[0], "MiB",
               f"{small}", rss_small - before[0], "under 250 MiB"),
        Figure(f"{large} live arm episodes: server threads", threads_large, "threads",
               f"{small}", threads_small, "under 60"),
    ]  # fmt: skip
