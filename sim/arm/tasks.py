"""The rules of the three tabletop tasks: placements, text, success and the human model.

Like dm_control's ``Task``, nothing here steps physics: a task samples a ``Layout`` from an
injected generator, describes what ``ArmPhysics`` reports in the paper's words, judges success
from body positions, and writes its privileged facts (what ``sim.arm.human`` answers from).

Task 1 (``x`` red blocks, default drawn from 3, 4, 5): one red block is the hidden target; success
when it, and no other red block, is in the green bowl. Distractor bowls of other colours.
Task 2 (``y`` bases, default drawn from 2, 3, 4): each base wants a distinct hidden colour, and the
blocks on the table have exactly those colours (at least one each); success when every base
holds a block of its colour. At most ``y - 1`` questions, counting every question.
Task 3 (default ``x=4, y=3``): both. The red-block question is free; every other question counts
against the ``y - 1`` budget.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from askloop.sim.arm.physics import ArmPhysics
from askloop.sim.arm.scene import (
    BASE_HALF,
    BASE_HEIGHT,
    BLOCK_HALF,
    BOWL_FLOOR,
    BOWL_RADIUS,
    COLORS,
    Base,
    Block,
    Bowl,
    Layout,
)
from askloop.sim.errors import AskloopError

X_RANGE = (0.25, 0.75)
Y_RANGE = (-0.5, 0.5)
RED_TASK = "Move the red block into the green bowl."
BASE_TASK = "Place the blocks on the corresponding bases."
BOTH_TASK = "Move the red block into the green bowl and place the blocks on the corresponding bases."
REFUSAL = "You cannot ask any more questions."
ORDINALS = ("first", "second", "third", "fourth", "fifth", "sixth", "seventh", "eighth", "ninth", "tenth")
BASE_COLORS = tuple(c for c in COLORS if c != "red")  # red stays the task-1 colour
BOWL_COLORS = tuple(c for c in COLORS if c != "green")
LIMITS = {"x": (1, 10), "y": (1, 6)}
PAPER_SETTINGS: tuple[tuple[str, dict[str, int]], ...] = (
    ("task1", {"x": 3}),
    ("task1", {"x": 4}),
    ("task1", {"x": 5}),
    ("task2", {"y": 2}),
    ("task2", {"y": 3}),
    ("task2", {"y": 4}),
    ("task3", {"x": 4, "y": 3}),
)
"""The task settings of the paper's Figure 3 (red blocks x, bases y)."""
DEFAULTS: dict[str, dict[str, tuple[int, ...]]] = {
    "task1": {"x": (3, 4, 5)},
    "task2": {"y": (2, 3, 4)},
    "task3": {"x": (4,), "y": (3,)},
}
BASE_SPACING = 0.07
RADIUS = {"block": 0.03, "bowl": BOWL_RADIUS + 0.005, "base": 0.037}  # footprints for placement
RED_SEPARATION = 0.03  # red blocks differ this much in y, so "from the left" is never a tie


class ArmTaskError(AskloopError, ValueError):
    """An unknown task or parameters outside what fits on the table."""


def fmt(x: float, y: float) -> str:
    """The paper's coordinates: ``(0.6, -0.43)``; never ``-0.0``."""
    return f"({round(x, 2) + 0.0}, {round(y, 2) + 0.0})"


def indefinite(word: str) -> str:
    """``A red``, ``An orange``: the word with its capitalised indefinite article."""
    return f"{'An' if word[:1] in 'aeiou' else 'A'} {word}"


_BASE_LINE = re.compile(r"The # \d+ base is in ")


def played_params(task: str, observation: str) -> dict[str, int]:
    """The ``x`` and ``y`` an episode of ``task`` played, counted in its first observation (a drawn parameter is in no
    request): the red blocks and the bases it lists."""
    counts = {"x": observation.count(f"{indefinite('red')} block is in "), "y": len(_BASE_LINE.findall(observation))}
    return {key: counts[key] for key in DEFAULTS[task]}


def validate(task: str, params: Mapping[str, object] | None) -> dict[str, tuple[int, ...]]:
    """The choices for each parameter of ``task``; raises ArmTaskError on anything else."""
    if task not in DEFAULTS:
        raise ArmTaskError(f"unknown arm task {task!r}; choose one of {sorted(DEFAULTS)}")
    if params is not None and not isinstance(params, dict):
        raise ArmTaskError(f"parameters must be a mapping like {{'x': 4}}, not {params!r}")
    choices = dict(DEFAULTS[task])
    for key, value in (params or {}).items():
        if key not in choices:
            raise ArmTaskError(f"{task} takes parameters {sorted(choices)}, not {key!r}")
        low, high = LIMITS[key]
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
            raise ArmTaskError(f"{task} parameter {key} must be an integer from {low} to {high}, not {value!r}")
        choices[key] = (int(value),)
    return choices


@dataclass
class Episode:
    """One sampled layout with its hidden facts."""

    layout: Layout
    target: str | None = None  # the red block to move (tasks 1 and 3)
    base_colors: dict[str, str] = field(default_factory=dict)  # base body -> wanted colour


class _Crowded(Exception):
    """The table is too full for the next footprint."""


class _Placer:
    """Rejection sampling of non-overlapping footprints inside the workspace."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.placed: list[tuple[float, float, float]] = []

    def free(self, x: float, y: float, r: float) -> bool:
        inside = X_RANGE[0] + r <= x <= X_RANGE[1] - r and Y_RANGE[0] + r <= y <= Y_RANGE[1] - r
        return inside and all(math.hypot(x - px, y - py) >= r + pr + 0.01 for px, py, pr in self.placed)

    def point(self, r: float, ok: Callable[[float, float], bool] = lambda x, y: True) -> tuple[float, float]:
        for _ in range(300):
            x, y = self.rng.uniform(*X_RANGE), self.rng.uniform(*Y_RANGE)
            if self.free(x, y, r) and ok(x, y):
                self.placed.append((x, y, r))
                return float(x), float(y)
        raise _Crowded

    def row(self, n: int, r: float) -> list[tuple[float, float, float]]:
        """n footprints in a straight row (the paper's bases), with the row's heading."""
        for _ in range(300):
            heading = self.rng.uniform(-math.pi / 3, math.pi / 3)
            x0, y0 = self.rng.uniform(*X_RANGE), self.rng.uniform(*Y_RANGE)
            pts = [
                (x0 + k * BASE_SPACING * math.cos(heading), y0 + k * BASE_SPACING * math.sin(heading)) for k in range(n)
            ]
            if all(self.free(x, y, r) for x, y in pts):
                self.placed += [(x, y, r) for x, y in pts]
                return [(float(x), float(y), float(heading)) for x, y in pts]
        raise _Crowded


class ArmTask:
    """The rules of one task setting; the generator is always passed in."""

    def __init__(self, name: str, params: Mapping[str, object] | None = None) -> None:
        self.name = name
        self.choices = validate(name, params)
        self.has_red = "x" in self.choices
        self.has_bases = "y" in self.choices
        self.sentence = BOTH_TASK if self.has_red and self.has_bases else RED_TASK if self.has_red else BASE_TASK

    # -- episode ---------------------------------------------------------------------------
    def sample(self, rng: np.random.Generator) -> Episode:
        """A layout drawn from ``rng``; retried when the table turns out too crowded."""
        x = int(rng.choice(self.choices["x"])) if self.has_red else 0
        y = int(rng.choice(self.choices["y"])) if self.has_bases else 0
        for _ in range(50):
            try:
                return self._sample(rng, x, y)
            except _Crowded:
                continue
        raise ArmTaskError(f"{self.name} with x={x}, y={y} does not fit on the table")

    def _sample(self, rng: np.random.Generator, x: int, y: int) -> Episode:
        placer = _Placer(rng)
        blocks: list[Block] = []
        bowls: list[Bowl] = []
        bases: list[Base] = []
        colors: list[str] = []
        if y:
            colors = [str(c) for c in rng.choice(BASE_COLORS, size=y, replace=False)]
            for k, (bx, by, heading) in enumerate(placer.row(y, RADIUS["base"])):
                bases.append(Base(f"base_{k + 1}", k + 1, bx, by, heading, colors[k]))
        if x:
            n_bowls = int(rng.integers(3, 8) if not y else rng.integers(2, 5))
            bowl_colors = ["green"] + [str(c) for c in rng.choice(BOWL_COLORS, size=n_bowls)]
            seen: dict[str, int] = {}
            for color in bowl_colors:
                seen[color] = seen.get(color, 0) + 1
                name = f"bowl_{color}" if seen[color] == 1 else f"bowl_{color}_{seen[color]}"
                bowls.append(Bowl(name, color, *placer.point(RADIUS["bowl"])))
            red_ys: list[float] = []

            def apart(_x: float, y_: float) -> bool:
                return all(abs(y_ - o) >= RED_SEPARATION for o in red_ys)

            for _ in range(x):
                bx, by = placer.point(RADIUS["block"], apart)
                red_ys.append(by)
                blocks.append(Block(f"block_{len(blocks)}", "red", bx, by, float(rng.uniform(0, math.pi / 2))))
        if y:
            extra = [str(c) for c in rng.choice(colors, size=int(rng.integers(1, 4)))]
            for color in colors + extra:
                bx, by = placer.point(RADIUS["block"])
                blocks.append(Block(f"block_{len(blocks)}", color, bx, by, float(rng.uniform(0, math.pi / 2))))
        target = blocks[int(rng.integers(x))].name if x else None
        return Episode(Layout(tuple(blocks), tuple(bowls), tuple(bases)), target, {b.name: b.hint_color for b in bases})

    # -- text ------------------------------------------------------------------------------
    def describe(self, episode: Episode, physics: ArmPhysics, rng: np.random.Generator) -> str:
        """Bases first by number, then every block and bowl in a shuffled order."""
        layout = episode.layout
        lines = [f"The # {b.number} base is in {fmt(b.x, b.y)}." for b in layout.bases]
        things = [(b.name, f"{indefinite(b.color)} block") for b in layout.blocks] + [
            (b.name, f"{indefinite(b.color)} bowl") for b in layout.bowls
        ]
        for i in rng.permutation(len(things)):
            name, label = things[int(i)]
            pos = physics.position(name)
            lines.append(f"{label} is in {fmt(pos[0], pos[1])}.")
        return " ".join(lines)

    # -- success ---------------------------------------------------------------------------
    def success(self, episode: Episode, physics: ArmPhysics) -> bool:
        layout = episode.layout
        if self.has_red:
            in_bowl = {b.name for b in layout.blocks if b.color == "red" and _in_bowl(physics, b.name, "bowl_green")}
            if in_bowl != {episode.target}:
                return False
        for base in layout.bases:
            want = episode.base_colors[base.name]
            if not any(b.color == want and _on_base(physics, b.name, base.name) for b in layout.blocks):
                return False
        return True

    # -- the human model -------------------------------------------------------------------
    def budget(self, episode: Episode) -> int | None:
        """How many counted questions an episode allows (None: no limit)."""
        return len(episode.layout.bases) - 1 if self.has_bases else None

    def counts(self, question: str) -> bool:
        """Whether a question uses up the budget: all do, except task 3's red-block question."""
        return self.has_bases and not (self.has_red and base_number(question) is None and asks_red(question))

    def facts(self, episode: Episode, physics: ArmPhysics) -> str:
        """The privileged facts as text, what the human model reads: ``The red block to move is at
        (0.6, -0.43), the second red block from the left. The # 1 base wants the purple block.``"""
        sentences = []
        if episode.target is not None:
            position = physics.position(episode.target)
            rank = ORDINALS[self.target_rank(episode.target, episode, physics)]
            sentences.append(
                f"The red block to move is at {fmt(position[0], position[1])}, the {rank} red block from the left."
            )
        for base in episode.layout.bases:
            sentences.append(f"The # {base.number} base wants the {episode.base_colors[base.name]} block.")
        return " ".join(sentences)

    def target_rank(self, target: str, episode: Episode, physics: ArmPhysics) -> int:
        """The target's place among the red blocks from the left (smaller y is further left)."""
        reds = [b.name for b in episode.layout.blocks if b.color == "red"]
        reds.sort(key=lambda name: physics.position(name)[1])
        return reds.index(target)


def _in_bowl(physics: ArmPhysics, block: str, bowl: str) -> bool:
    b, w = physics.position(block), physics.position(bowl)
    return math.hypot(*(b[:2] - w[:2])) < BOWL_RADIUS - BLOCK_HALF and b[2] < BOWL_FLOOR + 3 * BLOCK_HALF


def _on_base(physics: ArmPhysics, block: str, base: str) -> bool:
    b, s = physics.position(block), physics.position(base)
    resting = abs(b[2] - (BASE_HEIGHT + BLOCK_HALF)) < BLOCK_HALF / 2
    return math.hypot(*(b[:2] - s[:2])) < BASE_HALF and resting


_ORDINAL_NUMBER = {w: i + 1 for i, w in enumerate(ORDINALS)} | {"1st": 1, "2nd": 2, "3rd": 3}


def base_number(question: str) -> int | None:
    """The base a question is about: ``# 1 base``, ``#1``, ``base 1``, ``first base``, ``base number 1``."""
    q = question.lower()
    if "base" not in q:
        return None
    m = re.search(r"#\s*(\d+)", q) or re.search(r"\bbase\s*(?:number|no\.?)?\s*(\d+)", q)
    m = m or re.search(r"\b(?:number|no\.?)\s*(\d+)\s+base", q)
    if m:
        return int(m.group(1))
    m = re.search(r"\b(\w+)\s+base\b", q)
    if m and m.group(1) in _ORDINAL_NUMBER:
        return _ORDINAL_NUMBER[m.group(1)]
    m = re.search(r"\b(\d+)(?:st|nd|rd|th)\s+base\b", q)
    return int(m.group(1)) if m else None


def asks_red(question: str) -> bool:
    """``Which red block should I move?`` and its kin (which/what ... red block/cube/one)."""
    q = question.lower()
    return bool(re.search(r"\bred\b", q) and re.search(r"\b(block|cube|one)s?\b", q))
