"""The physics of the tabletop: MuJoCo accessors, inverse kinematics, suction, and move_to.

Like dm_control's ``Physics``, this module knows bodies, joints and contacts, and nothing of
tasks or text. ``move_to`` executes Ravens' pick-and-place primitive physically: the six joint
servos follow inverse-kinematics waypoints, the cup probes down until it touches something,
suction holds a touched block by switching on a weld constraint, the block is carried, lowered
until it touches something, released, and the scene is simulated until it is at rest.

Between moves the world can ``sleep``: its ``MjModel`` and ``MjData`` (about 0.75 MiB) are freed, keeping the
layout, the weld poses a pick wrote into the model and the integration state before the last step; the next read
of ``model`` or ``data`` rebuilds them bit-identically, for one compile of a few ms (``_awake``).

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from askloop.sim.arm.scene import BLOCK_HALF, TIMESTEP, Layout, build_mjcf

DOWN = np.array([0.0, 0.0, -1.0])
HOME = np.array([0.2, 0.0, 0.35])  # cup tip between moves, just behind the workspace
CLEAR_Z = 0.2  # cup-tip height for carrying, above every rim, base and small stack
PROBE_BOTTOM = 0.003  # the cup never goes lower than this
SEED_Q = np.array([np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])  # tool down, facing +x
FRAME_EVERY = 8  # record every 8th step of 4 ms: 31.25 frames per simulated second
MOTION_FPS = 1.0 / (FRAME_EVERY * TIMESTEP)
CARRY_SPEED = 0.8  # m/s, mean speed of a transit segment
PROBE_SPEED = 0.3  # m/s, constant speed while probing down
SETTLE_SPEED = 0.01  # a body is at rest below this joint speed (m/s or rad/s)
MAX_SETTLE = 2.0  # seconds


INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
"""All that ``mj_step`` reads of ``MjData``: positions, velocities, controls, active welds and the solver's warm
start."""


@dataclass(frozen=True)
class MoveOutcome:
    """What a move_to did: the block it carried (None when the cup found nothing) and its motion."""

    picked: str | None
    # (frames, nbody, 7) xpos and xquat (wxyz), MOTION_FPS apart, start and end included
    frames: NDArray[np.float32]


class ArmPhysics:
    """One MuJoCo model and data of a layout, with the accessors the task rules need."""

    def __init__(self, layout: Layout) -> None:
        self._layout = layout
        m = mujoco.MjModel.from_xml_string(build_mjcf(layout))
        self._world: tuple[mujoco.MjModel, mujoco.MjData] | None = (m, mujoco.MjData(m))
        self._before_step = np.empty(mujoco.mj_stateSize(m, INTEGRATION))  # the integration state before mj_step
        self._eq_data = m.eq_data.copy()  # the weld poses a pick wrote into the model, kept while asleep
        self._tip = m.site("cup_tip").id
        self._cup = m.geom("cup").id
        self._blocks = {b.name: m.body(b.name).id for b in layout.blocks}
        self._weld = {b.name: m.equality(f"suck_{b.name}").id for b in layout.blocks}
        self._block_of_body = {i: n for n, i in self._blocks.items()}
        self._free_dofs = np.arange(6, m.nv)
        self._frames: list[NDArray[np.float32]] = []
        self._nstep = 0
        self.home_q = self.solve_ik(HOME, SEED_Q, mujoco.MjData(m))
        self.data.qpos[:6] = self.home_q
        self.data.ctrl[:] = self.home_q
        mujoco.mj_forward(m, self.data)
        self.settle()
        self._frames = []  # settling the new scene is no move's motion

    # -- sleeping ---------------------------------------------------------------------------
    @property
    def model(self) -> mujoco.MjModel:
        """The MuJoCo model, rebuilt if the world sleeps (a new object after each sleep)."""
        return self._awake()[0]

    @property
    def data(self) -> mujoco.MjData:
        return self._awake()[1]

    @property
    def asleep(self) -> bool:
        return self._world is None

    def sleep(self) -> None:
        """Free the model and data until the next read of either, keeping what rebuilds them bit-identically.

        Only between moves: a rebuild takes the last step again, so what was written into the data after it is lost.
        """
        if self._world is not None:
            self._eq_data = self._world[0].eq_data.copy()
            self._world = None

    def _awake(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        if self._world is None:
            m = mujoco.MjModel.from_xml_string(build_mjcf(self._layout))
            m.eq_data[:] = self._eq_data
            d = mujoco.MjData(m)
            # mj_step derives xpos and the rest from the state before it integrates: the last step, taken again,
            # leaves the same state and the same derived quantities
            mujoco.mj_setState(m, d, self._before_step, INTEGRATION)
            mujoco.mj_step(m, d)
            self._world = (m, d)
        return self._world

    # -- accessors -------------------------------------------------------------------------
    def position(self, body: str) -> NDArray[np.float64]:
        return np.array(self.data.body(body).xpos, dtype=np.float64)

    def snapshot(self) -> NDArray[np.float32]:
        """Every body's world position and quaternion (wxyz), shape (nbody, 7), float32."""
        return np.concatenate([self.data.xpos, self.data.xquat], axis=1).astype(np.float32)

    def tip(self) -> NDArray[np.float64]:
        return np.array(self.data.site_xpos[self._tip], dtype=np.float64)

    # -- inverse kinematics ----------------------------------------------------------------
    def solve_ik(
        self,
        target: NDArray[np.float64],
        q0: NDArray[np.float64],
        scratch: mujoco.MjData,
        iters: int = 60,
        tol: float = 1e-4,
    ) -> NDArray[np.float64]:
        """Joint angles putting the cup tip at ``target`` pointing down (damped least squares), worked out in
        ``scratch``, an ``MjData`` of the model whose arm joints it sets (the rest it leaves as they are)."""
        m, d = self.model, scratch
        q = q0.copy()
        jac = np.zeros((6, m.nv))
        for _ in range(iters):
            d.qpos[:6] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            axis = d.site_xmat[self._tip].reshape(3, 3)[:, 2]
            err = np.concatenate([target - d.site_xpos[self._tip], np.cross(axis, DOWN)])
            if np.abs(err).max() < tol:
                break
            mujoco.mj_jacSite(m, d, jac[:3], jac[3:], self._tip)
            j = jac[:, :6]
            q += j.T @ np.linalg.solve(j @ j.T + 1e-4 * np.eye(6), err)
        return q

    def _path(
        self,
        start: NDArray[np.float64],
        end: NDArray[np.float64],
        q0: NDArray[np.float64],
        scratch: mujoco.MjData,
        spacing: float = 0.04,
    ) -> NDArray[np.float64]:
        """IK solutions along the straight line from start to end, shape (n, 6), starting at q0."""
        n = max(2, int(np.ceil(np.linalg.norm(end - start) / spacing)) + 1)
        qs = [q0]
        for s in np.linspace(0.0, 1.0, n)[1:]:
            qs.append(self.solve_ik(start + s * (end - start), qs[-1], scratch))
        return np.array(qs)

    # -- stepping --------------------------------------------------------------------------
    def _step(self) -> None:
        m, d = self._awake()
        mujoco.mj_getState(m, d, self._before_step, INTEGRATION)
        mujoco.mj_step(m, d)
        self._nstep += 1
        if self._nstep % FRAME_EVERY == 0:
            self._frames.append(self.snapshot())

    def _drive(
        self, qs: NDArray[np.float64], duration: float, smooth: bool = True, stop: Callable[[], bool] | None = None
    ) -> bool:
        """Servo along the joint path ``qs`` in ``duration`` s; True if ``stop()`` ended it early."""
        n = max(1, round(duration / TIMESTEP))
        knots = np.linspace(0.0, 1.0, len(qs))
        for k in range(1, n + 1):
            s = k / n
            if smooth:
                s = s * s * s * (10 - 15 * s + 6 * s * s)  # minimum jerk
            self.data.ctrl[:] = [np.interp(s, knots, qs[:, j]) for j in range(6)]
            self._step()
            if stop is not None and stop():
                self.data.ctrl[:] = self.data.qpos[:6]
                return True
        return False

    def _touching(self, body: int | None) -> set[int]:
        """Bodies in contact with the cup (body None) or with ``body``, the cup excluded."""
        d = self.data
        if d.ncon == 0:
            return set()
        geoms = d.contact.geom[: d.ncon]
        bodies = self.model.geom_bodyid[geoms]
        rows, cols = np.nonzero(geoms == self._cup if body is None else bodies == body)
        other_geom, other_body = geoms[rows, 1 - cols], bodies[rows, 1 - cols]
        keep = (other_geom != self._cup) & (other_body != (-1 if body is None else body))
        return {int(b) for b in other_body[keep]}

    def _segment(
        self,
        end: NDArray[np.float64],
        scratch: mujoco.MjData,
        speed: float = CARRY_SPEED,
        smooth: bool = True,
        stop: Callable[[], bool] | None = None,
    ) -> bool:
        start = self.tip()
        qs = self._path(start, end, self.data.qpos[:6].copy(), scratch)
        duration = max(0.25, float(np.linalg.norm(end - start)) / speed)
        return self._drive(qs, duration, smooth, stop)

    def settle(self, max_time: float = MAX_SETTLE) -> None:
        """Simulate until every free body is at rest (or max_time has passed)."""
        for k in range(int(max_time / TIMESTEP)):
            self._step()
            if k % 5 == 4 and np.abs(self.data.qvel[self._free_dofs]).max(initial=0.0) < SETTLE_SPEED:
                break

    def _attach(self, block: str) -> None:
        """Switch the block's weld on, holding it where it is relative to the cup."""
        m, d = self.model, self.data
        cup, blk = m.body("suction").id, self._blocks[block]
        qinv = np.zeros(4)
        mujoco.mju_negQuat(qinv, d.xquat[cup])
        relpos, relquat = np.zeros(3), np.zeros(4)
        mujoco.mju_rotVecQuat(relpos, d.xpos[blk] - d.xpos[cup], qinv)
        mujoco.mju_mulQuat(relquat, qinv, d.xquat[blk])
        eq = self._weld[block]
        m.eq_data[eq, 3:6] = relpos
        m.eq_data[eq, 6:10] = relquat
        d.eq_active[eq] = 1

    # -- the primitive ---------------------------------------------------------------------
    def move_to(self, x1: float, y1: float, x2: float, y2: float) -> MoveOutcome:
        """Pick whatever block is under (x1, y1) and place it at (x2, y2), physically.

        The inverse kinematics' scratch ``MjData`` is made for the move and freed after it: a world between moves
        keeps one ``MjData``, not two (half a MiB each); the arm's kinematics do not depend on what else it holds.
        """
        self._frames, self._nstep = [self.snapshot()], 0
        scratch = mujoco.MjData(self.model)
        self._segment(np.array([x1, y1, CLEAR_Z]), scratch)
        cup_hits: set[int] = set()

        def cup_touches() -> bool:
            cup_hits.update(self._touching(None))
            return bool(cup_hits)

        self._segment(np.array([x1, y1, PROBE_BOTTOM]), scratch, PROBE_SPEED, smooth=False, stop=cup_touches)
        picked = next((self._block_of_body[b] for b in sorted(cup_hits) if b in self._block_of_body), None)
        if picked is not None:
            self._attach(picked)
        self._segment(np.array([x1, y1, CLEAR_Z]), scratch)
        if picked is not None:
            held = self._blocks[picked]
            self._segment(np.array([x2, y2, CLEAR_Z]), scratch)
            lowest = 2 * BLOCK_HALF + PROBE_BOTTOM
            self._segment(
                np.array([x2, y2, lowest]), scratch, PROBE_SPEED, smooth=False, stop=lambda: bool(self._touching(held))
            )
            self.data.eq_active[self._weld[picked]] = 0
            self._segment(np.array([x2, y2, CLEAR_Z]), scratch)
        self._segment(HOME, scratch)
        self.settle()
        while self._nstep % FRAME_EVERY:  # end on a frame, so frames are evenly spaced
            self._step()
        frames, self._frames = np.stack(self._frames), []  # the world keeps no copy of its last motion
        return MoveOutcome(picked, frames)
