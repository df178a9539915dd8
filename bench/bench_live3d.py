"""3D updates per second reaching 1 and 10 viewers through the API's relay, and memory per live arm viewer.

A real ``askloop serve`` runs an arm episode; 1 (then 10) websocket clients connect to
``/viser/{id}`` exactly as viser's web client does, and a ``move_to`` step is taken. Each client
counts the pose-update messages it receives during the playback, from its first to its last;
the baseline is the rate the episode's player attempted over the same playback (its ticks).
Memory is the resident-set growth per viewer over 20 live viewers, beside the growth per arm
world (the episode's own MuJoCo model and data), both measured here.
"""

from __future__ import annotations

import asyncio
import gc
import tempfile
import time
from pathlib import Path

import httpx
import websockets

from askloop.backend.core.migrate import upgrade_database
from askloop.backend.live3d.wire import SUBPROTOCOL, decode_window, is_pose_update
from bench.report import Figure
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import running_server

ARM = {"env": "arm", "task": "task1", "params": {"x": 3}, "seed": 3, "max_steps": 10_000}
MOVES = ("move_to(0.26, 0.48, 0.3, 0.45)", "move_to(0.3, 0.45, 0.26, 0.48)")
VIEWERS = 20  # for the memory figure


async def _watch(url: str, ready: asyncio.Event, stop: asyncio.Event) -> tuple[int, float]:
    """Pose updates received and the seconds between the first and the last of them."""
    connecting = websockets.connect(
        url, subprotocols=[SUBPROTOCOL], additional_headers=RESEARCHER_HEADERS, max_size=None, max_queue=None
    )
    async with connecting as ws:
        while not any(m["type"] == "ReplayDoneMessage" for m in decode_window(await ws.recv())):
            pass
        ready.set()
        count, first, last = 0, 0.0, 0.0
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.2)
            except TimeoutError:
                continue
            if is_pose_update(decode_window(raw)):
                last = time.perf_counter()
                first = first or last
                count += 1
        return count, last - first


async def _rates(base: str, api: httpx.AsyncClient, episode: int, clients: int, move: str) -> tuple[float, float]:
    """Mean updates/s each of ``clients`` viewers received during one move's playback, and the player's rate."""
    url = base.replace("http://", "ws://") + f"/viser/{episode}"
    stop = asyncio.Event()
    readies = [asyncio.Event() for _ in range(clients)]
    watchers = [asyncio.create_task(_watch(url, ready, stop)) for ready in readies]
    waiting = asyncio.ensure_future(asyncio.gather(*(ready.wait() for ready in readies)))
    await asyncio.wait([waiting, *watchers], return_when=asyncio.FIRST_COMPLETED)
    if not waiting.done():  # a watcher ended (refused, closed) before its viewer was ready: say why
        waiting.cancel()
        await asyncio.gather(*watchers)
    before = (await api.get(f"/api/live3d/{episode}")).json()["viewer"]["updates"]
    (await api.post(f"/api/episodes/{episode}/steps", json={"text": move})).raise_for_status()
    start = time.perf_counter()  # the step queued its motion just before it returned
    while True:
        await asyncio.sleep(0.01)
        status = (await api.get(f"/api/live3d/{episode}")).json()["viewer"]
        if not status["playing"]:
            break
    played = time.perf_counter() - start
    await asyncio.sleep(0.3)  # the last windows in flight
    stop.set()
    results = await asyncio.gather(*watchers)
    per_client = [(count - 1) / seconds for count, seconds in results if seconds > 0]
    return sum(per_client) / len(per_client), (status["updates"] - before) / played


async def _measure(base: str) -> dict[int, tuple[float, float]]:
    async with httpx.AsyncClient(base_url=base, headers=RESEARCHER_HEADERS, timeout=30) as api:
        episode = (await api.post("/api/episodes", json=ARM)).json()["id"]
        (await api.get(f"/viser/{episode}/")).raise_for_status()
        return {n: await _rates(base, api, episode, n, MOVES[i % 2]) for i, n in enumerate((1, 10))}


def _rss_mb() -> float:
    return int(Path("/proc/self/statm").read_text().split()[1]) * 4096 / 1e6


def _memory() -> tuple[float, float]:
    """Resident MB per live arm viewer (public layer), and per arm world, over ``VIEWERS`` of each."""
    from askloop.backend.live3d.viewer import Viewer
    from askloop.sim.arm import ArmWorld

    warm = ArmWorld("task1", {"x": 3})
    warm.reset(seed=0)
    Viewer(0, warm.model, warm.snapshot()).close()  # imports, client build check, caches
    gc.collect()
    start = _rss_mb()
    worlds = []
    for seed in range(VIEWERS):
        world = ArmWorld("task1", {"x": 3})
        world.reset(seed=seed)
        worlds.append(world)
    gc.collect()
    after_worlds = _rss_mb()
    viewers = [Viewer(i, w.model, w.snapshot(), highlight=w.highlight()) for i, w in enumerate(worlds)]
    time.sleep(0.5)
    gc.collect()
    after_viewers = _rss_mb()
    for viewer in viewers:
        viewer.close()
    return (after_viewers - after_worlds) / VIEWERS, (after_worlds - start) / VIEWERS


def run() -> list[Figure]:
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/bench.db"
        upgrade_database(url)
        with running_server(url) as base:
            rates = asyncio.run(_measure(base))
    per_viewer, per_world = _memory()
    figures = [
        Figure(
            f"3D updates/s received by each of {n} viewer{'s' if n > 1 else ''} (relay)",
            received,
            "updates/s",
            "player's attempted rate",
            attempted,
            ">= 30 updates/s" if n == 10 else "",
        )
        for n, (received, attempted) in rates.items()
    ]
    figures.append(Figure("memory per live arm viewer", per_viewer, "MB", "memory per arm world", per_world))
    return figures


if __name__ == "__main__":
    for figure in run():
        print(figure.line())
