"""One episode's 3D viewer: a viser server per layer, their scene bridges, and the player driving them.

The public layer's server starts with the viewer. The researcher layer (privileged highlights)
gets its own viser server, started the first time a researcher opens the view, so an
unauthenticated client can never be sent a privileged node: it is connected to a server that
has none. Both servers listen on 127.0.0.1 on ports the OS picks; the API's relay is the only way
in from outside. Every tick of the player assigns the poses to each layer inside
``server.atomic()`` and flushes, so one tick reaches each client as one websocket message.
While no relay connection is open the ticks only keep the latest pose (playback time, and so
realtime pacing, runs on regardless); the first connection brings the scene up to it.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections.abc import Sequence
from typing import Literal

import mujoco
import numpy as np
import viser

from askloop.backend.live3d.bridge import Layer, SceneBridge
from askloop.backend.live3d.player import UPDATE_HZ, Loop, Player
from askloop.sim.errors import AskloopError

Mode = Literal["live", "replay"]
CAMERA_POSITION = (1.3, -0.75, 0.75)
CAMERA_LOOK_AT = (0.5, 0.0, 0.08)
log = logging.getLogger("askloop.live3d")
_quiet = threading.Lock()


@contextlib.contextmanager
def _quiet_viser():
    """viser prints a banner on start and a line on stop to stdout; keep them out of the server's output."""
    with _quiet, contextlib.redirect_stdout(io.StringIO()) as captured:
        yield
    log.debug("viser: %s", captured.getvalue().strip())


class Viewer:
    """The viser servers of one episode, kept at the poses the player hands them."""

    def __init__(
        self,
        episode_id: int,
        model: mujoco.MjModel,
        poses: np.ndarray,
        *,
        highlight: Sequence[str] = (),
        mode: Mode = "live",
        loop: Loop | None = None,
        rate: float = UPDATE_HZ,
    ) -> None:
        self.episode_id = episode_id
        self.mode = mode
        self.created = time.monotonic()
        self.connections = 0
        self.last_seen = self.created  # last time a relay connection opened or closed, or a motion came
        self._model = model
        self._highlight = list(highlight)
        self._lock = threading.Lock()
        self._layers: dict[Layer, tuple[viser.ViserServer, SceneBridge]] = {}
        self._closed = False
        self._latest = np.array(poses, dtype=np.float32)
        self._start_layer("public", poses)
        self.player = Player(poses, self._apply, rate=rate, loop=loop, name=f"live3d-{episode_id}")

    def port(self, layer: Layer = "public") -> int:
        """The port of a layer's viser server, starting the researcher layer on first use."""
        with self._lock:
            if self._closed:
                raise ViewerClosedError(self.episode_id)
            if layer not in self._layers:
                self._start_layer(layer, self._latest)
            return self._layers[layer][0].get_port()

    def ports(self) -> dict[str, int]:
        with self._lock:
            return {layer: server.get_port() for layer, (server, _) in self._layers.items()}

    def _start_layer(self, layer: Layer, poses: np.ndarray) -> None:
        with _quiet_viser():
            server = viser.ViserServer(
                host="127.0.0.1", port=0, label=f"askloop episode {self.episode_id}", verbose=False
            )
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        server.scene.configure_default_lights(cast_shadow=False)
        what = "the gold box marks the target, which the agent is not shown" if layer == "researcher" else "live view"
        server.gui.add_markdown(f"**Episode {self.episode_id}** · {'replay' if self.mode == 'replay' else what}")
        bridge = SceneBridge(server.scene, self._model, poses, layer=layer, highlight=self._highlight)
        server.flush()
        self._layers[layer] = (server, bridge)

    def watch(self) -> None:
        """A relay connection opens: bring the scene to the latest pose before its client is sent the scene."""
        with self._lock:
            self.connections += 1
            self.last_seen = time.monotonic()
            self._assign(self._latest)

    def touch(self) -> None:
        """A step of the episode: the viewer is in use."""
        with self._lock:
            self.last_seen = time.monotonic()

    def unwatch(self) -> None:
        with self._lock:
            self.connections -= 1
            self.last_seen = time.monotonic()

    def _apply(self, poses: np.ndarray) -> None:
        with self._lock:
            self._latest = poses
            if self.connections > 0:  # nobody watching: keep the clock, skip the scene updates
                self._assign(poses)

    def _assign(self, poses: np.ndarray) -> None:
        for server, bridge in self._layers.values():
            with server.atomic():
                changed = bridge.assign(poses)
            if changed:
                server.flush()

    def close(self) -> None:
        """Stop the player and every viser server; their ports are free when this returns."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.player.close()
        with self._lock:
            layers, self._layers = list(self._layers.values()), {}
        for server, _ in layers:
            with _quiet_viser():
                server.stop()

    @property
    def closed(self) -> bool:
        return self._closed


class ViewerClosedError(AskloopError, RuntimeError):
    def __init__(self, episode_id: int) -> None:
        super().__init__(f"the 3D viewer of episode {episode_id} has closed")
