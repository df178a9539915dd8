"""The README's rules as code: what alfworld==0.4.2 says, for a layout (stdlib only).

This is a test oracle, not askloop's engine: ``test_conformance.py`` checks it against the
real engine on hundreds of random games, which is how we know the README is exact. It
covers what ``make_game.py`` and the importer express (also_in, untyped, floor objects).
"""

from __future__ import annotations

try:
    from .make_game import default_description, split_name, vocab
except ImportError:  # run from this directory
    from make_game import default_description, split_name, vocab

BANNER = "-= Welcome to TextWorld, ALFRED! =-\n\n"
NOTHING = "Nothing happens."
HELP = (
    "Available commands:\n"
    "  look:                             look around your current location\n"
    "  inventory:                        check your current inventory\n"
    "  go to (receptacle):               move to a receptacle\n"
    "  open (receptacle):                open a receptacle\n"
    "  close (receptacle):               close a receptacle\n"
    "  take (object) from (receptacle):  take an object from a receptacle\n"
    "  move (object) to (receptacle):  place an object in or on a receptacle\n"
    "  examine (something):              examine a receptacle or an object\n"
    "  use (object):                     use an object\n"
    "  heat (object) with (receptacle):  heat an object using a receptacle\n"
    "  clean (object) with (receptacle): clean an object using a receptacle\n"
    "  cool (object) with (receptacle):  cool an object using a receptacle\n"
    "  slice (object) with (object):     slice an object using a sharp object\n"
)
APPLIANCE = {"heat": "microwave", "cool": "fridge", "clean": "sinkbasin"}
KNIVES = ("knife", "butterknife")


def order(names):
    """Kinds alphabetically, instances from the highest number down (= the sorted PDDL ids)."""
    return sorted(names, key=lambda n: (split_name(n)[0], -split_name(n)[1]))


def listing(names):
    items = [f"a {n}" for n in order(names)]
    if not items:
        return "nothing"
    if len(items) == 1:
        return items[0]
    return ", ".join(items[:-1]) + ", and " + items[-1]


class Spec:
    """logic "0.4.2" (alfworld 0.4.2's files, = its json_2.1.2 data) or "2.1.1" (the older data:
    "put O in/on R", "You arrive at loc N.", no help; needs layout["location_names"])."""

    def __init__(self, layout: dict, logic: str = "0.4.2"):
        self.logic = logic
        self.loc_names = layout.get("location_names", {})
        if logic == "2.1.1" and not self.loc_names:
            raise ValueError("logic 2.1.1 needs location_names (from the importer)")
        v = vocab()
        pt = v["pddl_name"]
        self.task = layout["task"]
        self.task_text = layout.get("task_text") or default_description(self.task)
        self.recs = {r["name"]: dict(r) for r in layout["receptacles"]}
        self.loc = {n: r.get("location", n) for n, r in self.recs.items()}
        self.is_open = {n: bool(r.get("open")) for n, r in self.recs.items()}
        self.openable = {n: bool(r.get("openable")) for n, r in self.recs.items()}
        # receptacles each object is in (ALFWorld problems sometimes list two)
        self.where = {o["name"]: [o["in"], *o.get("also_in", [])] for o in layout.get("objects", [])}
        self.at = {o: {self.loc[r] for r in rs} for o, rs in self.where.items()}  # objectAtLocation
        self.typed = {o["name"]: not o.get("untyped") for o in layout.get("objects", [])}
        self.lamps = {t["name"]: [t["in"], *t.get("also_in", [])] for t in layout.get("toggles", [])}
        # behaviour follows the PDDL type, which a name's word may not give (bathtubbasin typed sinkbasin)
        self.kind = {r["name"]: r.get("type") or split_name(r["name"])[0] for r in layout["receptacles"]}
        for o in layout.get("objects", []) + layout.get("toggles", []):
            self.kind[o["name"]] = o.get("type") or split_name(o["name"])[0]
        self.toggled: set[str] = set()

        def flag(o, key, listname):
            kind = self.kind[o["name"]]
            return bool(o[key]) if key in o else pt.get(kind, kind) in v[listname]

        self.obj = {}
        for o in layout.get("objects", []):
            self.obj[o["name"]] = {
                "pickupable": o.get("pickupable", True),
                "cleanable": flag(o, "cleanable", "cleanable"),
                "heatable": flag(o, "heatable", "heatable"),
                "coolable": flag(o, "coolable", "coolable"),
                "receptacle_object": flag(o, "receptacle_object", "movable_receptacles"),
                "sliceable": flag(o, "sliceable", "sliceable"),
            }
        self.state = {
            o["name"]: {k for k in ("hot", "cool", "clean", "sliced") if o.get(k)} for o in layout.get("objects", [])
        }
        self.inside = {o["name"]: list(o.get("contains", [])) for o in layout.get("objects", [])}
        self.toggled |= {t["name"] for t in layout.get("toggles", []) if t.get("toggled")}
        cc = layout.get("can_contain")
        present = {pt.get(self.kind[o], self.kind[o]) for o in self.obj}
        self.can = {}
        for r in self.recs:
            kind = self.kind[r]
            if cc is not None:
                self.can[r] = set(cc.get(kind, []))
            else:
                self.can[r] = {x.lower() for x in present if x in v["can_contain"].get(pt.get(kind, kind), [])}
            if self.recs[r].get("untyped"):
                self.can[r] = set()
        self.here = self.loc[layout["start"]] if layout.get("start") else None
        # TextWorld keeps the negated effects of applied actions as facts: after "take O from R",
        # not_inreceptacle(O, R) holds until O is in R again; "look" lists the objects at the
        # agent's location that have such a fact for a receptacle there ("Next to it, you see")
        self.not_in: set[tuple[str, str]] = set()
        self.held = None

    # -- text
    def at_here(self):
        return order([r for r in self.recs if self.loc[r] == self.here]) if self.here else []

    def contents(self, r):
        return [o for o, w in self.where.items() if r in w] + [lamp for lamp, w in self.lamps.items() if r in w]

    def view(self, r):
        if self.openable[r] and self.is_open[r]:
            return f"The {r} is open. In it, you see {listing(self.contents(r))}."
        if self.openable[r]:
            return f"The {r} is closed."
        return f"On the {r}, you see {listing(self.contents(r))}."

    def look(self):
        if self.here is None:
            return "You are in the middle of a room. Looking quickly around you, you see nothing."
        names = self.at_here()
        facing = names[0] if len(names) == 1 else ", ".join(names[:-1]) + ", and " + names[-1]
        nearby = [
            o for o in order(list(self.obj)) if self.here in self.at[o] for r in names if (o, r) in self.not_in
        ]  # one entry per (o, r): duplicates happen
        items = [f"a {o}" for o in nearby]
        seen = "nothing" if not items else items[0] if len(items) == 1 else ", ".join(items[:-1]) + ", and " + items[-1]
        return f"You are facing the {facing}. Next to it, you see {seen}."

    def intro(self):
        if self.here is None:
            first = f"You are in the middle of a room. Looking quickly around you, you see {listing(list(self.recs))}."
        else:
            first = self.look()
        return f"{BANNER}{first}\n\nYour task is to: {self.task_text}."

    # -- rules
    def open_or_plain(self, r):
        return (not self.openable[r]) or self.is_open[r]

    def admissible(self):
        cmds = {"inventory", "look"} | ({"help"} if self.logic == "0.4.2" else set())
        cmds |= {f"go to {r}" for r in self.recs if self.loc[r] != self.here}
        for r in self.at_here():
            cmds.add(f"examine {r}")
            if self.openable[r]:
                cmds.add(f"close {r}" if self.is_open[r] else f"open {r}")
            for lamp, w in self.lamps.items():
                if r in w:
                    cmds.add(f"use {lamp}")
            if self.held is None and self.open_or_plain(r):
                cmds |= {f"take {o} from {r}" for o, w in self.where.items() if r in w and self.obj[o]["pickupable"]}
            if self.held is not None:
                o = self.held
                if self.open_or_plain(r) and self.typed[o] and self.kind[o] in self.can[r]:
                    cmds.add(f"move {o} to {r}" if self.logic == "0.4.2" else f"put {o} in/on {r}")
                kind = self.kind[r]
                for verb, app in APPLIANCE.items():
                    if kind == app and self.obj[o][verb + "able"]:
                        cmds.add(f"{verb} {o} with {r}")
        if self.held is not None:
            cmds.add(f"examine {self.held}")
            if self.kind[self.held] in KNIVES:
                cmds |= {
                    f"slice {o} with {self.held}"
                    for o in self.obj
                    if self.here in self.at[o] and self.obj[o]["sliceable"] and o != self.held
                }
        return sorted(cmds)

    def examine_object(self, o):
        s = self.state[o]
        if self.obj[o]["receptacle_object"]:
            return f"This is a normal {o}. In it, you see {listing(self.inside[o])}."
        if "sliced" in s:
            for need, text in (
                (("clean", "hot"), "hot and clean sliced"),
                (("clean", "cool"), "cool and clean sliced"),
                (("clean",), "clean sliced"),
                (("hot",), "hot sliced"),
                (("cool",), "cool sliced"),
            ):
                if all(x in s for x in need):
                    return f"This is a {text} {o}."
        if "clean" in s and "hot" in s:
            return f"This is a hot and clean {o}."
        if "clean" in s and "cool" in s:
            return f"This is a cool and clean {o}."
        if "hot" in s:
            return f"This is a hot {o}."
        if "clean" in s:
            return f"This is a clean {o}."
        if "cool" in s:
            return f"This is a cold {o}."
        if "sliced" in s:
            return f"This is a sliced {o}."
        return f"There's nothing special about {o}."

    def step(self, command: str) -> str:
        command = command.strip()
        if command not in self.admissible():
            return NOTHING
        if command == "help":
            return HELP
        if command == "look":
            return self.look()
        if command == "inventory":
            return f"You are carrying: a {self.held}." if self.held else "You are not carrying anything."
        if command.startswith("go to "):
            r = command[6:]
            self.here = self.loc[r]
            at = r if self.logic == "0.4.2" else self.loc_names[r]
            return f"You arrive at {at}. {self.view(r)}"
        if command.startswith("open "):
            r = command[5:]
            self.is_open[r] = True
            return f"You open the {r}. {self.view(r)}"
        if command.startswith("close "):
            r = command[6:]
            self.is_open[r] = False
            return f"You close the {r}."
        if command.startswith("examine "):
            x = command[8:]
            return self.view(x) if x in self.recs else self.examine_object(x)
        if command.startswith("use "):
            self.toggled.add(command[4:])
            return f"You turn on the {command[4:]}."
        if command.startswith("take "):
            o, r = command[5:].split(" from ")
            self.where[o].remove(r)
            self.at[o].discard(self.here)
            self.not_in.add((o, r))
            self.held = o
            return f"You pick up the {o} from the {r}."
        if command.startswith("move "):
            o, r = command[5:].split(" to ")
            if r not in self.where[o]:
                self.where[o].append(r)
            self.at[o].add(self.here)
            self.not_in.discard((o, r))
            self.held = None
            return f"You move the {o} to the {r}."
        if command.startswith("put "):
            o, r = command[4:].split(" in/on ")
            if r not in self.where[o]:
                self.where[o].append(r)
            self.at[o].add(self.here)
            self.not_in.discard((o, r))
            self.held = None
            return f"You put the {o} in/on the {r}."
        verb, rest = command.split(" ", 1)
        o, r = rest.split(" with ")
        if verb == "slice":
            self.state[o].add("sliced")
            return f"You sliced the {o} with the {r}."
        s = self.state[o]
        if verb == "heat":
            s.add("hot")
            s.discard("cool")
        elif verb == "cool":
            s.add("cool")
            s.discard("hot")
        else:
            s.add("clean")
        return f"You {verb} the {o} using the {r}."

    def won(self) -> bool:
        t = self.task
        kind = t["type"]
        if kind == "look_at_obj_in_light":
            if self.held is None or self.kind[self.held] != t["object"] or not self.typed[self.held]:
                return False
            return any(
                self.kind[lamp] == t["lamp"] and lamp in self.toggled and self.loc[r] == self.here
                for lamp, w in self.lamps.items()
                for r in w
            )
        placed = [
            (o, r)
            for o, rs in self.where.items()
            for r in rs
            if self.typed[o]
            and not self.recs[r].get("untyped")
            and self.kind[o] == t["object"]
            and self.kind[r] == t["target"]
        ]
        if kind == "pick_two_obj_and_place":
            per: dict[str, set] = {}
            for o, r in placed:
                per.setdefault(r, set()).add(o)
            return any(len(x) >= 2 for x in per.values())
        need = {
            "pick_clean_then_place_in_recep": ("clean", "cleanable"),
            "pick_heat_then_place_in_recep": ("hot", "heatable"),
            "pick_cool_then_place_in_recep": ("cool", "coolable"),
        }.get(kind)
        if need is None:
            return bool(placed)
        return any(need[0] in self.state[o] and self.obj[o][need[1]] for o, _ in placed)
