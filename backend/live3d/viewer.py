"""One episode's 3D viewer: a viser server per layer while someone watches it, and the player driving them.

A layer's viser server runs only while a relay connection watches that layer: the first watcher
starts it (its scene built at the latest pose); once the last one has left, the hub's reaper stops
it and frees its port.
The public layer and the researcher layer (privileged highlights) never share a server, so a client
of the public one, or a local process that finds its port, is never sent a privileged node, and
the researcher layer's server runs only while a researcher (or the volunteer holding a question)
watches. Both listen on 127.0.0.1 on ports the OS picks, told to nobody; the API's relay is the
only way in from outside. Every tick of the player assigns the poses to each running layer inside
``server.atomic()`` and flushes, so one tick reaches each client as one websocket message. With no
layer running the ticks only keep the latest pose (playback time, and so realtime pacing, runs on).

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
from askloop.backend.live3d.player import UPDATE_HZ, Player, Replay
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
        title: str,
        highlight: Sequence[str] = (),
        mode: Mode = "live",
        replay: Replay | None = None,
        rate: float = UPDATE_HZ,
    ) -> None:
        self.episode_id = episode_id
        self.title = title
        """How the view names its episode: its public id and its task, as the pages do."""
        self.mode = mode
        self.created = time.monotonic()
        self.last_seen = self.created  # last time a relay connection opened or closed, or a motion came
        self._model = model
        self._highlight = list(highlight)
        self._lock = threading.Lock()
        self._layers: dict[Layer, tuple[viser.ViserServer, SceneBridge]] = {}
        self._watchers: dict[Layer, int] = {"public": 0, "researcher": 0}
        self._closed = False
        self._latest = np.array(poses, dtype=np.float32)
        self.player = Player(poses, self._apply, rate=rate, replay=replay, name=f"live3d-{episode_id}")

    @property
    def connections(self) -> int:
        """Relay connections watching any layer."""
        return sum(self._watchers.values())

    def layers(self) -> list[Layer]:
        """The layers whose viser server runs (those watched)."""
        with self._lock:
            return list(self._layers)

    def watch(self, layer: Layer = "public") -> None:
        """A relay connection opens on a layer (quick: its server starts with ``port``)."""
        with self._lock:
            if self._closed:
                raise ViewerClosedError(self.episode_id)
            self._watchers[layer] += 1
            self.last_seen = time.monotonic()

    def unwatch(self, layer: Layer = "public") -> None:
        """A relay connection closes (quick: a layer nobody watches is stopped by ``stop_unwatched_layers``)."""
        with self._lock:
            self._watchers[layer] -= 1
            self.last_seen = time.monotonic()

    def port(self, layer: Layer = "public") -> int:
        """The port of a layer's viser server, started (its scene built at the latest pose) if it is not running."""
        with self._lock:
            if self._closed:
                raise ViewerClosedError(self.episode_id)
            if layer not in self._layers:
                self._start_layer(layer, self._latest)
            return self._layers[layer][0].get_port()

    def stop_unwatched_layers(self) -> None:
        """Stop the servers of the layers nobody watches, freeing their ports."""
        with self._lock:
            unwatched = [layer for layer in self._layers if self._watchers[layer] == 0]
            stopping = [self._layers.pop(layer)[0] for layer in unwatched]
        for server in stopping:
            _stop(server)

    def _start_layer(self, layer: Layer, poses: np.ndarray) -> None:
        with _quiet_viser():
            server = viser.ViserServer(host="127.0.0.1", port=0, label=self.title, verbose=False)
        server.gui.configure_theme(control_width="small", show_share_button=False)
        server.gui.main_panel.minimize()  # folded away: on a phone it would cover a quarter of the view
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        server.scene.configure_default_lights(cast_shadow=False)
        what = "the gold box marks the target, which the agent is not shown" if layer == "researcher" else "live view"
        server.gui.add_markdown(f"**{self.title}** · {'replay' if self.mode == 'replay' else what}")
        bridge = SceneBridge(server.scene, self._model, poses, layer=layer, highlight=self._highlight)
        server.flush()
        self._layers[layer] = (server, bridge)

    def touch(self) -> None:
        """A step of the episode: the viewer is in use."""
        with self._lock:
            self.last_seen = time.monotonic()

    def _apply(self, poses: np.ndarray) -> None:
        with self._lock:
            self._latest = poses
            for server, bridge in self._layers.values():  # none while nobody watches: only the clock runs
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
            _stop(server)

    @property
    def closed(self) -> bool:
        return self._closed


def _stop(server: viser.ViserServer) -> None:
    with _quiet_viser():
        server.stop()


class ViewerClosedError(AskloopError, RuntimeError):
    def __init__(self, episode_id: int) -> None:
        super().__init__(f"the 3D viewer of episode {episode_id} has closed")
