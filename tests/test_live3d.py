"""The live 3D view: real MuJoCo, real viser servers, real websockets through the real server's port."""

from __future__ import annotations

import socket
import threading
import time

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from askloop.backend.core.config import DEV_RESEARCHER_TOKEN, Settings
from askloop.backend.live3d.bridge import SceneBridge
from askloop.backend.live3d.player import MOTION_FPS, duration, sample
from askloop.backend.live3d.viewer import Viewer
from askloop.backend.live3d.wire import SUBPROTOCOL, decode_window, is_pose_update, names
from askloop.backend.main import create_app
from askloop.sim.arm import ArmWorld
from tests.support.auth import RESEARCHER_HEADERS, evaluator_headers
from tests.support.ports import listening_ports
from tests.support.serving import server_process

ARM = {"env": "arm", "task": "task1", "params": {"x": 3}, "seed": 3}
MISS = "move_to(0.26, 0.48, 0.3, 0.45)"  # nothing there: the arm moves, the episode goes on
TARGET = "block_2"  # the target of ARM's seed, from ArmWorld.highlight()


def _socket(base: str, path: str, **kwargs) -> ClientConnection:
    return connect(
        base.replace("http://", "ws://") + path, subprotocols=[SUBPROTOCOL], max_size=None, max_queue=None, **kwargs
    )


def _backlog(ws: ClientConnection) -> set[str]:
    """Node names of the scene a new client is sent (up to viser's end-of-replay marker)."""
    seen: set[str] = set()
    while True:
        window = decode_window(ws.recv(timeout=5))
        seen |= names(window)
        if any(m["type"] == "ReplayDoneMessage" for m in window):
            return seen


def _updates(ws: ClientConnection, seconds: float) -> tuple[int, set[str]]:
    """Pose-update messages received in ``seconds``, and every node name they mention."""
    count, seen, end = 0, set(), time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        try:
            window = decode_window(ws.recv(timeout=left))
        except TimeoutError:
            break
        count += is_pose_update(window)
        seen |= names(window)
    return count, seen


def _port_open(port: int) -> bool:
    with socket.socket() as sock:
        return sock.connect_ex(("127.0.0.1", port)) == 0


def _wait_for(predicate, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def _motion(action: str) -> np.ndarray:
    world = ArmWorld(ARM["task"], ARM["params"])
    world.reset(seed=ARM["seed"])
    assert world.highlight() == [TARGET]
    return world.step(action)[4]["motion"]


def test_bridge_builds_handles_once_then_only_assigns_poses() -> None:
    world = ArmWorld("task3", {"x": 2, "y": 2})
    world.reset(seed=1)
    viewer = Viewer(1, world.model, world.snapshot(), title="Episode e-1", highlight=world.highlight())
    try:
        viewer.port("public")
        public = viewer._layers["public"][1]
        assert "/bodies/suction" in public.node_names and "/bodies/table" in public.node_names
        assert not any("hint_" in n for n in public.node_names)  # group-3 geoms stay out of the public layer
        port = viewer.port("researcher")
        researcher = viewer._layers["researcher"][1]
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None, max_queue=None) as ws:
            marked = {n.rsplit("/", 1)[0] for n in _backlog(ws) if n.endswith("/highlight")}
        targets = [h for h in world.highlight() if not h.startswith("hint_")]
        assert targets and marked == {
            f"/bodies/{t}" for t in targets
        }  # the hints need no mark: only this layer draws them
        hints = [h for h in world.highlight() if h.startswith("hint_")]
        assert hints and {f"/bodies/{h}" for h in hints} <= set(researcher.node_names)
        frames = world.step("move_to(0.3, 0.3, 0.6, 0.2)")[4]["motion"]
        assert isinstance(public, SceneBridge)
        assert public.assign(frames[0]) == 0  # the snapshot the bridge was built at
        assert 0 < public.assign(frames[len(frames) // 2]) < len(public.node_names)  # only what moved
    finally:
        viewer.close()


def test_playback_interpolates_at_real_speed() -> None:
    frames = _motion(MISS)
    assert np.allclose(sample(frames, 0.0), frames[0])
    assert np.allclose(sample(frames, 2 / MOTION_FPS), frames[2])
    assert np.allclose(sample(frames, 1e9), frames[-1])
    half = sample(frames, 2.5 / MOTION_FPS)
    assert np.allclose(half[:, :3], (frames[2, :, :3] + frames[3, :, :3]) / 2, atol=1e-6)
    assert np.allclose(np.linalg.norm(half[:, 3:], axis=1), 1.0, atol=1e-5)
    world = ArmWorld(ARM["task"], ARM["params"])
    world.reset(seed=ARM["seed"])
    viewer = Viewer(1, world.model, world.snapshot(), title="Episode e-1")
    try:
        start = time.monotonic()
        assert viewer.player.wait(viewer.player.enqueue(frames), timeout=30)
        elapsed = time.monotonic() - start
        assert duration(frames) <= elapsed < duration(frames) + 0.5
        assert viewer.player.ticks >= 30 * duration(frames)
        assert viewer.layers() == []  # nobody watched: no viser server, no scene updates
        viewer.watch()
        viewer.port()  # the first watcher's server starts with the scene at the latest pose
        bridge = viewer._layers["public"][1]
        assert np.allclose(bridge._last, frames[-1][bridge._ids])
    finally:
        viewer.close()


@pytest.mark.slow
def test_live_view_through_the_api_port(database_url: str) -> None:
    frames = _motion(MISS)
    with (
        server_process(database_url) as (base, process),
        httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=30) as api,
    ):
        evaluator = evaluator_headers(api)
        fast = api.post("/api/episodes", json={**ARM, "max_steps": 2}, headers=evaluator).json()["id"]
        slow = api.post("/api/episodes", json={**ARM, "max_steps": 1, "pace": "realtime"}).json()["id"]
        assert httpx.get(f"{base}/viser/{fast}/").status_code == 401
        assert httpx.get(f"{base}/viser/{slow}/", headers=evaluator).status_code == 404  # not its episode
        # The evaluator's page request sets the cookie that lets the client's websocket in.
        page = httpx.get(f"{base}/viser/{fast}/", headers=evaluator)
        assert page.status_code == 200 and "<title>Viser</title>" in page.text
        viewer_cookie = f"askloop_viewer={page.cookies['askloop_viewer']}"
        with pytest.raises(InvalidStatus) as refused:
            _socket(base, f"/viser/{fast}")
        assert refused.value.response.status_code == 401
        missing = api.get("/viser/999999/")
        assert missing.status_code == 404 and "no 3D view" in missing.json()["detail"]
        household = api.post("/api/episodes", json={"env": "alfworld", "seed": 1}).json()["id"]
        assert api.get(f"/viser/{household}/").status_code == 404

        assert httpx.get(f"{base}/viser/{fast}/researcher/").status_code == 401
        assert httpx.get(f"{base}/viser/{fast}/researcher/", headers=evaluator).status_code == 403
        with pytest.raises(InvalidStatus) as refused:
            _socket(base, f"/viser/{fast}/researcher")
        assert refused.value.response.status_code == 401
        with pytest.raises(InvalidStatus):
            _socket(base, f"/viser/{fast}/researcher?token=wrong")
        # The page, opened with the token, sets a cookie that lets the client's websocket (which drops the query) in.
        page = httpx.get(f"{base}/viser/{fast}/researcher/", headers=RESEARCHER_HEADERS)
        assert page.status_code == 200 and "askloop_researcher" in page.cookies
        assert DEV_RESEARCHER_TOKEN not in page.headers["set-cookie"]
        cookie = f"askloop_researcher={page.cookies['askloop_researcher']}"
        with _socket(base, f"/viser/{fast}/researcher", additional_headers={"Cookie": cookie}) as researcher:
            assert f"/bodies/{TARGET}/highlight" in _backlog(researcher)

        def layers_running() -> list[str]:
            viewer = api.get(f"/api/live3d/{fast}").json()["viewer"]
            return viewer["layers"] if viewer else []

        deadline = time.monotonic() + 10
        while layers_running() and time.monotonic() < deadline:  # the researcher's server stops once nobody watches
            time.sleep(0.05)
        known_ports = listening_ports(process.pid)

        with (
            _socket(base, f"/viser/{fast}", additional_headers={"Cookie": viewer_cookie}) as public,
            _socket(base, f"/viser/{fast}/researcher?token={DEV_RESEARCHER_TOKEN}") as researcher,
        ):
            public_nodes, researcher_nodes = _backlog(public), _backlog(researcher)
            live_ports = listening_ports(process.pid) - known_ports  # the two layers' servers
            assert {"/bodies/table", "/bodies/shoulder_link", "/bodies/suction", f"/bodies/{TARGET}"} <= public_nodes
            assert not any("highlight" in n for n in public_nodes)
            assert f"/bodies/{TARGET}/highlight" in researcher_nodes

            # A realtime step waits for its playback; a fast one returns at once and the view plays it.
            timing: dict[str, float] = {}

            def realtime_step() -> None:
                start = time.monotonic()
                httpx.post(
                    f"{base}/api/episodes/{slow}/steps", json={"text": MISS}, timeout=30, headers=RESEARCHER_HEADERS
                ).raise_for_status()
                timing["realtime"] = time.monotonic() - start

            waiter = threading.Thread(target=realtime_step)
            waiter.start()
            start = time.monotonic()
            step = api.post(f"/api/episodes/{fast}/steps", json={"text": MISS}).json()
            fast_elapsed = time.monotonic() - start
            assert not step["done"]
            count, seen = _updates(public, 1.0)
            assert count >= 30, count  # 60 updates/s are attempted
            assert any(n.startswith("/bodies/") for n in seen) and not any("highlight" in n for n in seen)
            assert _updates(researcher, 0.3)[0] > 0
            waiter.join()
            assert timing["realtime"] >= duration(frames) > fast_elapsed

            # The last step ends the episode: the view plays it out, then the viser server stops.
            assert api.post(f"/api/episodes/{fast}/steps", json={"text": MISS}).json()["truncated"]
            assert len(live_ports) == 2 and all(map(_port_open, live_ports))
            assert _wait_for(lambda: not any(map(_port_open, live_ports)), timeout=2 * duration(frames) + 3)
            assert api.get(f"/api/live3d/{fast}").json()["viewer"] is None

        # The slow episode ended with its realtime step, played out by then: its live viewer is closed (the reaper's
        # next pass), and a finished episode replays in the same viewer, from what was stored.
        assert _wait_for(lambda: api.get(f"/api/live3d/{slow}").json()["viewer"] is None, timeout=5)
        assert api.get(f"/viser/{slow}/").status_code == 200
        with _socket(base, f"/viser/{slow}", additional_headers=RESEARCHER_HEADERS) as public:
            assert "/bodies/suction" in _backlog(public)
            assert api.get(f"/api/live3d/{slow}").json()["viewer"]["mode"] == "replay"
            assert _updates(public, 1.0)[0] >= 20


def test_running_episode_restored_after_restart_gets_a_viewer(tmp_path) -> None:
    from askloop.backend.core.migrate import upgrade_database

    url = f"sqlite:///{tmp_path / 'askloop.db'}"
    upgrade_database(url)
    app = create_app(Settings(database_url=url))
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        episode = client.post("/api/episodes", json={**ARM, "max_steps": 5}).json()["id"]
        client.post(f"/api/episodes/{episode}/steps", json={"text": MISS}).raise_for_status()
    assert app.state.live3d.status(episode)["viewer"] is None  # shut down with the app
    app = create_app(Settings(database_url=url))  # a restart: no started() for this episode
    with (
        TestClient(app, headers=RESEARCHER_HEADERS) as client,
        client.websocket_connect(f"/viser/{episode}?token={DEV_RESEARCHER_TOKEN}", subprotocols=[SUBPROTOCOL]),
    ):
        viewer = client.get(f"/api/live3d/{episode}").json()["viewer"]
        assert viewer["mode"] == "live" and not viewer["playing"]  # at the stored move's end, then following
        client.post(f"/api/episodes/{episode}/steps", json={"text": MISS}).raise_for_status()
        assert client.get(f"/api/live3d/{episode}").json()["viewer"]["remaining_s"] > 0.8 * duration(_motion(MISS))
