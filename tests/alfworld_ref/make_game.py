"""Write ALFWorld-format games (game.tw-pddl + traj_data.json) from a neutral layout dict.

Stdlib only: runs both in askloop's venv (import tests) and in the alfworld venv
(reference engine). The game file embeds the PDDL domain and the TWL2 grammar that the
installed alfworld==0.4.2 ships (alfworld/data/alfred.pddl, alfred.twl2), read from
$(repo)/.cache/alfworld-venv; when that venv is missing (pure import tests) a placeholder
domain/grammar is embedded instead and the file is only good for the importer.

Layout::

    {"scene": "kitchen",
     "receptacles": [{"name": "drawer 1", "openable": true, "open": false},
                     {"name": "diningtable 1"}, {"name": "microwave 1", "openable": true}, ...],
     "objects": [{"name": "mug 1", "in": "diningtable 1"}, ...],
     "toggles": [{"name": "desklamp 1", "in": "sidetable 1"}],
     "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"}}

Optional keys: receptacle "location" (receptacles sharing a location string share one PDDL
location, as ALFRED's stacked drawers do), object flags "pickupable", "cleanable", "heatable",
"coolable", "sliceable", "receptacle_object" (defaults from ALFRED's vocabularies in
sim/household/data/alfred_vocab.json), toggle "on"; task "lamp" (look_at_obj_in_light);
top-level "task_text" (the goal sentence, default: first ALFWorld template for the type);
top-level "can_contain" ({receptacle type: [object types]}, lowercase; default: ALFRED's
VAL_RECEPTACLE_OBJECTS restricted to the object types in the scene, as ALFWorld does);
"floor_objects" ([{"name": "chair 1", "location": <receptacle name or location key>}]: objects
at a location but in no receptacle, as ALFRED's windows and chairs); object "also_in" (more
receptacles the object is in); "generic_objects" (true: also declare ALFWorld's bare per-class objects, e.g. "SaltShaker - object");
"start" (a receptacle name to start at; default: the middle of the room, a location
without receptacle, as in ALFWorld's games); "seed" (coordinates); "numeric_facts" (true: add
the numeric facts ALFRED's planner writes into :init, ``(= (distance loc_a loc_b) 7)`` and
``(= (totalCost) 0)``, which the real engine ignores).

Names: each instance gets a mangled ALFRED id, e.g. ``Mug_bar__plus_01_dot_25_bar__plus_00_dot_90_bar__minus_02_dot_10``
(``Mug|+01.25|+00.90|-02.10``). AlfredDemangler sorts all ids as strings and hands out the
numbers of a type from n down to 1 (the lexicographically *first* id of a type gets the
*highest* number); the coordinates are chosen so that this reproduces the layout's names.
Instance numbers of a type must therefore be exactly 1..n.
"""

from __future__ import annotations

import glob
import json
import random
import re
from itertools import pairwise
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
VOCAB_PATH = REPO / "sim" / "household" / "data" / "alfred_vocab.json"
VENV = REPO / ".cache" / "alfworld-venv"

TASK_TYPES = (
    "pick_and_place_simple",
    "look_at_obj_in_light",
    "pick_clean_then_place_in_recep",
    "pick_heat_then_place_in_recep",
    "pick_cool_then_place_in_recep",
    "pick_two_obj_and_place",
)

_vocab_cache: dict | None = None


def vocab() -> dict:
    global _vocab_cache
    if _vocab_cache is None:
        _vocab_cache = json.loads(VOCAB_PATH.read_text())
    return _vocab_cache


def logic_files() -> tuple[str, str] | None:
    """(alfred.pddl, alfred.twl2) texts from the installed alfworld, or None."""
    hits = sorted(glob.glob(str(VENV / "lib" / "python*" / "site-packages" / "alfworld" / "data")))
    for d in hits:
        p, g = Path(d) / "alfred.pddl", Path(d) / "alfred.twl2"
        if p.exists() and g.exists():
            return p.read_text(), g.read_text()
    return None


PLACEHOLDER_DOMAIN = ";; placeholder: alfworld venv not installed (run tests/alfworld_ref/setup.sh)\n"
PLACEHOLDER_GRAMMAR = (
    'grammar :: """\n    {\n        "task": [\n            {\n'
    '                "rhs": "Your task is to: UNKNOWN GOAL."\n            }\n        ]\n'
    '    }\n""";\n'
)


def pddl_type(kind: str) -> str:
    """'sinkbasin' -> 'SinkBasin' (ALFRED class name)."""
    try:
        return vocab()["pddl_name"][kind]
    except KeyError:
        raise ValueError(f"unknown ALFRED type {kind!r}") from None


def split_name(name: str) -> tuple[str, int]:
    m = re.fullmatch(r"([a-z]+) (\d+)", name)
    if not m:
        raise ValueError(f"bad instance name {name!r}: expected 'type N', e.g. 'mug 1'")
    return m.group(1), int(m.group(2))


def mangle(text: str) -> str:
    """ALFRED id -> PDDL-safe name, as ALFWorld's problems spell them."""
    return (
        text.replace("|", "_bar_")
        .replace("-", "_minus_")
        .replace("+", "_plus_")
        .replace(".", "_dot_")
        .replace(",", "_comma_")
    )


def _coord(v: float) -> str:
    s = f"{abs(v):05.2f}"
    if s == "00.00":
        return s  # ALFRED prints an unsigned zero (e.g. Dresser|+02.68|00.00|+01.51)
    return ("-" if v < 0 else "+") + s


def _ids_for_type(ptype: str, count: int, rng: random.Random) -> list[str]:
    """Return mangled ids for instances 1..count (index 0 = instance 1)."""
    seen, raw = set(), []
    while len(raw) < count:
        xyz = [round(rng.uniform(-3, 3), 2) for _ in range(3)]
        if rng.random() < 0.1:
            xyz[1] = 0.0
        if ptype == "SinkBasin":
            text = "Sink|" + "|".join(_coord(v) for v in xyz) + "|SinkBasin"
        elif ptype == "BathtubBasin":
            text = "Bathtub|" + "|".join(_coord(v) for v in xyz) + "|BathtubBasin"
        else:
            text = ptype + "|" + "|".join(_coord(v) for v in xyz)
        m = mangle(text)
        if m not in seen:
            seen.add(m)
            raw.append(m)
    raw.sort()
    # the demangler gives the first sorted id the number `count`, the last one 1
    return list(reversed(raw))


def _instances(names: list[str], what: str) -> dict[str, list[str]]:
    by_type: dict[str, list[int]] = {}
    for n in names:
        t, i = split_name(n)
        by_type.setdefault(t, []).append(i)
    for t, nums in by_type.items():
        if sorted(nums) != list(range(1, len(nums) + 1)):
            raise ValueError(f"{what} of type {t!r} must be numbered 1..{len(nums)}, got {sorted(nums)}")
    return by_type


def default_description(task: dict) -> str:
    t = task["type"]
    tmpl = vocab()["goal_templates"][t][0]
    return tmpl.format(obj=task.get("object", ""), recep=task.get("target", ""), toggle=task.get("lamp", ""), mrecep="")


GOALS = {
    "pick_and_place_simple": """
        (:goal
            (and
                (exists (?r - receptacle)
                    (exists (?o - object)
                        (and
                            (inReceptacle ?o ?r)
                            (objectType ?o {obj}Type)
                            (receptacleType ?r {recep}Type)
                        )
                    )
                )
            )
        )""",
    "pick_clean_then_place_in_recep": """
        (:goal
            (and
                (exists (?r - receptacle)
                    (exists (?o - object)
                        (and
                            (cleanable ?o)
                            (objectType ?o {obj}Type)
                            (receptacleType ?r {recep}Type)
                            (isClean ?o)
                            (inReceptacle ?o ?r)
                        )
                    )
                )
            )
        )""",
    "pick_heat_then_place_in_recep": """
        (:goal
            (and
                (exists (?r - receptacle)
                    (exists (?o - object)
                        (and
                            (heatable ?o)
                            (objectType ?o {obj}Type)
                            (receptacleType ?r {recep}Type)
                            (isHot ?o)
                            (inReceptacle ?o ?r)
                        )
                    )
                )
            )
        )""",
    "pick_cool_then_place_in_recep": """
        (:goal
            (and
                (exists (?r - receptacle)
                    (exists (?o - object)
                        (and
                            (coolable ?o)
                            (objectType ?o {obj}Type)
                            (receptacleType ?r {recep}Type)
                            (isCool ?o)
                            (inReceptacle ?o ?r)
                        )
                    )
                )
            )
        )""",
    "pick_two_obj_and_place": """
        (:goal
            (and
                (exists (?r - receptacle)
                    (exists (?o1 - object)
                        (and
                            (objectType ?o1 {obj}Type)
                            (receptacleType ?r {recep}Type)
                            (inReceptacle ?o1 ?r)
                            (exists (?o2 - object)
                                (and
                                    (not (= ?o1 ?o2))
                                    (objectType ?o2 {obj}Type)
                                    (receptacleType ?r {recep}Type)
                                    (inReceptacle ?o2 ?r)
                                )
                            )
                        )
                    )
                )
            )
        )""",
    "look_at_obj_in_light": """
        (:goal
             (and
                 (exists (?ot - object
                          ?r - receptacle
                          ?a - agent
                          ?l - location)
                     (and
                         (objectType ?ot {toggle}Type)
                         (toggleable ?ot)
                         (isToggled ?ot)
                         (receptacleAtLocation ?r ?l)
                         (atLocation ?a ?l)
                         (inReceptacle ?ot ?r)
                     )
                 )
                 (exists (?o - object
                          ?a - agent)
                     (and
                         (objectType ?o {obj}Type)
                         (holds ?a ?o)
                     )
                 )
             )
        )""",
}


def to_json_211(domain: str, grammar: str) -> tuple[str, str]:
    """Undo ALFWorld's 2.1.1 -> 2.1.2 patch (its scripts/patch_twpddl): the game files of the
    json_2.1.1 release said "You arrive at {lend.name}." (the location: "You arrive at loc 3."),
    "put {o} in/on {r}" / "You put the {o.name} in/on the {r.name}." and had no help action;
    their CleanObject also accepted SinkType. alfworld==0.4.2 downloads json_2.1.2 (patched)."""
    grammar = grammar.replace("You arrive at {r.name}.", "You arrive at {lend.name}.")
    grammar = grammar.replace("move {o} to {r}", "put {o} in/on {r}")
    grammar = grammar.replace("You move the {o.name} to the {r.name}.", "You put the {o.name} in/on the {r.name}.")
    i = grammar.find("action help {")
    if i >= 0:
        j = grammar.index('""";\n}', i) + len('""";\n}')
        grammar = grammar[:i].rstrip("\n") + "\n" + grammar[j:].lstrip("\n")
    i = domain.find("(:action help")
    if i >= 0:
        depth, j = 0, i
        while True:
            depth += {"(": 1, ")": -1}.get(domain[j], 0)
            j += 1
            if depth == 0:
                break
        domain = domain[:i] + domain[j:]
    domain = domain.replace(";(receptacleType ?r SinkType)", "(receptacleType ?r SinkType)")
    return domain, grammar


def build(layout: dict, logic: str = "0.4.2") -> tuple[dict, dict]:
    """Return (game.tw-pddl data, traj_data) for a layout.

    logic: "0.4.2" embeds alfworld 0.4.2's alfred.pddl/alfred.twl2 (what its json_2.1.2 data
    holds too, up to the domain's SinkType clause); "2.1.1" the older json_2.1.1 variant
    (see to_json_211)."""
    v = vocab()
    rng = random.Random(layout.get("seed", 0))
    recs = layout.get("receptacles") or []
    objs = layout.get("objects") or []
    toggles = layout.get("toggles") or []
    task = layout.get("task") or {}
    if task.get("type") not in TASK_TYPES:
        raise ValueError(f"unknown task type {task.get('type')!r}")
    rec_names = [r["name"] for r in recs]
    if len(set(rec_names)) != len(rec_names):
        raise ValueError("duplicate receptacle names")
    floor = layout.get("floor_objects") or []
    ent_names = [o["name"] for o in objs] + [t["name"] for t in toggles] + [f["name"] for f in floor]
    if len(set(ent_names)) != len(ent_names):
        raise ValueError("duplicate object names")
    if set(rec_names) & set(ent_names):
        raise ValueError("a name is used both as a receptacle and as an object")
    rec_by_type = _instances(rec_names, "receptacles")
    obj_by_type = _instances(ent_names, "objects")

    ids: dict[str, str] = {}
    for t, nums in {**rec_by_type, **obj_by_type}.items():
        pt = pddl_type(t)
        for i, mid in enumerate(_ids_for_type(pt, len(nums), rng), start=1):
            ids[f"{t} {i}"] = mid

    # locations: one per receptacle unless "location" groups them, plus the start spot
    loc_of_key: dict[str, str] = {}
    rec_loc: dict[str, str] = {}
    used = set()

    def new_loc() -> str:
        while True:
            parts = [
                rng.randint(-12, 12),
                rng.randint(-12, 12),
                rng.randint(0, 3),
                rng.choice([-30, 0, 15, 30, 45, 60]),
            ]
            s = "loc|" + "|".join(str(p) for p in parts)
            m = mangle(s)
            if m not in used:
                used.add(m)
                return m

    for r in recs:
        key = r.get("location", r["name"])
        if key not in loc_of_key:
            loc_of_key[key] = new_loc()
        rec_loc[r["name"]] = loc_of_key[key]
    start = layout.get("start")
    if start is None:
        start_loc = new_loc()
    elif start in rec_loc:
        start_loc = rec_loc[start]
    else:
        raise ValueError(f"start {start!r} is not a receptacle")

    def flag(o: dict, key: str, listname: str) -> bool:
        if key in o:
            return bool(o[key])
        return pddl_type(split_name(o["name"])[0]) in v[listname]

    init: list[str] = []
    for r in recs:
        if not r.get("untyped"):
            init.append(f"(receptacleType {ids[r['name']]} {pddl_type(r.get('type') or split_name(r['name'])[0])}Type)")
    for o in objs + toggles + floor:
        if not o.get("untyped"):
            init.append(f"(objectType {ids[o['name']]} {pddl_type(o.get('type') or split_name(o['name'])[0])}Type)")

    # canContain
    present_otypes = sorted({pddl_type(o.get("type") or split_name(o["name"])[0]) for o in objs})
    cc = layout.get("can_contain")
    for rt in sorted({pddl_type(r.get("type") or split_name(r["name"])[0]) for r in recs}):
        if cc is not None:
            allowed = [pddl_type(x) for x in cc.get(rt.lower(), [])]
        else:
            allowed = [ot for ot in present_otypes if ot in v["can_contain"].get(rt, [])]
        for ot in allowed:
            init.append(f"(canContain {rt}Type {ot}Type)")

    for o in objs:
        if o.get("pickupable", True):
            init.append(f"(pickupable {ids[o['name']]})")
        if flag(o, "receptacle_object", "movable_receptacles"):
            init.append(f"(isReceptacleObject {ids[o['name']]})")
    for r in recs:
        if r.get("openable", False):
            init.append(f"(openable {ids[r['name']]})")
            if r.get("open", False):
                init.append(f"(opened {ids[r['name']]})")
        elif r.get("open", False):
            raise ValueError(f"{r['name']}: open but not openable")
    init.append(f"(atLocation agent1 {start_loc})")
    for key, lst in (
        ("cleanable", "cleanable"),
        ("heatable", "heatable"),
        ("coolable", "coolable"),
        ("sliceable", "sliceable"),
    ):
        for o in objs:
            if flag(o, key, lst):
                init.append(f"({key} {ids[o['name']]})")
    for t in toggles:
        init.append(f"(toggleable {ids[t['name']]})")
        for extra in t.get("also_in", []):
            init.append(f"(inReceptacle {ids[t['name']]} {ids[extra]})")
        if t.get("on", False):
            init.append(f"(isOn {ids[t['name']]})")
        if t.get("toggled", False):
            init.append(f"(isToggled {ids[t['name']]})")
    for o in objs:
        for key, pred in (("hot", "isHot"), ("cool", "isCool"), ("clean", "isClean"), ("sliced", "isSliced")):
            if o.get(key):
                init.append(f"({pred} {ids[o['name']]})")
        for x in o.get("contains", []):
            if x not in ids:
                raise ValueError(f"{o['name']}: contains unknown object {x!r}")
            init.append(f"(inReceptacleObject {ids[x]} {ids[o['name']]})")
    for o in objs + toggles:
        where = o.get("in")
        if where is None:
            raise ValueError(f"{o['name']}: missing 'in'")
        if where not in rec_loc:
            raise ValueError(f"{o['name']}: unknown receptacle {where!r}")
        init.append(f"(inReceptacle {ids[o['name']]} {ids[where]})")
        for extra in o.get("also_in", []):
            if extra not in rec_loc:
                raise ValueError(f"{o['name']}: unknown receptacle {extra!r}")
            init.append(f"(inReceptacle {ids[o['name']]} {ids[extra]})")
    for r in recs:
        init.append(f"(receptacleAtLocation {ids[r['name']]} {rec_loc[r['name']]})")
    for o in objs + toggles:
        init.append(f"(objectAtLocation {ids[o['name']]} {rec_loc[o['in']]})")
    for f in floor:
        key = f.get("location")
        if key in rec_loc:
            loc = rec_loc[key]
        else:
            if key not in loc_of_key:
                loc_of_key[key] = new_loc()
            loc = loc_of_key[key]
        init.append(f"(objectAtLocation {ids[f['name']]} {loc})")

    if layout.get("numeric_facts"):
        # what ALFRED's planner writes into its problems and alfworld 0.4.2 ignores
        locs = sorted(used)
        init += [f"(= (distance {a} {b}) {rng.randint(1, 12)})" for a, b in pairwise(locs)]
        init.append("(= (totalCost) 0)")

    # goal
    t = task["type"]
    fmt = {
        "obj": pddl_type(task["object"]),
        "recep": pddl_type(task["target"]) if task.get("target") else "",
        "toggle": pddl_type(task["lamp"]) if task.get("lamp") else "",
    }
    if t == "look_at_obj_in_light" and not fmt["toggle"]:
        raise ValueError("look_at_obj_in_light needs task.lamp")
    if t != "look_at_obj_in_light" and not fmt["recep"]:
        raise ValueError(f"{t} needs task.target")
    goal = GOALS[t].format(**fmt)

    otypes = sorted(set(v["object_types"]) | set(v["movable_receptacles"]) | {"Sink", "Bathtub"})
    rtypes = sorted(set(v["receptacle_types"]))
    obj_decl = [f"        {ids[o['name']]} - object" for o in objs + toggles + floor]
    rec_decl = [f"        {ids[r['name']]} - receptacle" for r in recs]
    loc_decl = [f"        {loc} - location" for loc in sorted(used)]
    generic = []
    if layout.get("generic_objects"):
        # ALFWorld's problems also declare one bare object per ALFRED class ("SaltShaker - object");
        # they occur in no fact, so the engine never sees them.
        generic = [f"        {x} - object" for x in otypes]
    lines = [
        "",
        f"(define (problem plan_askloop_{layout.get('scene', 'kitchen')})",
        "(:domain alfred)",
        "(:objects",
        "agent1 - agent",
        *generic,
        *[f"        {x}Type - otype" for x in otypes],
        *[f"        {x}Type - rtype" for x in rtypes],
        "",
        *obj_decl,
        *rec_decl,
        *loc_decl,
        "        )",
        "",
        "(:init",
        *[f"        {f}" for f in init],
        "        )",
        "",
        goal,
        "    )",
        "    ",
    ]
    problem = "\n".join(lines)

    description = layout.get("task_text") or task.get("description") or default_description(task)
    files = logic_files()
    domain, grammar = files if files else (PLACEHOLDER_DOMAIN, PLACEHOLDER_GRAMMAR)
    if logic == "2.1.1" and files:
        domain, grammar = to_json_211(domain, grammar)
    elif logic not in ("0.4.2", "2.1.1"):
        raise ValueError(f"unknown logic {logic!r}")
    if "UNKNOWN GOAL" not in grammar:
        raise ValueError("grammar has no 'UNKNOWN GOAL' slot")
    grammar = grammar.replace("UNKNOWN GOAL", description)
    game = {"pddl_domain": domain, "grammar": grammar, "pddl_problem": problem, "solvable": True, "walkthrough": None}
    traj = {
        "task_type": t,
        "task_id": "askloop_" + layout.get("scene", "kitchen"),
        "pddl_params": {
            "object_target": pddl_type(task["object"]),
            "parent_target": fmt["recep"],
            "toggle_target": fmt["toggle"],
            "mrecep_target": "",
            "object_sliced": False,
        },
        "scene": {"scene_type": layout.get("scene", "kitchen")},
        "turk_annotations": {"anns": [{"task_desc": description[:1].upper() + description[1:] + "."}]},
    }
    return game, traj


def write_game(layout: dict, directory: Path, logic: str = "0.4.2") -> Path:
    """Write game.tw-pddl and traj_data.json into `directory`; return the game file path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    game, traj = build(layout, logic=logic)
    path = directory / "game.tw-pddl"
    path.write_text(json.dumps(game))
    (directory / "traj_data.json").write_text(json.dumps(traj, indent=1))
    return path


EXAMPLE = {
    "scene": "kitchen",
    "receptacles": [
        {"name": "drawer 1", "openable": True, "open": False},
        {"name": "drawer 2", "openable": True, "open": True},
        {"name": "diningtable 1"},
        {"name": "countertop 1"},
        {"name": "microwave 1", "openable": True},
        {"name": "fridge 1", "openable": True},
        {"name": "sinkbasin 1"},
        {"name": "sidetable 1"},
        {"name": "cabinet 1", "openable": True},
    ],
    "objects": [
        {"name": "mug 1", "in": "diningtable 1"},
        {"name": "mug 2", "in": "countertop 1"},
        {"name": "apple 1", "in": "fridge 1"},
        {"name": "fork 1", "in": "drawer 1"},
        {"name": "spoon 1", "in": "drawer 2"},
        {"name": "knife 1", "in": "countertop 1"},
    ],
    "toggles": [],
    "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
}

if __name__ == "__main__":
    import sys

    out = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/askloop-alfworld-example")
    print(write_game(EXAMPLE, out))
