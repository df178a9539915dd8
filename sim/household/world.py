"""The household text world: ALFWorld's rooms, commands and text, played natively.

``HouseholdWorld`` follows Gymnasium: ``reset(seed=...)`` builds a room (generated from the seed,
or the layout it was given) and ``step(command)`` returns ``observation, reward, terminated,
truncated, info``. ``info`` holds ``won``, ``admissible_commands`` and ``privileged`` (the facts the
human model reads: where everything was when the room was made, as the paper's human model read it,
or with ``human_facts="current"`` where everything is now; in the Ambiguous variant, which instances
are wanted; never shown to an agent). ``make_household_world`` is what ``askloop.sim.make("alfworld")`` calls.

The world keeps the task: its goal, whether it is met, the next round's in the Multiround variant and
the privileged facts; the room it plays (``world.room``, ``room.Room``) keeps the state and the rules.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from askloop.sim.household.generate import draw_wanted, generate_layout, sample_task, split_rng
from askloop.sim.household.human import Paragraph
from askloop.sim.household.layout import TRANSFORMS, Layout, Task
from askloop.sim.household.room import STATE_OF_VERB, Room
from askloop.sim.household.text import DIALECTS, GOAL_TEMPLATES

VARIANTS = ("standard", "ambiguous", "multiround")
HUMAN_FACTS = ("initial", "current")
"""What the privileged text places: the room's initial placement (the paper's paragraph), or the current one."""


class HouseholdWorld:
    """One room at a time; see the module docstring."""

    def __init__(
        self,
        *,
        dialect: str = "paper",
        variant: str = "standard",
        layout: Layout | None = None,
        split: str = "train",
        task_types: tuple[str, ...] | None = None,
        human_facts: str = "initial",
    ) -> None:
        if human_facts not in HUMAN_FACTS:
            raise ValueError(f"unknown human_facts {human_facts!r}; expected one of {', '.join(HUMAN_FACTS)}")
        if dialect not in DIALECTS:
            raise ValueError(f"unknown dialect {dialect!r}; expected one of {', '.join(DIALECTS)}")
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
        if layout is not None and variant == "ambiguous" and not layout.wanted:
            _check_ambiguous(layout)
        self.dialect = DIALECTS[dialect]
        self.variant = variant
        self.fixed_layout = layout
        self.split = split
        self.task_types = task_types
        self.human_facts = human_facts
        self.rng = np.random.default_rng()
        self.task = ""

    # -- Gymnasium API -------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
        self.rng = split_rng(self.split, seed)
        layout = self.fixed_layout or generate_layout(
            self.rng, split=self.split, task_types=self.task_types, ambiguous=self.variant == "ambiguous", seed=seed
        )
        self.room = Room(layout, self.dialect)
        self._targets: tuple[Task | None, list[str]] = (None, [])  # the goal's target receptacles, cached
        self._paragraph: tuple[int, str] = (-1, "")  # the privileged facts, cached by placement version (-1: none yet)
        self.goal = layout.task
        self.next_goals = list(layout.next_tasks)
        # a given room (an ALFWorld game) played Ambiguous without its own wanted instances draws them from the seed
        drawn = self.variant == "ambiguous" and not layout.wanted
        self.wanted = draw_wanted(self.rng, layout) if drawn else tuple(layout.wanted)
        self.task = self._goal_text(self.goal)
        self.paragraph = Paragraph(self.rng, list(self.room.placements()))
        self.won = self._goal_met()
        self.completed = 0
        separator = "\n\n" if self.dialect.banner else " "
        observation = f"{self.dialect.banner}{self.room.surroundings()}{separator}Your task is to: {self.task}"
        return observation, self._info()

    def step(self, action: str) -> tuple[str, float, bool, bool, dict[str, Any]]:
        observation = self.room.execute(self.dialect.normalize(action))
        was_won, self.won = self.won, self._goal_met()  # as in ALFWorld, the goal is judged on the state now
        reward = 1.0 if self.won and not was_won else 0.0
        if self.won and self.variant == "multiround":
            self.completed += 1
            next_goal = self._next_goal()
            if next_goal is not None:
                self.goal = next_goal
                self.task = self._goal_text(next_goal)
                self.room.lit.clear()
                self.won = False
                observation += f" Your next task is to: {self.task}"
        return observation, reward, self.won, False, self._info()

    def refuse_question(self, question: str) -> str | None:
        return None

    # -- the task ------------------------------------------------------------------------------

    def _next_goal(self) -> Task | None:
        return self.next_goals.pop(0) if self.next_goals else sample_task(self.rng, self.room.current_layout(self.goal))

    def _goal_text(self, task: Task) -> str:
        if task.text:
            return task.text.rstrip(".") + "."
        templates = GOAL_TEMPLATES[task.type]
        template = templates[int(self.rng.integers(len(templates)))]
        return template.format(obj=task.object, recep=task.target, lamp=task.lamp)

    def _current_paragraph(self) -> str:
        moves = self.room.moves
        if self._paragraph[0] != moves and (self.human_facts == "current" or self._paragraph[0] < 0):
            self._paragraph = (moves, self.paragraph.facts(self.room.placements(), self.wanted))
        return self._paragraph[1]

    def _info(self) -> dict[str, Any]:
        return {
            "won": self.won,
            "admissible_commands": self.room.admissible_commands(),
            "privileged": self._current_paragraph(),
            "completed_tasks": self.completed,
        }

    # -- goals ---------------------------------------------------------------------------------

    def _counts(self, obj: str) -> bool:
        room = self.room
        return (
            room.kind[obj] == self.goal.object and (not self.wanted or obj in self.wanted) and obj not in room.untyped
        )

    def _goal_met(self) -> bool:
        goal, room = self.goal, self.room
        if goal.type == "look_at_obj_in_light":
            lamp_here = any(room.kind[lamp] == goal.lamp and room.lamp_here(lamp) for lamp in room.lit)
            return lamp_here and room.held is not None and self._counts(room.held)
        needed_state = STATE_OF_VERB[TRANSFORMS[goal.type][0]] if goal.type in TRANSFORMS else None
        needed = 2 if goal.type == "pick_two_obj_and_place" else 1
        if self.wanted:
            needed = max(needed, len(self.wanted)) if goal.type == "pick_two_obj_and_place" else 1
        if self._targets[0] is not goal:
            self._targets = (goal, [r for r in room.contents if room.kind[r] == goal.target and r not in room.untyped])
        for recep in self._targets[1]:
            good = [
                o
                for o in room.contents[recep]
                if self._counts(o) and (needed_state is None or needed_state in room.states[o])
            ]
            if len(good) >= needed:
                return True
        return False


def _check_ambiguous(layout: Layout) -> None:
    """Refuse to play a given room Ambiguous when it holds no more instances of the task's object than the task takes:
    no instance could be the wanted one among others, and the game would play as the standard one."""
    task = layout.task
    needed = 2 if task.type == "pick_two_obj_and_place" else 1
    instances = [o for o in layout.objects if layout.kind(o) == task.object and o not in layout.untyped]
    if len(instances) <= needed:
        raise ValueError(
            f"the Ambiguous variant needs more {task.object} than the task takes ({needed}), so that one is wanted "
            f"among others; this room has {len(instances)}: play it as the standard variant, or give wanted instances"
        )


def make_household_world(
    *,
    dialect: str = "paper",
    variant: str = "standard",
    split: str = "train",
    task_types: list[str] | tuple[str, ...] | None = None,
    layout: Layout | dict[str, Any] | None = None,
    alfworld_game: dict[str, Any] | None = None,
    human_facts: str = "initial",
) -> HouseholdWorld:
    """A household world: a generated room (from the seed and ``split``), a ``layout`` (a ``Layout``
    or its JSON form), or an ALFWorld game (``{"game": <game.tw-pddl JSON>, "traj_data": ...}``)."""
    if layout is not None and alfworld_game is not None:
        raise ValueError("give either a layout or an alfworld_game, not both")
    if isinstance(layout, dict):
        layout = Layout.from_dict(layout)
    elif alfworld_game is not None:
        from askloop.sim.household.alfworld_import import load_alfworld_game

        try:
            data = load_alfworld_game(alfworld_game["game"], alfworld_game.get("traj_data"))
        except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as error:
            raise ValueError(f"alfworld_game: {error}") from None
        layout = Layout.from_dict(data)
    return HouseholdWorld(
        dialect=dialect,
        variant=variant,
        layout=layout,
        split=split,
        task_types=tuple(task_types) if task_types else None,
        human_facts=human_facts,
    )
