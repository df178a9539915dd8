"""Random ALFWorld-like layouts (all six task types) and a plan that solves each.

Stdlib only. ``random_layout(seed, task_type)`` draws a room of the task's scene kind from
ALFRED's vocabularies (sim/household/data/alfred_vocab.json): several instances per
receptacle type, openable receptacles (some open), receptacles sharing a location
(stacked drawers/cabinets), the appliances the task needs, distractor objects, several
instances of the task's object, lamps for look_at_obj_in_light, sometimes a start at a
receptacle. ``solve(layout)`` returns commands that win it in the alfworld-0.4 dialect.
"""

from __future__ import annotations

import random

try:
    from .make_game import TASK_TYPES, split_name, vocab
except ImportError:  # run as a script from this directory
    from make_game import TASK_TYPES, split_name, vocab

APPLIANCE = {
    "pick_clean_then_place_in_recep": ("clean", "sinkbasin"),
    "pick_heat_then_place_in_recep": ("heat", "microwave"),
    "pick_cool_then_place_in_recep": ("cool", "fridge"),
}
ABILITY = {
    "pick_clean_then_place_in_recep": "cleanable",
    "pick_heat_then_place_in_recep": "heatable",
    "pick_cool_then_place_in_recep": "coolable",
}
MULTI = {
    "cabinet",
    "drawer",
    "countertop",
    "shelf",
    "sidetable",
    "stoveburner",
    "garbagecan",
    "armchair",
    "diningtable",
    "desk",
    "dresser",
    "bed",
    "sofa",
    "safe",
}
LAMP_HOSTS = ("sidetable", "desk", "dresser", "diningtable", "coffeetable", "shelf")


def _low(xs):
    return [x.lower() for x in xs]


def random_layout(seed: int, task_type: str | None = None, quirks: bool = False) -> dict:
    """quirks=True adds what real ALFWorld problems have and the plain generator does not:
    objects listed in two receptacles, receptacle objects with contents, objects that start
    cool (in the fridge) or hot, stacks of three receptacles at one location, and the numeric
    facts ALFRED's planner writes into :init (distances, totalCost)."""
    v = vocab()
    rng = random.Random(seed)
    task_type = task_type or rng.choice(TASK_TYPES)
    if task_type not in TASK_TYPES:
        raise ValueError(task_type)
    scenes = v["task_scenes"][task_type]
    if task_type == "pick_clean_then_place_in_recep":
        scenes = [s for s in scenes if s in ("kitchen", "bathroom")]
    scene = rng.choice(scenes)
    cc = {k.lower(): set(_low(x)) for k, x in v["can_contain"].items()}
    openable = set(_low(v["openable"]))
    rec_pool = _low(v["receptacles_per_scene"][scene])

    # task object and target
    pickable = sorted({o for r in rec_pool for o in cc.get(r, ())})
    if task_type in ABILITY:
        pickable = [o for o in pickable if o in _low(v[ABILITY[task_type]])]
    need_app = APPLIANCE.get(task_type, (None, None))[1]
    for _ in range(1000):
        obj = rng.choice(pickable)
        targets = [r for r in rec_pool if obj in cc.get(r, ()) and r != need_app]
        if task_type == "look_at_obj_in_light" or targets:
            break
    else:
        raise RuntimeError("no task object")
    target = rng.choice(targets) if task_type != "look_at_obj_in_light" and targets else None

    # receptacle types
    kinds = set(rng.sample(rec_pool, k=min(len(rec_pool), rng.randint(4, 9))))
    if target:
        kinds.add(target)
    if need_app:
        kinds.add(need_app)
    lamp = None
    if task_type == "look_at_obj_in_light":
        lamp = rng.choice(["desklamp", "floorlamp"])
        hosts = [h for h in LAMP_HOSTS if h in rec_pool] or rec_pool
        kinds.add(rng.choice(hosts))
    hosts_for = {o: [r for r in kinds if o in cc.get(r, ())] for o in pickable}
    if not hosts_for.get(obj):
        kinds.add(rng.choice([r for r in rec_pool if obj in cc.get(r, ())]))

    receptacles = []
    for kind in sorted(kinds):
        n = rng.randint(1, 4) if kind in MULTI else 1
        shared = None
        for i in range(1, n + 1):
            r = {"name": f"{kind} {i}"}
            if kind in openable:
                r["openable"] = True
                r["open"] = rng.random() < 0.2
            if (
                kind in ("drawer", "cabinet")
                and n >= 2
                and i <= (3 if quirks else 2)
                and (quirks or rng.random() < 0.5)
            ):
                shared = shared or f"{kind}-stack"
                r["location"] = shared
            receptacles.append(r)
    rec_names = [r["name"] for r in receptacles]
    by_kind: dict[str, list[str]] = {}
    for n in rec_names:
        by_kind.setdefault(split_name(n)[0], []).append(n)

    # objects
    counts = {obj: rng.randint(2, 3) if task_type == "pick_two_obj_and_place" else rng.randint(1, 3)}
    candidates = sorted({o for r in kinds for o in cc.get(r, ())} - {obj})
    for o in rng.sample(candidates, k=min(len(candidates), rng.randint(3, 8))):
        counts[o] = rng.randint(1, 3)
    objects = []
    for o, n in sorted(counts.items()):
        hosts = [r for r in rec_names if o in cc.get(split_name(r)[0], ())]
        if o == obj and target:
            hosts = [r for r in hosts if split_name(r)[0] != target] or hosts
        if not hosts:
            continue
        for i in range(1, n + 1):
            objects.append({"name": f"{o} {i}", "in": rng.choice(hosts)})

    toggles = []
    if lamp:
        lamp_hosts = [r for r in rec_names if split_name(r)[0] in LAMP_HOSTS] or rec_names
        for i in range(1, rng.randint(1, 2) + 1):
            toggles.append({"name": f"{lamp} {i}", "in": rng.choice(lamp_hosts)})

    if quirks and objects:
        movable = set(_low(v["movable_receptacles"]))
        o = rng.choice(objects)
        others = [r for r in rec_names if r != o["in"]]
        if others:
            o["also_in"] = [rng.choice(others)]
        holders = [x for x in objects if split_name(x["name"])[0] in movable]
        if holders:
            h = rng.choice(holders)
            h["contains"] = [x["name"] for x in rng.sample(objects, k=min(2, len(objects))) if x is not h]
        for x in objects:
            if split_name(x["in"])[0] == "fridge" and rng.random() < 0.7:
                x["cool"] = True
            elif rng.random() < 0.05:
                x["hot"] = True

    task = {"type": task_type, "object": obj}
    if lamp:
        task["lamp"] = lamp
    else:
        task["target"] = target
    tmpl = rng.choice(v["goal_templates"][task_type])
    layout = {
        "scene": scene,
        "seed": seed,
        "receptacles": receptacles,
        "objects": objects,
        "toggles": toggles,
        "task": task,
        "task_text": tmpl.format(obj=obj, recep=target or "", toggle=lamp or "", mrecep=""),
    }
    if rng.random() < 0.25:
        layout["start"] = rng.choice(rec_names)
    if quirks:
        layout["numeric_facts"] = True
    return layout


def stack_probe(layout: dict, plan: list[str]) -> list[str]:
    """After the plan: move an object between receptacles sharing a location, then look (the
    real engine then lists it under "Next to it, you see")."""
    if layout["task"]["type"] == "look_at_obj_in_light":
        return []  # the plan ends holding the object
    cc = {k.lower(): set(_low(x)) for k, x in vocab()["can_contain"].items()}
    groups: dict[str, list[str]] = {}
    for r in layout["receptacles"]:
        if "location" in r:
            groups.setdefault(r["location"], []).append(r["name"])
    moved = {c.split(" ")[1] + " " + c.split(" ")[2] for c in plan if c.startswith("take ")}
    for names in groups.values():
        for o in layout["objects"]:
            if o["in"] in names and o["name"] not in moved and not o.get("also_in"):
                dests = [r for r in names if r != o["in"] and split_name(o["name"])[0] in cc.get(split_name(r)[0], ())]
                if dests:
                    return [
                        f"go to {o['in']}",
                        f"open {o['in']}",
                        f"open {dests[0]}",
                        f"take {o['name']} from {o['in']}",
                        "look",
                        f"move {o['name']} to {dests[0]}",
                        "look",
                        f"take {o['name']} from {dests[0]}",
                        f"move {o['name']} to {o['in']}",
                        "look",
                    ]
    return []


def solve(layout: dict, logic: str = "0.4.2") -> list[str]:
    """Commands that win the layout's task (from the start state); logic "2.1.1" puts with
    "put O in/on R" instead of "move O to R"."""
    loc = {}
    for r in layout["receptacles"]:
        loc[r["name"]] = r.get("location", r["name"])
    is_open = {r["name"]: (not r.get("openable")) or r.get("open", False) for r in layout["receptacles"]}
    where = {o["name"]: o["in"] for o in layout["objects"]}
    here = loc.get(layout.get("start")) if layout.get("start") else None
    cmds: list[str] = []

    def go(r):
        nonlocal here
        if here != loc[r]:
            cmds.append(f"go to {r}")
            here = loc[r]

    def open_(r):
        if not is_open[r]:
            cmds.append(f"open {r}")
            is_open[r] = True

    def fetch(o):
        r = where[o]
        go(r)
        open_(r)
        cmds.append(f"take {o} from {r}")

    task = layout["task"]
    mine = [o for o in where if split_name(o)[0] == task["object"]]
    if task["type"] == "look_at_obj_in_light":
        fetch(mine[0])
        lamp = next(t for t in layout["toggles"] if split_name(t["name"])[0] == task["lamp"])
        go(lamp["in"])
        cmds.append(f"use {lamp['name']}")
        return cmds
    targets = [r["name"] for r in layout["receptacles"] if split_name(r["name"])[0] == task["target"]]
    # prefer a target that does not hold the objects we fetch (keeps the plan simple)
    dest = targets[0]
    need = 2 if task["type"] == "pick_two_obj_and_place" else 1
    movers = [o for o in mine if where[o] != dest][:need]
    if need == 2 and len(movers) < 2:
        movers = [o for o in mine if where[o] != dest][: need - sum(1 for o in mine if where[o] == dest)]
    for o in movers:
        fetch(o)
        if task["type"] in APPLIANCE:
            verb, app = APPLIANCE[task["type"]]
            a = next(r["name"] for r in layout["receptacles"] if split_name(r["name"])[0] == app)
            go(a)
            cmds.append(f"{verb} {o} with {a}")
        go(dest)
        open_(dest)
        cmds.append(f"move {o} to {dest}" if logic == "0.4.2" else f"put {o} in/on {dest}")
        where[o] = dest
    return cmds
