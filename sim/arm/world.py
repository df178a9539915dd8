"""ArmWorld: the tabletop arm tasks as a text world (the ``sim.core.World`` protocol).

The only action is ``move_to(x1, y1, x2, y2)`` (spaces anywhere, case-insensitive). Its
observations, exactly:

* a move that picked something: the object listing, e.g. ``A red block is in (0.6, -0.43). ...``;
* a move where the cup found no block: ``Nothing was picked up at (x1, y1).`` then the listing;
* a point outside the workspace: ``(x, y) is outside the workspace (x from 0.25 to 0.75, y from
  -0.5 to 0.5). Nothing moved.`` (one sentence per such point);
* a ``move_to(`` whose arguments are not four numbers: what the call takes and what is wrong, e.g.
  ``move_to takes four numbers, move_to(x1, y1, x2, y2): what is at (x1, y1) is moved to (x2, y2).
  This call has 3 arguments. Nothing moved.``;
* anything else, with no ``move_to(`` in it: ``No function call detected.``

The listing names bases first in number order (``The # 1 base is in (0.37, -0.26).``), then
every block and bowl in a freshly shuffled order, at its simulated position after settling.
The first observation is the listing followed by ``Your task is: <task sentence>``.

Every move_to step puts its physical motion in ``info["motion"]``: a float32 array (frames,
nbody, 7) of each body's position and quaternion (wxyz), at ``MOTION_FPS`` (31.25) frames per
simulated second; ``sim.arm.motion.encode`` packs it for the wire.

Each ``reset`` samples a layout from ``numpy.random.default_rng(seed)`` and compiles a new
MuJoCo model for it, so ``model`` is only meaningful after ``reset``.

After each ``reset`` and ``step`` the world sleeps (unless made with ``sleep_between_moves=False``): its model
and data are freed, and the next step, ``snapshot`` or ``model`` rebuilds them, bit-identically, with one compile
of a few ms (``sim.arm.physics``). A world many episodes keep waiting for their next turn then holds a few kB,
not 0.75 MiB; ``model`` is a new object after each sleep.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from askloop.sim.arm.physics import ArmPhysics
from askloop.sim.arm.tasks import ORDINALS, REFUSAL, X_RANGE, Y_RANGE, ArmTask, Episode, fmt

NO_CALL = "No function call detected."
CALL_FORM = "move_to takes four numbers, move_to(x1, y1, x2, y2): what is at (x1, y1) is moved to (x2, y2)."
_NUM = r"([-+]?(?:\d+(?:\.\d*)?|\.\d+))"
_CALL = re.compile(r"move_to\s*\(\s*" + r"\s*,\s*".join([_NUM] * 4) + r"\s*\)", re.IGNORECASE)
_ATTEMPT = re.compile(r"move_to\s*\(([^)]*)(\)?)", re.IGNORECASE)


def parse_move(action: str) -> tuple[float, float, float, float] | None:
    """The four numbers of the first ``move_to(...)`` call in ``action``, or None."""
    m = _CALL.search(action)
    if m is None:
        return None
    x1, y1, x2, y2 = (float(v) for v in m.groups())
    return x1, y1, x2, y2


def misused_call(action: str) -> str | None:
    """What a person must change in a ``move_to(`` that is not a call of four numbers (None: no attempt)."""
    attempt = _ATTEMPT.search(action)
    if attempt is None:
        return None
    arguments = [a.strip() for a in attempt.group(1).split(",")] if attempt.group(1).strip() else []
    if len(arguments) != 4:
        count = "no arguments" if not arguments else f"{len(arguments)} argument{'s' if len(arguments) > 1 else ''}"
        problem = f"This call has {count}."
    elif not attempt.group(2):
        problem = "This call has no closing parenthesis."
    else:
        place = next(i for i, a in enumerate(arguments) if not re.fullmatch(_NUM, a))
        problem = f"Its {ORDINALS[place]} argument is not a decimal number such as 0.45."
    return f"{CALL_FORM} {problem} Nothing moved."


def _outside(x: float, y: float) -> bool:
    return not (X_RANGE[0] <= x <= X_RANGE[1] and Y_RANGE[0] <= y <= Y_RANGE[1])


class ArmWorld:
    """A UR5e-like arm with a suction cup on a table, speaking the ABA paper's text."""

    def __init__(
        self, task: str = "task1", params: Mapping[str, object] | None = None, *, sleep_between_moves: bool = True
    ) -> None:
        self._task = ArmTask(task, params)
        self.sleep_between_moves = sleep_between_moves
        self.task = self._task.sentence
        self._rng = np.random.default_rng()  # reseeded by reset(seed=...)
        self._episode: Episode | None = None
        self._physics: ArmPhysics | None = None
        self._asked = 0

    @property
    def model(self) -> mujoco.MjModel | None:
        """The current episode's MuJoCo model (None before the first reset); a sleeping world's is rebuilt."""
        return self._physics.model if self._physics else None

    @property
    def asleep(self) -> bool:
        """Whether the world's model and data are freed until the next read (see the module docstring)."""
        return self._physics is not None and self._physics.asleep

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._episode = self._task.sample(self._rng)
        self._physics = ArmPhysics(self._episode.layout)
        self._asked = 0
        listing = self._task.describe(self._episode, self._physics, self._rng)
        info = self._info()
        self._rest()
        return f"{listing} Your task is: {self.task}", info

    def step(self, action: str) -> tuple[str, float, bool, bool, dict[str, Any]]:
        episode, physics = self._require()
        extra: dict[str, Any] = {}
        call = parse_move(action)
        if call is None:
            observation = misused_call(action) or NO_CALL
        elif bad := [p for p in (call[:2], call[2:]) if _outside(*p)]:
            where = f"x from {X_RANGE[0]} to {X_RANGE[1]}, y from {Y_RANGE[0]} to {Y_RANGE[1]}"
            observation = " ".join(f"{fmt(*p)} is outside the workspace ({where})." for p in bad) + " Nothing moved."
        else:
            outcome = physics.move_to(*call)
            extra["motion"] = outcome.frames
            observation = self._task.describe(episode, physics, self._rng)
            if outcome.picked is None:
                observation = f"Nothing was picked up at {fmt(*call[:2])}. {observation}"
        info = self._info() | extra
        self._rest()
        won = info["won"]
        return observation, 1.0 if won else 0.0, won, False, info

    def refuse_question(self, question: str) -> str | None:
        """The refusal once the budget is spent; otherwise None, and a counted question is spent."""
        episode, _ = self._require()
        budget = self._task.budget(episode)
        if budget is None or not self._task.counts(question):
            return None
        if self._asked >= budget:
            return REFUSAL
        self._asked += 1
        return None

    def snapshot(self) -> NDArray[np.float32]:
        """Every body's position and quaternion (wxyz) now, shape (nbody, 7), float32."""
        return self._require()[1].snapshot()

    def highlight(self) -> list[str]:
        """Researcher-only bodies: the target red block and each base's hidden-colour hint (geom group 3)."""
        episode, _ = self._require()
        targets = [episode.target] if episode.target else []
        return targets + [f"hint_{base}" for base in episode.base_colors]

    def _require(self) -> tuple[Episode, ArmPhysics]:
        if self._episode is None or self._physics is None:
            raise RuntimeError("call reset() before using the world")
        return self._episode, self._physics

    def _rest(self) -> None:
        if self.sleep_between_moves:
            self._require()[1].sleep()

    def _info(self) -> dict[str, Any]:
        episode, physics = self._require()
        won = self._task.success(episode, physics)
        return {"won": won, "admissible_commands": [], "privileged": self._task.facts(episode, physics)}
