"""The household text world: ALFWorld's rooms, commands and text, played natively.

``HouseholdWorld`` follows Gymnasium: ``reset(seed=...)`` builds a room (generated from the seed,
or the layout it was given) and ``step(command)`` returns ``observation, reward, terminated,
truncated, info``. ``info`` holds ``won``, ``admissible_commands`` and ``privileged`` (the facts the
human model reads: where everything was when the room was made, as the paper's human model read it,
or with ``human_facts="current"`` where everything is now; in the Ambiguous variant, which instances
are wanted; never shown to an agent). ``make_household_world`` is what ``askloop.sim.make("alfworld")`` calls.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from askloop.sim.household.generate import draw_wanted, generate_layout, sample_task, split_rng
from askloop.sim.household.human import Paragraph
from askloop.sim.household.layout import TRANSFORMS, Layout, Task
from askloop.sim.household.text import DIALECTS, GOAL_TEMPLATES, HELP, NOTHING_HAPPENS, listing
from askloop.sim.household.vocab import (
    CLEANABLE,
    COOLABLE,
    HEATABLE,
    KNOWN_OBJECTS,
    RECEPTACLE_OBJECTS,
    SLICEABLE,
    can_contain,
)

VARIANTS = ("standard", "ambiguous", "multiround")
HUMAN_FACTS = ("initial", "current")
"""What the privileged text places: the room's initial placement (the paper's paragraph), or the current one."""
APPLIANCE_VERBS = {"microwave": "heat", "fridge": "cool", "sinkbasin": "clean"}
STATE_OF_VERB = {"heat": "hot", "cool": "cool", "clean": "clean"}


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
        self._load(layout)
        self.goal = layout.task
        self.next_goals = list(layout.next_tasks)
        # a given room (an ALFWorld game) played Ambiguous without its own wanted instances draws them from the seed
        drawn = self.variant == "ambiguous" and not layout.wanted
        self.wanted = draw_wanted(self.rng, layout) if drawn else tuple(layout.wanted)
        self.task = self._goal_text(self.goal)
        self.paragraph = Paragraph(self.rng, list(self._placements()))
        self.won = self._goal_met()
        self.completed = 0
        if self.location is None:
            seen = listing(self.dialect.order(list(self.contents)))
            surroundings = f"You are in the middle of a room. Looking quickly around you, you see {seen}."
        else:
            surroundings = self._look()
        separator = "\n\n" if self.dialect.banner else " "
        observation = f"{self.dialect.banner}{surroundings}{separator}Your task is to: {self.task}"
        return observation, self._info()

    def step(self, action: str) -> tuple[str, float, bool, bool, dict[str, Any]]:
        observation = self._execute(self.dialect.normalize(action))
        was_won, self.won = self.won, self._goal_met()  # as in ALFWorld, the goal is judged on the state now
        reward = 1.0 if self.won and not was_won else 0.0
        if self.won and self.variant == "multiround":
            self.completed += 1
            next_goal = self._next_goal()
            if next_goal is not None:
                self.goal = next_goal
                self.task = self._goal_text(next_goal)
                self.lit.clear()
                self.won = False
                observation += f" Your next task is to: {self.task}"
        return observation, reward, self.won, False, self._info()

    def refuse_question(self, question: str) -> str | None:
        return None

    # -- state ---------------------------------------------------------------------------------

    def _load(self, layout: Layout) -> None:
        self.layout = layout
        self.receptacles = layout.receptacles
        self.spot = {r.name: r.location or r.name for r in layout.receptacles}
        self.openable = {r.name: r.openable for r in layout.receptacles}
        self.is_open = {r.name: r.open or not r.openable for r in layout.receptacles}
        self.contents: dict[str, list[str]] = {r.name: [] for r in layout.receptacles}  # every listing
        self.where: dict[str, str | None] = dict(layout.objects)  # the first listing; None: in hand
        for obj in layout.objects:
            for recep in _listings(layout, obj):
                self.contents[recep].append(obj)
        # ALFWorld's objectAtLocation (what can be sliced, what look lists): at first the location of
        # the first listing only (the real engine ignores the others), then where it is taken/put
        self.at: dict[str, set[str]] = {obj: {self.spot[recep]} for obj, recep in layout.objects.items()}
        self.taken_from: set[tuple[str, str]] = set()  # (object, receptacle) since it was taken out of it
        self.kind = {name: layout.kind(name) for name in (*self.spot, *layout.objects, *layout.toggles)}
        self.traits = {obj: object_traits(self.kind[obj], layout.traits.get(obj, {})) for obj in self.where}
        self.untyped = layout.untyped | {r.name for r in layout.receptacles if r.untyped}
        self.inside = layout.contains
        self.lamps = dict(layout.toggles)
        self.lamps_in: dict[str, list[str]] = {r.name: [] for r in layout.receptacles}
        self.lamp_at: dict[str, set[str]] = {}
        for lamp in layout.toggles:
            listed = _listings(layout, lamp)
            for recep in listed:
                self.lamps_in[recep].append(lamp)
            self.lamp_at[lamp] = {self.spot[r] for r in listed}
        self.lit: set[str] = set(layout.lit)
        self.states: dict[str, set[str]] = {obj: set(layout.states.get(obj, ())) for obj in self.where}
        self.location: str | None = self.spot[layout.start] if layout.start else None
        self.held: str | None = None
        self.scene = layout.scene
        self._targets: tuple[Task | None, list[str]] = (None, [])  # the goal's target receptacles, cached
        self._walks: dict[str | None, list[str]] = {}  # "go to" commands by location, cached
        self._paragraph: tuple[int, str] = (-1, "")  # the privileged facts, cached by placement version (-1: none yet)
        self._moves = 0

    def _here(self) -> list[str]:
        """The receptacles at the agent's location, in listing order."""
        if self.location is None:
            return []
        return self.dialect.order([r for r, at in self.spot.items() if at == self.location])

    def _is_here(self, recep: str) -> bool:
        return self.location is not None and self.spot.get(recep) == self.location

    def _fits(self, recep: str, obj: str) -> bool:
        if obj in self.untyped or recep in self.untyped:
            return False
        allowed = self.layout.can_contain.get(self.kind[recep]) if self.layout.can_contain is not None else None
        if self.layout.can_contain is not None:
            return allowed is not None and self.kind[obj] in allowed
        return can_contain(self.kind[recep], self.kind[obj])

    def _placements(self) -> dict[str, str | None]:
        """Where every object and lamp is (None: in the agent's hand), for the human model."""
        return {**self.where, **self.lamps}

    def _current_layout(self) -> Layout:
        """The room as it is now (objects where they have been moved), for the next round's task."""
        return Layout(
            receptacles=self.receptacles,
            objects={o: r for o, r in self.where.items() if r is not None},
            task=self.goal,
            toggles=self.lamps,
            scene=self.scene,
        )

    def _next_goal(self) -> Task | None:
        return self.next_goals.pop(0) if self.next_goals else sample_task(self.rng, self._current_layout())

    def _goal_text(self, task: Task) -> str:
        if task.text:
            return task.text.rstrip(".") + "."
        templates = GOAL_TEMPLATES[task.type]
        template = templates[int(self.rng.integers(len(templates)))]
        return template.format(obj=task.object, recep=task.target, lamp=task.lamp)

    def _current_paragraph(self) -> str:
        if self._paragraph[0] != self._moves and (self.human_facts == "current" or self._paragraph[0] < 0):
            self._paragraph = (self._moves, self.paragraph.facts(self._placements(), self.wanted))
        return self._paragraph[1]

    def _info(self) -> dict[str, Any]:
        return {
            "won": self.won,
            "admissible_commands": self.admissible_commands(),
            "privileged": self._current_paragraph(),
            "completed_tasks": self.completed,
        }

    # -- commands ------------------------------------------------------------------------------

    def _execute(self, command: str) -> str:
        verb, _, rest = command.partition(" ")
        handler = getattr(self, f"_do_{verb}", None)
        if handler is None:
            return NOTHING_HAPPENS
        reply = handler(rest)
        return NOTHING_HAPPENS if reply is None else reply

    def _do_go(self, rest: str) -> str | None:
        if not rest.startswith("to "):
            return None
        target = rest[3:]
        if target not in self.spot or self._is_here(target):
            return None
        self.location = self.spot[target]
        view = self._view(target)
        return f"You arrive at {target}. {view}" if self.dialect.arrive_prefix else view

    def _do_open(self, target: str) -> str | None:
        if not self._is_here(target) or not self.openable[target] or self.is_open[target]:
            return None
        self.is_open[target] = True
        return f"You open the {target}. {self._view(target)}"

    def _do_close(self, target: str) -> str | None:
        if not self._is_here(target) or not self.openable[target] or not self.is_open[target]:
            return None
        self.is_open[target] = False
        return f"You close the {target}."

    def _do_take(self, rest: str) -> str | None:
        obj, sep, recep = rest.partition(" from ")
        if not sep or self.held or not self._is_here(recep) or not self.is_open[recep]:
            return None
        if obj not in self.contents[recep] or not self.traits[obj]["pickupable"]:
            return None
        self.contents[recep].remove(obj)
        self.where[obj] = None
        self.at[obj].discard(self.location)
        self.taken_from.add((obj, recep))
        self.held = obj
        self._moves += 1
        return f"You pick up the {obj} from the {recep}."

    def _do_put(self, rest: str) -> str | None:
        obj, sep, recep = rest.partition(" in/on ")
        return self._place(obj, recep) if sep else None

    def _do_move(self, rest: str) -> str | None:
        obj, sep, recep = rest.partition(" to ")
        return self._place(obj, recep) if sep else None

    def _place(self, obj: str, recep: str) -> str | None:
        if obj != self.held or not self._is_here(recep) or not self.is_open[recep] or not self._fits(recep, obj):
            return None
        if obj not in self.contents[recep]:
            self.contents[recep].append(obj)
        self.where[obj] = recep
        self.at[obj].add(self.spot[recep])  # the agent's location, as _is_here(recep) held
        self.taken_from.discard((obj, recep))
        self.held = None
        self._moves += 1
        return self.dialect.put_reply(obj, recep)

    def _do_heat(self, rest: str) -> str | None:
        return self._transform("heat", rest)

    def _do_cool(self, rest: str) -> str | None:
        return self._transform("cool", rest)

    def _do_clean(self, rest: str) -> str | None:
        return self._transform("clean", rest)

    def _transform(self, verb: str, rest: str) -> str | None:
        obj, sep, appliance = rest.partition(" with ")
        if not sep or obj != self.held or not self._is_here(appliance):
            return None
        if APPLIANCE_VERBS.get(self.kind[appliance]) != verb or not self.traits[obj][f"{verb}able"]:
            return None
        state = self.states[obj]
        state.discard({"heat": "cool", "cool": "hot"}.get(verb, ""))
        state.add(STATE_OF_VERB[verb])
        return f"You {verb} the {obj} using the {appliance}."

    def _do_slice(self, rest: str) -> str | None:
        obj, sep, knife = rest.partition(" with ")
        if not sep or knife != self.held or self.kind[knife] not in KNIVES or obj not in self._sliceable_here():
            return None
        self.states[obj].add("sliced")
        return f"You sliced the {obj} with the {knife}."

    def _sliceable_here(self) -> list[str]:
        if self.dialect.slices_unseen:  # alfworld 0.4.2 slices whatever is at the location
            candidates = [o for o, at in self.at.items() if self.location in at and o != self.held]
        else:
            candidates = [o for r in self._here() if self.is_open[r] for o in self.contents[r]]
        return [o for o in candidates if self.traits[o]["sliceable"]]

    def _do_use(self, lamp: str) -> str | None:
        if lamp not in self.lamps or not self._lamp_here(lamp):
            return None
        self.lit.add(lamp)
        return f"You turn on the {lamp}."

    def _lamp_here(self, lamp: str) -> bool:
        return self.location in self.lamp_at[lamp]

    def _do_examine(self, target: str) -> str | None:
        if target in self.spot and self._is_here(target):
            return self._view(target)
        if target == self.held:
            return self._examine_held(target)
        return None

    def _examine_held(self, obj: str) -> str:
        if self.traits[obj]["receptacle_object"]:  # its contents are fixed (ALFWorld's inReceptacleObject)
            return (
                f"This is a normal {obj}. In it, you see {listing(self.dialect.order(list(self.inside.get(obj, ()))))}."
            )
        return _describe_held(obj, self.states[obj])

    def _do_help(self, rest: str) -> str | None:
        return None if rest else HELP

    def _do_inventory(self, rest: str) -> str | None:
        if rest:
            return None
        return f"You are carrying: a {self.held}." if self.held else "You are not carrying anything."

    def _do_look(self, rest: str) -> str | None:
        return None if rest else self._look()

    def _look(self) -> str:
        if self.location is None:
            return "You are in the middle of a room. Looking quickly around you, you see nothing."
        names = self._here()
        facing = names[0] if len(names) == 1 else ", ".join(names[:-1]) + ", and " + names[-1]
        return f"You are facing the {facing}. Next to it, you see {listing(self._next_to(names))}."

    def _next_to(self, here: list[str]) -> list[str]:
        """What ALFWorld lists "next to" the receptacles here: objects at this location that were
        taken out of one of them (once per such receptacle)."""
        if not self.taken_from:
            return []
        taken = self.dialect.order(list({o for o, _ in self.taken_from if self.location in self.at[o]}))
        return [o for o in taken for recep in here if (o, recep) in self.taken_from]

    def _view(self, recep: str) -> str:
        if not self.is_open[recep]:
            return f"The {recep} is closed."
        seen = listing(self.dialect.order(self._visible_at(recep)))
        if self.openable[recep]:
            return f"The {recep} is open. In it, you see {seen}."
        return f"On the {recep}, you see {seen}."

    def _visible_at(self, recep: str) -> list[str]:
        return self.contents[recep] + self.lamps_in[recep]

    def undoing(self, command: str) -> list[str] | None:
        """The commands that undo admissible ``command`` now (none for one that changes nothing); None if no single
        command does (a heat, cool, clean, slice or use, or a walk from the middle of the room)."""
        verb, _, rest = command.partition(" ")
        if verb in ("examine", "look", "inventory", "help"):
            return []
        if verb == "go" and self.location is not None:
            return [f"go to {self._here()[0]}"]
        if verb in ("open", "close"):
            return [f"{'close' if verb == 'open' else 'open'} {rest}"]
        if verb == "take":
            obj, _, recep = rest.partition(" from ")
            return [self.dialect.put_command(obj, recep)] if self._fits(recep, obj) else None
        if verb in ("put", "move"):
            obj, _, recep = rest.partition(" in/on " if verb == "put" else " to ")
            return [f"take {obj} from {recep}"]
        return None

    def admissible_commands(self) -> list[str]:
        """Every command that does something now, in the world's dialect, sorted as ALFWorld sorts them."""
        here = self._here()
        if self.location not in self._walks:
            self._walks[self.location] = [f"go to {r}" for r in self.spot if not self._is_here(r)]
        commands = self._walks[self.location] + ["help", "inventory", "look"]
        held = self.held
        if held:
            commands.append(f"examine {held}")
            if self.kind[held] in KNIVES:
                commands += [f"slice {o} with {held}" for o in self._sliceable_here()]
        for recep in here:
            commands.append(f"examine {recep}")
            if self.openable[recep]:
                commands.append(f"{'close' if self.is_open[recep] else 'open'} {recep}")
            commands += [f"use {lamp}" for lamp in self.lamps_in[recep]]
            if held is None:
                if self.is_open[recep]:
                    commands += [f"take {o} from {recep}" for o in self.contents[recep] if self.traits[o]["pickupable"]]
                continue
            if self.is_open[recep] and self._fits(recep, held):
                commands.append(self.dialect.put_command(held, recep))
            verb = APPLIANCE_VERBS.get(self.kind[recep])
            if verb and self.traits[held][f"{verb}able"]:
                commands.append(f"{verb} {held} with {recep}")
        return sorted(set(commands))

    # -- goals ---------------------------------------------------------------------------------

    def _counts(self, obj: str) -> bool:
        return (
            self.kind[obj] == self.goal.object and (not self.wanted or obj in self.wanted) and obj not in self.untyped
        )

    def _goal_met(self) -> bool:
        goal = self.goal
        if goal.type == "look_at_obj_in_light":
            lamp_here = any(self.kind[lamp] == goal.lamp and self._lamp_here(lamp) for lamp in self.lit)
            return lamp_here and self.held is not None and self._counts(self.held)
        needed_state = STATE_OF_VERB[TRANSFORMS[goal.type][0]] if goal.type in TRANSFORMS else None
        needed = 2 if goal.type == "pick_two_obj_and_place" else 1
        if self.wanted:
            needed = max(needed, len(self.wanted)) if goal.type == "pick_two_obj_and_place" else 1
        if self._targets[0] is not goal:
            self._targets = (goal, [r for r in self.contents if self.kind[r] == goal.target and r not in self.untyped])
        for recep in self._targets[1]:
            good = [
                o
                for o in self.contents[recep]
                if self._counts(o) and (needed_state is None or needed_state in self.states[o])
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


KNIVES = ("knife", "butterknife")
TRAIT_SETS = {
    "cleanable": CLEANABLE,
    "heatable": HEATABLE,
    "coolable": COOLABLE,
    "sliceable": SLICEABLE,
    "receptacle_object": RECEPTACLE_OBJECTS,
}


def object_traits(otype: str, overrides: dict[str, bool]) -> dict[str, bool]:
    """What an object of a type can undergo: ALFRED's tables, then what the layout says."""
    if otype in KNOWN_OBJECTS:
        traits = {name: otype in table for name, table in TRAIT_SETS.items()}
    else:  # a type ALFRED does not know may be heated, cooled and cleaned
        traits = {"cleanable": True, "heatable": True, "coolable": True, "sliceable": False, "receptacle_object": False}
    return {**traits, "pickupable": True, **overrides}


def _listings(layout: Layout, name: str) -> tuple[str, ...]:
    """The receptacles an object or lamp starts in: its own, then those that list it too."""
    return (layout.objects.get(name) or layout.toggles[name], *layout.also_in.get(name, ()))


def _describe_held(obj: str, states: set[str]) -> str:
    """ALFWorld's text for examining the object in hand (not a receptacle object)."""
    words = [w for w in ("hot", "cool") if w in states] + (["clean"] if "clean" in states else [])
    if "sliced" in states:
        words.append("sliced")
    if not words:
        return f"There's nothing special about {obj}."
    if words == ["cool"]:
        words = ["cold"]
    if "sliced" in words and len(words) > 1:
        return f"This is a {' and '.join(words[:-1])} sliced {obj}."
    return f"This is a {' and '.join(words)} {obj}."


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
