"""A household room's state and its rules: what each command does, and what the room says.

``Room`` is built from a ``Layout`` and keeps where everything is, what is open, lit, hot or sliced;
``execute`` carries out one command (ALFWorld's, in the world's dialect) and answers it,
``admissible_commands`` lists every command that does something now. The task, its goal and the
Gymnasium API are ``world.HouseholdWorld``'s, which plays one room at a time.
"""

from __future__ import annotations

from askloop.sim.household.layout import Layout, Task
from askloop.sim.household.text import HELP, NOTHING_HAPPENS, Dialect, listing
from askloop.sim.household.vocab import (
    CLEANABLE,
    COOLABLE,
    HEATABLE,
    KNOWN_OBJECTS,
    RECEPTACLE_OBJECTS,
    SLICEABLE,
    can_contain,
)

APPLIANCE_VERBS = {"microwave": "heat", "fridge": "cool", "sinkbasin": "clean"}
STATE_OF_VERB = {"heat": "hot", "cool": "cool", "clean": "clean"}
KNIVES = ("knife", "butterknife")


class Room:
    """One room as it is now, and the commands that change it; see the module docstring."""

    def __init__(self, layout: Layout, dialect: Dialect) -> None:
        self.dialect = dialect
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
        self._walks: dict[str | None, list[str]] = {}  # "go to" commands by location, cached
        self.moves = 0  # objects taken or put so far: the placement's version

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

    def placements(self) -> dict[str, str | None]:
        """Where every object and lamp is (None: in the agent's hand), for the human model."""
        return {**self.where, **self.lamps}

    def current_layout(self, task: Task) -> Layout:
        """The room as it is now (objects where they have been moved), with ``task``: the next round's room."""
        return Layout(
            receptacles=self.receptacles,
            objects={o: r for o, r in self.where.items() if r is not None},
            task=task,
            toggles=self.lamps,
            scene=self.scene,
        )

    def surroundings(self) -> str:
        """What the agent sees on arrival: every receptacle from the middle of the room, or what it faces."""
        if self.location is None:
            return f"You are in the middle of a room. Looking quickly around you, you see {listing(self.dialect.order(list(self.contents)))}."
        return self.look()

    # -- commands ------------------------------------------------------------------------------

    def execute(self, command: str) -> str:
        """What the world answers ``command`` (in the world's dialect, normalized), having carried it out."""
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
        self.moves += 1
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
        self.moves += 1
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
        if lamp not in self.lamps or not self.lamp_here(lamp):
            return None
        self.lit.add(lamp)
        return f"You turn on the {lamp}."

    def lamp_here(self, lamp: str) -> bool:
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
        return None if rest else self.look()

    def look(self) -> str:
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
