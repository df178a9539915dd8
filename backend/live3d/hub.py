"""The episode observer behind the live 3D view: episode id to viewer, from start to shutdown.

* ``started``: an arm episode gets a live viewer at its initial state (other worlds are ignored).
* ``stepped``: a step's motion is queued on the viewer's player (in turn order: the service calls
  this holding the episode's lock); with ``"pace": "realtime"`` the step's HTTP response waits
  until the viewer has played it (the returned pacing).
* ``finished``: the live viewer plays what it has queued, then its viser servers stop and their
  ports are freed (the reaper thread does this within ``REAP_EVERY`` seconds of the playback's end).
* ``viewer(episode_row_id)`` (for the relay): the live viewer, or, for an episode that has none
  (finished, or running but restored after a restart), a viewer rebuilt from the database:
  the world is built from the stored options and reset with the stored seed, and the stored
  motions are played in order at real speed. A finished episode's replay loops (final state
  held for two seconds, then from the start) and is closed once no relay connection has been
  open for ``idle_timeout`` seconds; ``seek`` plays it on from a given turn. A running episode's
  rebuilt viewer plays its history once and then follows new steps like a live one.
* A running episode's viewer that has played everything, has no relay connection and has had
  no step for ``idle_episode_s`` seconds is closed (its servers, thread and ports); opening the
  view again rebuilds it from the database.
* ``close``: every viewer stops (app shutdown).

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from askloop.backend.core.config import IDLE_EPISODE_S
from askloop.backend.live3d.player import UPDATE_HZ, Loop, duration
from askloop.backend.live3d.viewer import Viewer
from askloop.backend.services.live_worlds import Pacing, stored_options
from askloop.backend.store import episodes as episode_store
from askloop.sim.arm import ArmWorld
from askloop.sim.arm.motion import decode, encode

REAP_EVERY = 0.25  # seconds
REALTIME_SLACK = 5.0  # seconds a realtime step waits beyond its motion before giving up
log = logging.getLogger("askloop.live3d")


class Live3DHub:
    """Follows episodes (an ``EpisodeObserver``) and owns their viewers."""

    def __init__(
        self,
        session_factory: sessionmaker[Session],
        *,
        idle_timeout: float = 60.0,
        idle_episode_s: float = IDLE_EPISODE_S,
        rate: float = UPDATE_HZ,
    ) -> None:
        self._sessions = session_factory
        self.idle_timeout = idle_timeout
        self.idle_episode_s = idle_episode_s
        self.rate = rate
        self._viewers: dict[int, Viewer] = {}  # the viewer new watchers of an episode get
        self._realtime: set[int] = set()
        self._draining: list[Viewer] = []  # live viewers of finished episodes, closed once played
        self._building: dict[int, list[np.ndarray]] = {}  # motions stepped while a viewer is rebuilt
        self._ended_while_building: set[int] = set()
        self._rebuilds: dict[int, _Rebuild] = {}  # only while someone rebuilds or waits for the rebuild
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._reaper = threading.Thread(target=self._reap_loop, name="live3d-reaper", daemon=True)
        self._reaper.start()

    # -- EpisodeObserver -------------------------------------------------------------------

    def started(self, episode_row_id: int, env: Any, options: Any) -> None:
        if getattr(options, "env", None) != "arm":
            return
        world = env.world
        try:
            viewer = Viewer(episode_row_id, world.model, world.snapshot(), highlight=world.highlight(), rate=self.rate)
        except Exception:  # the episode is stored and playable; its view is rebuilt when someone opens it
            log.exception("live3d: could not start the viewer of episode %s", episode_row_id)
            return
        with self._lock:
            old = self._viewers.pop(episode_row_id, None)
            self._viewers[episode_row_id] = viewer
            if options.pace == "realtime":
                self._realtime.add(episode_row_id)
        if old is not None:
            old.close()

    def stepped(self, episode_row_id: int, info: dict[str, Any]) -> Pacing | None:
        motion = info.get("motion")
        if motion is None:
            return None
        with self._lock:
            if episode_row_id in self._building:
                self._building[episode_row_id].append(motion)
                return None
            viewer = self._viewers.get(episode_row_id)
            realtime = episode_row_id in self._realtime
        if viewer is None:
            return None  # restored, or idle, and nobody watching: a later view rebuilds from the database
        viewer.touch()
        seq = viewer.player.enqueue(np.asarray(motion, dtype=np.float32))
        if not realtime:
            return None
        timeout = viewer.player.remaining() + REALTIME_SLACK
        return lambda: viewer.player.wait(seq, timeout=timeout)

    def finished(self, episode_row_id: int) -> None:
        with self._lock:
            viewer = self._viewers.pop(episode_row_id, None)
            self._realtime.discard(episode_row_id)
            if viewer is not None:
                self._draining.append(viewer)
            if episode_row_id in self._building:
                self._ended_while_building.add(episode_row_id)

    # -- for the relay ---------------------------------------------------------------------

    def viewer(self, episode_row_id: int) -> Viewer | None:
        """The episode's viewer, rebuilt from the database if it has none; None if it is not an arm episode."""
        with self._lock:
            viewer = self._viewers.get(episode_row_id)
            if viewer is not None and not viewer.closed:
                return viewer
            rebuild = self._rebuilds.setdefault(episode_row_id, _Rebuild())
            rebuild.waiting += 1
        try:
            with rebuild.lock:  # one rebuild per episode at a time; other episodes go on
                return self._rebuild_once(episode_row_id)
        finally:
            with self._lock:
                rebuild.waiting -= 1
                if not rebuild.waiting:
                    del self._rebuilds[episode_row_id]

    def _rebuild_once(self, episode_row_id: int) -> Viewer | None:
        with self._lock:
            viewer = self._viewers.get(episode_row_id)
            if viewer is not None and not viewer.closed:
                return viewer
            self._building[episode_row_id] = []
        viewer = None
        try:
            viewer, blobs, running, realtime = self._rebuild(episode_row_id)
        finally:
            with self._lock:
                pending = self._building.pop(episode_row_id, [])
                if viewer is not None and running:
                    stored = set(blobs[-len(pending) :]) if pending else set()
                    for motion in pending:  # steps committed while rebuilding; skip those already read
                        if encode(motion) not in stored:
                            viewer.player.enqueue(motion)
                if viewer is not None and episode_row_id in self._ended_while_building:
                    self._draining.append(viewer)  # it finished meanwhile: play out, then close
                elif viewer is not None:
                    self._viewers[episode_row_id] = viewer
                    if realtime and running:
                        self._realtime.add(episode_row_id)
                self._ended_while_building.discard(episode_row_id)
        return viewer

    def _rebuild(self, episode_row_id: int) -> tuple[Viewer | None, list[bytes], bool, bool]:
        with self._sessions() as session:
            if (state := episode_store.read_stored(session, episode_row_id, motion=True, env="arm")) is None:
                return None, [], False, False
        blobs = [turn.motion for turn in state.turns if turn.motion is not None]
        running = state.running
        options = stored_options(state)
        world = options.build_world()
        assert isinstance(world, ArmWorld), "read_stored(env='arm') gives only arm episodes"
        world.reset(seed=state.seed)
        motions = [decode(blob) for blob in blobs]
        initial = world.snapshot()
        if running:
            viewer = Viewer(
                episode_row_id, world.model, initial, highlight=world.highlight(), mode="live", rate=self.rate
            )
            for motion in motions:
                viewer.player.enqueue(motion)
        else:
            before = [0]
            for turn in state.turns:
                before.append(before[-1] + (turn.motion is not None))
            loop = Loop(initial, motions, turn_starts=before[:-1])
            viewer = Viewer(
                episode_row_id,
                world.model,
                initial,
                highlight=world.highlight(),
                mode="replay",
                loop=loop,
                rate=self.rate,
            )
        log.info(
            "live3d: rebuilt episode %s (%d moves, %.1f s)", episode_row_id, len(motions), sum(map(duration, motions))
        )
        return viewer, blobs, running, getattr(options, "pace", "fast") == "realtime"

    def seek(self, episode_row_id: int, turn: int) -> bool | None:
        """Replay a finished arm episode from turn ``turn``; False if it is running (its view is live), None if no arm episode."""
        viewer = self.viewer(episode_row_id)
        if viewer is None:
            return None
        if viewer.mode != "replay":
            return False
        viewer.touch()
        viewer.player.seek(turn)
        return True

    def connected(self, viewer: Viewer) -> None:
        viewer.watch()

    def disconnected(self, viewer: Viewer) -> None:
        viewer.unwatch()

    def status(self, episode_row_id: int) -> dict[str, Any]:
        """What the hub holds for an episode, for tests and operators (no privileged content)."""
        with self._lock:
            viewer = self._viewers.get(episode_row_id)
            draining = [v for v in self._draining if v.episode_id == episode_row_id]
        if viewer is None and draining:
            viewer = draining[-1]
        if viewer is None or viewer.closed:
            return {"episode_row_id": episode_row_id, "viewer": None}
        ports = viewer.ports()
        return {
            "episode_row_id": episode_row_id,
            "viewer": {
                "mode": viewer.mode,
                "finished": viewer in draining,
                "port": ports.get("public"),
                "researcher_layer": "researcher" in ports,
                "connections": viewer.connections,
                "playing": not viewer.player.idle,
                "remaining_s": round(viewer.player.remaining(), 3),
                "updates": viewer.player.ticks,
                "jumped_to_turn": viewer.player.jumped_to,
            },
        }

    # -- shutdown --------------------------------------------------------------------------

    def _reap_loop(self) -> None:
        while not self._stop.wait(REAP_EVERY):
            try:
                self.reap()
            except Exception:
                log.exception("live3d: reaping viewers failed")

    def reap(self) -> None:
        """Close played-out viewers of finished episodes, and unwatched ones idle for longer than their timeout.

        Replays of finished episodes wait ``idle_timeout``; live viewers of running episodes
        ``idle_episode_s`` after their last step, once they have played it.
        """
        now = time.monotonic()
        with self._lock:
            done = [v for v in self._draining if v.player.idle]
            self._draining = [v for v in self._draining if v not in done]
            for episode_row_id, viewer in list(self._viewers.items()):
                if viewer.connections > 0:
                    continue
                replay_idle = viewer.mode == "replay" and now - viewer.last_seen > self.idle_timeout
                live_idle = (
                    viewer.mode == "live" and now - viewer.last_seen > self.idle_episode_s and viewer.player.idle
                )
                if replay_idle or live_idle:
                    del self._viewers[episode_row_id]
                    self._realtime.discard(episode_row_id)
                    done.append(viewer)
        for viewer in done:
            viewer.close()

    def counts(self) -> dict[str, int]:
        """How many viewers the hub holds (for tests, the soak benchmark and operators)."""
        with self._lock:
            return {"viewers": len(self._viewers), "draining": len(self._draining), "rebuilding": len(self._rebuilds)}

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            viewers = list(self._viewers.values()) + self._draining
            self._viewers, self._draining = {}, []
        for viewer in viewers:
            viewer.close()


class _Rebuild:
    """The lock of one episode's viewer rebuild, and how many callers hold or wait for it."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.waiting = 0
