"""Real-speed playback of recorded motion, one thread per viewer.

A step's physics runs as fast as the machine allows and hands over its whole motion, (frames,
nbody, 7) at ``MOTION_FPS``. The player queues motions and plays them back in order at real
speed: on each tick (``rate`` per second, 60 by default) it takes the pose at the current
playback time, interpolated between the two nearest recorded frames (positions linearly,
quaternions by normalised lerp), and hands it to ``apply``. ``wait`` blocks until a queued motion
has been played, which is how ``"pace": "realtime"`` holds a step's response.

With ``replay`` set (a finished episode), the player plays the episode's motions once and stops
at the end, holding the final state; ``seek(turn)`` plays on from the poses at that turn (the
review page's "jump to the turn clicked" and its turn slider), ``pause`` and ``play`` stop and go
on (``play`` at the end starts again from the first turn), and ``state`` says where it is.

If a fast agent queues more than ``MAX_BACKLOG`` seconds of motion, the oldest queued moves
are dropped (the view jumps to where they ended): a watcher stays within a minute of the world.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from askloop.sim.arm.physics import MOTION_FPS

UPDATE_HZ = 60.0
MAX_BACKLOG = 60.0  # seconds of queued motion
log = logging.getLogger("askloop.live3d")


@dataclass(frozen=True)
class Replay:
    """What a replay plays: the initial poses and every motion in order, and where each turn starts."""

    initial: np.ndarray
    motions: Sequence[np.ndarray]
    turn_starts: Sequence[int] = ()
    """For each turn of the episode, how many of ``motions`` come before it (``seek`` jumps to a turn)."""

    def turn_of(self, motion: int) -> int:
        """The turn whose motion is ``motion`` (by index): the last turn that starts at or before it."""
        return max((turn for turn, start in enumerate(self.turn_starts) if start <= motion), default=0)


@dataclass(frozen=True)
class ReplayState:
    """Where a replay is."""

    turn: int
    """The turn shown (from 0): the one whose motion plays, the one jumped to, or the last at the end."""
    turns: int
    playing: bool
    ended: bool
    """It played to the end and holds the final state."""


def duration(frames: np.ndarray, fps: float = MOTION_FPS) -> float:
    """Seconds of real time a motion of ``len(frames)`` frames takes to play."""
    return max(len(frames) - 1, 0) / fps


def sample(frames: np.ndarray, t: float, fps: float = MOTION_FPS) -> np.ndarray:
    """The (nbody, 7) pose ``t`` seconds into ``frames``, interpolated between recorded frames."""
    f = min(max(t * fps, 0.0), len(frames) - 1)
    i = min(int(f), len(frames) - 2) if len(frames) > 1 else 0
    a = f - i
    if len(frames) == 1 or a <= 0.0:
        return frames[i].copy()
    p, q = frames[i], frames[i + 1]
    out = np.empty_like(p)
    out[:, :3] = (1 - a) * p[:, :3] + a * q[:, :3]
    q1, q2 = p[:, 3:], q[:, 3:]
    sign = np.where(np.sum(q1 * q2, axis=1, keepdims=True) < 0, -1.0, 1.0)
    quat = (1 - a) * q1 + a * sign * q2
    out[:, 3:] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    return out


class Player:
    """Plays queued motions at real speed, calling ``apply(poses)`` ``rate`` times a second while it plays."""

    def __init__(
        self,
        poses: np.ndarray,
        apply: Callable[[np.ndarray], None],
        *,
        rate: float = UPDATE_HZ,
        replay: Replay | None = None,
        fps: float = MOTION_FPS,
        name: str = "live3d-player",
    ) -> None:
        self.poses = np.array(poses, dtype=np.float32)
        self.rate = rate
        self.fps = fps
        self.ticks = 0
        """Ticks that handed a pose to ``apply`` (the update rate the player attempts)."""
        self.jumped_to: int | None = None
        """The turn of the last ``seek``."""
        self._apply = apply
        self._replay = replay
        self._turn = 0  # a replay's turn shown
        self._motion = -1  # the index in the replay's motions of the one last started
        self._paused: float | None = None  # a paused replay: seconds into its current motion (0 if none plays)
        self._queue: deque[tuple[int, np.ndarray]] = deque()
        self._cond = threading.Condition()
        self._queued = 0  # sequence number of the last motion queued
        self._played = 0  # every motion up to this sequence number has been played
        self._current: tuple[int, np.ndarray, float] | None = None  # (seq, frames, start time)
        self._idle_since = time.monotonic()
        self._closed = False
        if replay is not None:
            for motion in replay.motions:
                self._enqueue_locked(motion)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def enqueue(self, frames: np.ndarray) -> int:
        """Queue a motion; returns its sequence number for ``wait``."""
        with self._cond:
            seq = self._enqueue_locked(np.asarray(frames, dtype=np.float32))
            self._cond.notify_all()
            return seq

    def _enqueue_locked(self, frames: np.ndarray) -> int:
        self._queued += 1
        self._queue.append((self._queued, frames))
        while len(self._queue) > 1 and sum(duration(f, self.fps) for _, f in self._queue) > MAX_BACKLOG:
            self._queue.popleft()
        return self._queued

    def _replaying(self) -> Replay:
        if self._replay is None:
            raise ValueError("only a replay can jump to a turn, pause or play")
        return self._replay

    def seek(self, turn: int) -> None:
        """A replay: go on from where the world was when turn ``turn`` began (paused there, if it was paused)."""
        replay = self._replaying()
        motions, starts = replay.motions, replay.turn_starts
        start = starts[turn] if turn < len(starts) else len(motions)
        with self._cond:
            self.poses = np.array(motions[start - 1][-1] if start else replay.initial, dtype=np.float32)
            self._apply(self.poses)
            self._queue.clear()
            self._current = None
            for motion in motions[start:]:
                self._enqueue_locked(motion)
            self._motion = start - 1
            self._turn = min(turn, max(len(starts) - 1, 0))
            if self._paused is not None:
                self._paused = 0.0
            self._idle_since = time.monotonic()
            self.jumped_to = turn
            self._cond.notify_all()

    def pause(self) -> None:
        """A replay: stop where it is (the pose stays)."""
        self._replaying()
        with self._cond:
            if self._paused is None:
                self._paused = 0.0 if self._current is None else time.monotonic() - self._current[2]

    def play(self) -> None:
        """A replay: go on from where it was paused; at the end, start again from the first turn."""
        self._replaying()
        if self.state().ended:
            self.seek(0)
        with self._cond:
            if self._paused is not None and self._current is not None:
                seq, frames, _start = self._current
                self._current = (seq, frames, time.monotonic() - self._paused)
            self._paused = None
            self._cond.notify_all()

    def state(self) -> ReplayState:
        """Where a replay is."""
        replay = self._replaying()
        with self._cond:
            ended = self._current is None and not self._queue
            turns = len(replay.turn_starts)
            turn = max(turns - 1, 0) if ended and self._motion >= len(replay.motions) - 1 else self._turn
            return ReplayState(turn=turn, turns=turns, playing=self._paused is None and not ended, ended=ended)

    def wait(self, seq: int, timeout: float | None = None) -> bool:
        """Block until motion ``seq`` has been played (or the player closed); False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._played >= seq or self._closed, timeout)

    def remaining(self) -> float:
        """Seconds of queued and unfinished motion."""
        with self._cond:
            left = sum(duration(f, self.fps) for _, f in self._queue)
            if self._current is not None:
                _seq, frames, start = self._current
                played = time.monotonic() - start if self._paused is None else self._paused
                left += max(0.0, duration(frames, self.fps) - played)
            return left

    @property
    def idle(self) -> bool:
        """Nothing playing and nothing queued."""
        with self._cond:
            return self._current is None and not self._queue

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def _next(self, now: float) -> tuple[int, np.ndarray, float] | None:
        """The motion to play now, starting the next queued one when due; None if idle or paused."""
        if self._paused is not None:
            return None
        if self._current is None and self._queue:
            seq, frames = self._queue.popleft()
            self._current = (seq, frames, now)
            if self._replay is not None:
                self._motion += 1
                self._turn = self._replay.turn_of(self._motion)
        return self._current

    def _run(self) -> None:
        period = 1.0 / self.rate
        next_tick = time.monotonic()
        while True:
            with self._cond:
                if self._closed:
                    return
                now = time.monotonic()
                current = self._next(now)
                if current is None:
                    self._cond.wait()
                    next_tick = time.monotonic()
                    continue
                seq, frames, start = current
                elapsed = now - start
                finished = elapsed >= duration(frames, self.fps)
                poses = frames[-1].copy() if finished else sample(frames, elapsed, self.fps)
            try:
                self._apply(poses)
            except Exception:  # a viewer that is shutting down; the player is closed next
                log.exception("live3d: applying a pose failed")
            with self._cond:
                self.poses = poses
                self.ticks += 1
                if finished:
                    self._current = None
                    self._played = seq
                    self._idle_since = time.monotonic()
                    self._cond.notify_all()
                    continue  # start the next motion on this tick's clock
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < -period:  # fell behind (a busy machine): do not burst to catch up
                next_tick = time.monotonic()
            elif delay > 0:
                time.sleep(delay)
