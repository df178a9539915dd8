"""The episode observer behind the live 3D view: episode id to viewer, only while someone watches.

* ``started``: an arm episode gets a timeline (other worlds are ignored): when each of its motions
  ends playing at real speed, kept without a thread, a server or a port. An arm episode nobody
  watches holds nothing else.
* ``stepped``: a step's motion is added to the timeline, and queued on the viewer's player if the
  episode has a viewer (in turn order: the service calls this holding the episode's lock); with
  ``"pace": "realtime"`` the step's HTTP response waits until the motion has played (the returned
  pacing: on the viewer's player, or on the timeline's clock).
* ``finished``: a viewer plays what it has queued, then closes; the timeline goes.
* ``viewer(episode_row_id)`` (for the relay, when someone opens the view): the episode's viewer,
  built from the database if it has none. A running episode's viewer starts where its timeline is
  (the motions still playing are played, the ones before skipped; with no timeline, after a
  restart, at the latest pose) and then follows new steps. A finished episode's viewer replays it
  once and holds the final state; ``replay_player`` gives its player, which jumps to a turn,
  pauses and plays (``player.Replay``).
* A viewer with no relay connection for ``linger_s`` seconds (a page's reload, say) is closed: its
  player thread stops. Each of its layers' viser servers is stopped once nobody watches that layer
  (within ``REAP_EVERY`` seconds).
* ``close``: every viewer stops (app shutdown).

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from askloop.backend.core.config import IDLE_EPISODE_S
from askloop.backend.live3d.player import MAX_BACKLOG, UPDATE_HZ, Player, Replay, duration
from askloop.backend.live3d.viewer import Viewer
from askloop.backend.services.live_worlds import Pacing, stored_options
from askloop.backend.store import episodes as episode_store
from askloop.sim.arm import ArmWorld
from askloop.sim.arm.motion import decode, encode
from askloop.sim.errors import AskloopError

REAP_EVERY = 0.25  # seconds
REALTIME_SLACK = 5.0  # seconds a realtime step waits beyond its motion before giving up
LINGER_S = 2.0  # seconds a viewer nobody watches is kept (a page reloading, a client reconnecting)
log = logging.getLogger("askloop.live3d")


class Live3DHub:
    """Follows episodes (an ``EpisodeObserver``) and owns their viewers."""

    def __init__(
        self,
        session_factory: sessionmaker[Session],
        *,
        linger_s: float = LINGER_S,
        idle_episode_s: float = IDLE_EPISODE_S,
        rate: float = UPDATE_HZ,
    ) -> None:
        self._sessions = session_factory
        self.linger_s = linger_s
        self.idle_episode_s = idle_episode_s
        self.rate = rate
        self._viewers: dict[int, Viewer] = {}  # the viewer new watchers of an episode get
        self._timelines: dict[int, _Timeline] = {}  # running arm episodes', watched or not
        self._draining: list[Viewer] = []  # viewers of finished episodes, closed once played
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
        with self._lock:
            self._timelines[episode_row_id] = _Timeline(realtime=options.pace == "realtime")
            old = self._viewers.pop(episode_row_id, None)
        if old is not None:
            old.close()

    def stepped(self, episode_row_id: int, info: dict[str, Any]) -> Pacing | None:
        motion = info.get("motion")
        if motion is None:
            return None
        frames = np.asarray(motion, dtype=np.float32)
        with self._lock:
            timeline = self._timelines.get(episode_row_id)
            ends = timeline.add(duration(frames)) if timeline is not None else None
            realtime = timeline is not None and timeline.realtime
            if episode_row_id in self._building:
                self._building[episode_row_id].append(frames)
                viewer = None
            else:
                viewer = self._viewers.get(episode_row_id)
        if viewer is not None:
            viewer.touch()
            seq = viewer.player.enqueue(frames)
            if realtime:
                timeout = viewer.player.remaining() + REALTIME_SLACK
                return lambda: viewer.player.wait(seq, timeout=timeout)
        if realtime and ends is not None:
            return lambda: time.sleep(max(0.0, ends - time.monotonic()))
        return None  # fast, or restored and nobody watching: a later view starts from the database

    def finished(self, episode_row_id: int) -> None:
        with self._lock:
            viewer = self._viewers.pop(episode_row_id, None)
            self._timelines.pop(episode_row_id, None)
            if viewer is not None:
                self._draining.append(viewer)
            if episode_row_id in self._building:
                self._ended_while_building.add(episode_row_id)

    # -- for the relay ---------------------------------------------------------------------

    def has_view(self, episode_row_id: int) -> bool:
        """Whether the episode is an arm episode (it has a 3D view), without building its viewer."""
        with self._sessions() as session:
            return episode_store.episode_env(session, episode_row_id) == "arm"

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
            viewer, blobs, running = self._rebuild(episode_row_id)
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
                self._ended_while_building.discard(episode_row_id)
        return viewer

    def _rebuild(self, episode_row_id: int) -> tuple[Viewer | None, list[bytes], bool]:
        with self._sessions() as session:
            if (state := episode_store.read_stored(session, episode_row_id, motion=True, env="arm")) is None:
                return None, [], False
            heading = episode_store.episode_heading(session, episode_row_id)
        title = f"Episode {heading.public_id}: {heading.task}" if heading.task else f"Episode {heading.public_id}"
        blobs = [turn.motion for turn in state.turns if turn.motion is not None]
        options = stored_options(state)
        world = options.build_world()
        assert isinstance(world, ArmWorld), "read_stored(env='arm') gives only arm episodes"
        world.reset(seed=state.seed)
        motions = [decode(blob) for blob in blobs]
        initial = world.snapshot()
        highlight = world.highlight()
        if state.running:
            with self._lock:
                realtime = getattr(options, "pace", "fast") == "realtime"
                timeline = self._timelines.setdefault(episode_row_id, _Timeline(realtime=realtime))
                first = len(motions) - min(timeline.playing(), len(motions))  # those before it have played
            poses = motions[first - 1][-1] if first else initial
            viewer = Viewer(
                episode_row_id, world.model, poses, title=title, highlight=highlight, mode="live", rate=self.rate
            )
            for motion in motions[first:]:
                viewer.player.enqueue(motion)
        else:
            before = [0]
            for turn in state.turns:
                before.append(before[-1] + (turn.motion is not None))
            replay = Replay(initial, motions, turn_starts=before[:-1])
            viewer = Viewer(
                episode_row_id,
                world.model,
                initial,
                title=title,
                highlight=highlight,
                mode="replay",
                replay=replay,
                rate=self.rate,
            )
        log.info(
            "live3d: rebuilt episode %s (%d moves, %.1f s)", episode_row_id, len(motions), sum(map(duration, motions))
        )
        return viewer, blobs, state.running

    def replay_player(self, episode_row_id: int) -> Player | None:
        """The player of a finished arm episode's replay (``LiveViewError`` if it is running); None if no arm episode."""
        viewer = self.viewer(episode_row_id)
        if viewer is None:
            return None
        if viewer.mode != "replay":
            raise LiveViewError("the episode is running: its 3D view is live, not a replay")
        viewer.touch()
        return viewer.player

    def status(self, episode_row_id: int) -> dict[str, Any]:
        """What the hub holds for an episode, for tests and operators (no privileged content, and no port: a local
        process that knew one could connect to that viser server without the relay's checks)."""
        with self._lock:
            viewer = self._viewers.get(episode_row_id)
            draining = [v for v in self._draining if v.episode_id == episode_row_id]
        if viewer is None and draining:
            viewer = draining[-1]
        if viewer is None or viewer.closed:
            return {"episode_row_id": episode_row_id, "viewer": None}
        return {
            "episode_row_id": episode_row_id,
            "viewer": {
                "mode": viewer.mode,
                "finished": viewer in draining,
                "layers": viewer.layers(),
                "researcher_layer": "researcher" in viewer.layers(),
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
        """Close the viewers nobody has watched for ``linger_s`` seconds and those of finished episodes once played,
        stop the viser servers of layers nobody watches, and forget the timelines of episodes idle for ``idle_episode_s`` (their worlds leave memory too)."""
        now = time.monotonic()
        with self._lock:
            done = [v for v in self._draining if v.player.idle or self._unwatched(v, now)]
            self._draining = [v for v in self._draining if v not in done]
            for episode_row_id, viewer in list(self._viewers.items()):
                if self._unwatched(viewer, now):
                    del self._viewers[episode_row_id]
                    done.append(viewer)
            for episode_row_id, timeline in list(self._timelines.items()):
                if now - timeline.used > self.idle_episode_s and not timeline.playing():
                    del self._timelines[episode_row_id]
            watched = [v for v in [*self._viewers.values(), *self._draining] if v not in done]
        for viewer in done:
            viewer.close()
        for viewer in watched:
            viewer.stop_unwatched_layers()

    def _unwatched(self, viewer: Viewer, now: float) -> bool:
        return viewer.connections == 0 and now - viewer.last_seen > self.linger_s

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


class _Timeline:
    """When a running arm episode's latest motions end, played one after another at real speed: a clock with no
    thread. A viewer opened later plays the motions still playing; a realtime step nobody watches waits on it."""

    __slots__ = ("ends", "realtime", "used")

    def __init__(self, *, realtime: bool) -> None:
        self.realtime = realtime
        self.ends: deque[float] = deque()  # of the motions not yet played out, oldest first
        self.used = time.monotonic()

    def add(self, seconds: float) -> float:
        """A motion of ``seconds`` is queued; when it ends (a backlog beyond the player's is cut, as the player does)."""
        now = self.used = time.monotonic()
        self.playing()
        start = min(self.ends[-1], now + MAX_BACKLOG) if self.ends else now
        self.ends.append(start + seconds)
        return self.ends[-1]

    def playing(self) -> int:
        """How many of the latest motions have not played out yet."""
        now = time.monotonic()
        while self.ends and self.ends[0] <= now:
            self.ends.popleft()
        return len(self.ends)


class _Rebuild:
    """The lock of one episode's viewer rebuild, and how many callers hold or wait for it."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.waiting = 0


class LiveViewError(AskloopError, RuntimeError):
    """A running episode's 3D view follows the episode: it cannot be paused or jump to a turn."""

    status = 409
