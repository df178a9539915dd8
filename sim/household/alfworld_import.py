"""Load an ALFWorld game (``game.tw-pddl`` + ``traj_data.json``) into askloop's neutral layout.

Pure standard library: no alfworld, TextWorld or Fast Downward here. The result is the
layout dict the native household engine takes::

    {"scene": "kitchen",
     "receptacles": [{"name": "drawer 1", "openable": True, "open": False}, {"name": "countertop 1"}, ...],
     "objects": [{"name": "mug 2", "in": "countertop 1"}, ...],
     "toggles": [{"name": "desklamp 1", "in": "sidetable 1"}],
     "task": {"type": "pick_heat_then_place_in_recep", "object": "mug", "target": "countertop"},
     "task_text": "put a hot mug in countertop"}

``task_text`` is the goal sentence of the game's grammar ("Your task is to: <task_text>.").

Names are those alfworld==0.4.2 prints: ``AlfredDemangler(shuffle=False)`` (alfworld's
``agents/utils/misc.py::Demangler``) applied to the PDDL ids *as Fast Downward hands them
over, i.e. lowercased*. The rule, reproduced by :func:`demangle_ids`:

* the ids of every entity that occurs in a fact are sorted as strings;
* an id's kind is the text before its first ``_bar_`` (``mug_bar__plus_01...`` -> ``mug``),
  plus ``basin`` when the id contains ``basin`` (``sink_bar_..._bar_sinkbasin`` -> ``sinkbasin``);
* walking the sorted ids, each kind's numbers are handed out from n down to 1: the
  lexicographically first id of a kind is ``mug n``, the last ``mug 1``;
* ids without ``_bar_`` (types, ``agent1``) keep their text.

Optional keys appear only when they differ from the defaults in ``make_game`` /
``data/alfred_vocab.json``: object ``pickupable``/``cleanable``/``heatable``/``coolable``/
``sliceable``/``receptacle_object``, ``also_in`` (an object listed in several receptacles),
receptacle/object ``type`` (its PDDL type, when the name's word differs: json_2.1.1 has
``Bathtub|..|SinkBasin`` ids of type SinkBasinType, printed ``bathtubbasin 1``, usable to clean);
toggle ``on``/``toggled`` (and ``also_in``, lamps too can be in two receptacles); object ``hot``/``cool``/``clean``/``sliced`` (initial states: ALFRED
starts some objects cool) and ``contains`` (objects listed inside a receptacle object by
``inReceptacleObject``, shown by ``examine``); receptacle/object ``untyped`` (no receptacleType/objectType fact, as in a few
json_2.1.1 problems: nothing can be put in such a receptacle, such an object cannot be put
anywhere); ``location_names`` ({receptacle: "loc N"}, the demangled PDDL location, which
the json_2.1.1 grammar prints on arrival: "You arrive at loc 3."); receptacle ``location`` (only for receptacles that share one PDDL location:
they get the same ``loc N`` key); top-level ``start`` (the agent starts at a receptacle's
location), ``can_contain`` (when the problem's canContain differs from ALFRED's table
restricted to the scene's object types) and ``floor_objects`` (objects at a location but in
no receptacle, e.g. ALFRED's windows and chairs; they never show up in the text; their
``location`` is a receptacle at that spot, else its ``loc N`` name).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from functools import lru_cache
from importlib.resources import files
from pathlib import Path
from typing import Any, TypedDict

from askloop.sim.household.layout import TASK_TYPES
from askloop.sim.household.pddl import SExpr, is_atom_list, parse_problem

VOCAB_PATH = files("askloop.sim.household") / "data" / "alfred_vocab.json"

SCENE_RANGES = (("kitchen", 1, 30), ("livingroom", 201, 230), ("bedroom", 301, 330), ("bathroom", 401, 430))


class Vocab(TypedDict):
    """ALFRED's tables as ``data/alfred_vocab.json`` holds them (PDDL type names, e.g. 'AlarmClock')."""

    source: str
    notes: dict[str, str]
    task_types: list[str]
    goal_templates: dict[str, list[str]]
    object_types: list[str]
    receptacle_types: list[str]
    movable_receptacles: list[str]
    pddl_name: dict[str, str]  # lowercase text name -> PDDL type name
    receptacles_per_scene: dict[str, list[str]]
    objects_per_scene: dict[str, list[str]]
    can_contain: dict[str, list[str]]
    openable: list[str]
    heatable: list[str]
    coolable: list[str]
    cleanable: list[str]
    toggleable: list[str]
    sliceable: list[str]
    heat_appliances: list[str]
    cool_appliances: list[str]
    clean_appliances: list[str]
    lamps: list[str]
    task_scenes: dict[str, list[str]]


@lru_cache(maxsize=1)
def vocab() -> Vocab:
    tables: Vocab = json.loads(VOCAB_PATH.read_text())
    return tables


# --------------------------------------------------------------------------- names


def demangle_ids(ids: Iterable[str]) -> dict[str, str]:
    """Exactly what AlfredDemangler(shuffle=False) names each (lowercase) PDDL id."""
    ids = sorted(set(ids))
    count: dict[str, int] = {}
    kind_of: dict[str, str | None] = {}
    for id_ in ids:
        head, sep, _ = id_.partition("_bar_")
        if not sep:
            kind_of[id_] = None
            continue
        if "basin" in id_:
            head += "basin"
        kind_of[id_] = head
        count[head] = count.get(head, 0) + 1
    left = dict(count)
    names = {}
    for id_ in ids:
        kind = kind_of[id_]
        if kind is None:
            names[id_] = (
                id_.replace("_minus_", "-").replace("_plus_", "+").replace("_dot_", ".").replace("_comma_", ",") + " "
            )
            continue
        names[id_] = f"{_unmangle(kind)} {left[kind]}"
        left[kind] -= 1
    return names


def _unmangle(text: str) -> str:
    return text.replace("_minus_", "-").replace("_plus_", "+").replace("_dot_", ".").replace("_comma_", ",")


def _type_word(pddl_type_name: str) -> str:
    """'mugtype' -> 'mug'"""
    if not pddl_type_name.endswith("type"):
        raise ValueError(f"not an ALFRED type name: {pddl_type_name!r}")
    return pddl_type_name[: -len("type")]


def _split(name: str) -> tuple[str, int]:
    t, _, n = name.rpartition(" ")
    return t, int(n) if n.isdigit() else 0


# --------------------------------------------------------------------------- goal


def _atoms(expr: SExpr) -> list[list[str]]:
    """All atomic formulas (lists of strings) inside a goal expression."""
    out: list[list[str]] = []
    if isinstance(expr, list) and expr:
        if is_atom_list(expr) and expr[0] not in ("and", "or", "not", "exists", "forall"):
            out.append(expr)
        else:
            for sub in expr:
                out.extend(_atoms(sub))
    return out


def parse_goal(goal: SExpr) -> dict[str, str]:
    atoms = _atoms(goal)
    preds = {a[0] for a in atoms}
    otype = {a[1]: _type_word(a[2]) for a in atoms if a[0] == "objecttype" and len(a) == 3}
    rtype = {a[1]: _type_word(a[2]) for a in atoms if a[0] == "receptacletype" and len(a) == 3}
    if "issliced" in preds or "inreceptacleobject" in preds:
        raise ValueError("unsupported ALFWorld goal (sliced objects / movable receptacles)")
    if "istoggled" in preds:
        held = [a[2] for a in atoms if a[0] == "holds" and len(a) == 3]
        lamp_var = [a[1] for a in atoms if a[0] == "istoggled" and len(a) == 2]
        if not held or not lamp_var or held[0] not in otype or lamp_var[0] not in otype:
            raise ValueError("look_at_obj_in_light goal without held object or lamp type")
        return {"type": "look_at_obj_in_light", "object": otype[held[0]], "lamp": otype[lamp_var[0]]}
    placed = [a for a in atoms if a[0] == "inreceptacle" and len(a) == 3]
    if not placed or placed[0][1] not in otype or placed[0][2] not in rtype:
        raise ValueError("goal has no (inReceptacle ?o ?r) with typed ?o and ?r")
    obj, target = otype[placed[0][1]], rtype[placed[0][2]]

    def has_neq(e: SExpr) -> bool:
        if isinstance(e, list):
            if len(e) == 2 and e[0] == "not" and isinstance(e[1], list) and e[1][:1] == ["="]:
                return True
            return any(has_neq(s) for s in e)
        return False

    if has_neq(goal) or len({a[1] for a in placed}) >= 2:
        kind = "pick_two_obj_and_place"
    elif "isclean" in preds:
        kind = "pick_clean_then_place_in_recep"
    elif "ishot" in preds:
        kind = "pick_heat_then_place_in_recep"
    elif "iscool" in preds:
        kind = "pick_cool_then_place_in_recep"
    else:
        kind = "pick_and_place_simple"
    return {"type": kind, "object": obj, "target": target}


def goal_description(grammar: str) -> str | None:
    """The sentence after 'Your task is to: ' in the grammar's "task" rule, without the final '.'."""
    m = re.search(r'"rhs"\s*:\s*"Your task is to: (.*?)\.?"\s*}', grammar or "")
    if not m:
        return None
    try:
        sentence: str = json.loads('"' + m.group(1) + '"')
        return sentence
    except json.JSONDecodeError:
        return m.group(1)


# --------------------------------------------------------------------------- main entry


def _scene(traj_data: dict[str, Any] | None, receptacle_types: set[str]) -> str:
    scene = (traj_data or {}).get("scene") or {}
    if isinstance(scene, dict):
        kind = scene.get("scene_type")
        if isinstance(kind, str) and kind:
            return kind.lower()
        num = scene.get("scene_num")
        fp = scene.get("floor_plan")
        if num is None and isinstance(fp, str) and fp[9:].isdigit():
            num = int(fp[9:])
        if isinstance(num, int):
            for kind, lo, hi in SCENE_RANGES:
                if lo <= num <= hi:
                    return kind
    if receptacle_types & {"fridge", "microwave", "stoveburner", "coffeemachine", "toaster"}:
        return "kitchen"
    if receptacle_types & {"toilet", "bathtubbasin", "towelholder", "handtowelholder", "toiletpaperhanger"}:
        return "bathroom"
    if "bed" in receptacle_types:
        return "bedroom"
    return "livingroom"


def load_alfworld_game(game: dict[str, Any], traj_data: dict[str, Any] | None = None) -> dict[str, Any]:
    """Parse a game.tw-pddl dict (and optionally its traj_data.json) into a layout dict."""
    if not isinstance(game, dict):
        raise ValueError("game must be the JSON object of a game.tw-pddl file")
    if "pddl_problem" not in game:
        raise ValueError("game.tw-pddl has no 'pddl_problem'")
    if traj_data is not None and not isinstance(traj_data, dict):
        raise ValueError("traj_data must be a dict (the JSON of traj_data.json)")
    prob = parse_problem(game["pddl_problem"])
    objects, init = prob["objects"], prob["init"]

    entity_ids = {a for f in init for a in f[1:]}
    undeclared = sorted(a for a in entity_ids if a not in objects)
    if undeclared:
        raise ValueError(f"PDDL problem uses undeclared objects: {', '.join(undeclared[:5])}")
    names = demangle_ids(entity_ids)

    facts: dict[str, list[tuple[str, ...]]] = {}
    for f in init:
        facts.setdefault(f[0], []).append(f[1:])

    def unary(pred: str) -> set[str]:
        return {a[0] for a in facts.get(pred, []) if len(a) == 1}

    rtype = {r: _type_word(t) for r, t in facts.get("receptacletype", [])}
    otype = {o: _type_word(t) for o, t in facts.get("objecttype", [])}
    # every declared receptacle/object that occurs in a fact is an entity of the game, with or
    # without its type fact (a few json_2.1.1 problems miss one: such a receptacle can be
    # visited, opened and emptied, but nothing can be put in it; such an object cannot be put)
    rec_ids = sorted((r for r in entity_ids if objects.get(r) == "receptacle"), key=lambda r: _split(names[r]))
    if not rec_ids:
        raise ValueError("PDDL problem has no receptacles")
    obj_ids = [o for o in entity_ids if objects.get(o) == "object"]
    untyped = {x for x in rec_ids if x not in rtype} | {x for x in obj_ids if x not in otype}
    for x in untyped:
        (rtype if objects[x] == "receptacle" else otype)[x] = _split(names[x])[0]
    openable, opened = unary("openable"), unary("opened")
    toggleable, is_on = unary("toggleable"), unary("ison")
    rec_loc: dict[str, str] = {}
    for r, loc in facts.get("receptacleatlocation", []):
        rec_loc.setdefault(r, loc)
    missing = [names[r] for r in rec_ids if r not in rec_loc]
    if missing:
        raise ValueError(f"receptacles without receptacleAtLocation: {', '.join(missing)}")
    obj_loc = dict((o, loc) for o, loc in facts.get("objectatlocation", []))
    inside: dict[str, list[str]] = {}
    for o, r in facts.get("inreceptacle", []):
        if objects.get(r) != "receptacle" or objects.get(o) != "object":
            raise ValueError(f"inReceptacle {o} {r}: not an object in a receptacle")
        inside.setdefault(o, []).append(r)
    inner: dict[str, list[str]] = {}
    for o, outer in facts.get("inreceptacleobject", []):
        inner.setdefault(outer, []).append(o)
    agent_locs = [loc for _, loc in facts.get("atlocation", [])]
    if len(agent_locs) != 1:
        raise ValueError("PDDL problem must place exactly one agent (atLocation)")

    v = vocab()
    pddl_name = v["pddl_name"]

    def default_flag(kind: str, kinds: list[str]) -> bool:
        return pddl_name.get(kind, kind) in kinds

    # receptacles
    by_loc: dict[str, list[str]] = {}
    for r in rec_ids:
        by_loc.setdefault(rec_loc[r], []).append(r)
    receptacles = []
    for r in rec_ids:
        entry: dict[str, Any] = {"name": names[r]}
        if r in openable:
            entry["openable"] = True
            entry["open"] = r in opened
        elif r in opened:
            entry["open"] = True
        if len(by_loc[rec_loc[r]]) > 1:
            entry["location"] = names[rec_loc[r]].strip()
        if r in untyped:
            entry["untyped"] = True
        elif rtype[r] != _split(names[r])[0]:
            # the name comes from the id, the behaviour from the type: json_2.1.1 has
            # Bathtub|...|SinkBasin ids typed SinkBasinType, printed "bathtubbasin 1"
            entry["type"] = rtype[r]
        receptacles.append(entry)

    # objects and toggles
    objs, toggles, floor = [], [], []
    for o in sorted(obj_ids, key=lambda o: _split(names[o])):
        kind = otype[o]
        where = inside.get(o, [])  # in the order of the problem's facts
        if not where:
            if o in obj_loc:
                at = by_loc.get(obj_loc[o])
                floor.append({"name": names[o], "location": names[at[0]] if at else names[obj_loc[o]].strip()})
            continue
        entry = {"name": names[o], "in": names[where[0]]}
        if len(where) > 1:
            entry["also_in"] = [names[r] for r in where[1:]]
        if o in untyped:
            entry["untyped"] = True
        elif kind != _split(names[o])[0]:
            entry["type"] = kind
        for key, pred in (("hot", "ishot"), ("cool", "iscool"), ("clean", "isclean"), ("sliced", "issliced")):
            if o in unary(pred):  # ALFRED marks e.g. what starts in the fridge as cool
                entry[key] = True
        if inner.get(o):
            entry["contains"] = [names[x] for x in sorted(inner[o])]
        if o in toggleable:
            if o in is_on:
                entry["on"] = True
            if o in unary("istoggled"):
                entry["toggled"] = True
            toggles.append(entry)
            continue
        if o not in unary("pickupable"):
            entry["pickupable"] = False
        for key, pred, kinds in (
            ("cleanable", "cleanable", v["cleanable"]),
            ("heatable", "heatable", v["heatable"]),
            ("coolable", "coolable", v["coolable"]),
            ("sliceable", "sliceable", v["sliceable"]),
            ("receptacle_object", "isreceptacleobject", v["movable_receptacles"]),
        ):
            actual = o in unary(pred)
            if actual != default_flag(kind, kinds):
                entry[key] = actual
        objs.append(entry)

    # task
    task = parse_goal(prob["goal"])
    if traj_data is not None and "task_type" in traj_data:
        tt = traj_data["task_type"]
        if tt not in TASK_TYPES:
            raise ValueError(f"unsupported task_type {tt!r} in traj_data.json")
        if tt != task["type"]:
            raise ValueError(f"traj_data task_type {tt!r} disagrees with the PDDL goal ({task['type']})")
    desc = goal_description(game.get("grammar", ""))

    layout: dict[str, Any] = {
        "scene": _scene(traj_data, {rtype[r] for r in rec_ids}),
        "receptacles": receptacles,
        "objects": objs,
        "toggles": toggles,
        "task": task,
    }
    if desc is not None:
        layout["task_text"] = desc
    # what json_2.1.1 grammars print on arrival ("You arrive at loc 3."): the demangled location
    layout["location_names"] = {names[r]: names[rec_loc[r]].strip() for r in rec_ids}
    start = by_loc.get(agent_locs[0])
    if start:
        layout["start"] = names[start[0]]

    # canContain, when it is not ALFRED's table restricted to the scene's object types
    present = sorted({pddl_name.get(otype[o], otype[o]) for o in obj_ids if o not in toggleable and inside.get(o)})
    actual_cc: dict[str, set[str]] = {}
    for rt, ot in facts.get("cancontain", []):
        actual_cc.setdefault(_type_word(rt), set()).add(_type_word(ot))
    rec_kinds = sorted({rtype[r] for r in rec_ids})
    default_cc = {}
    for rk in rec_kinds:
        allowed = {x.lower() for x in present if x in v["can_contain"].get(pddl_name.get(rk, rk), [])}
        if allowed:
            default_cc[rk] = allowed
    actual_cc_here = {k: s for k, s in actual_cc.items() if k in rec_kinds and s}
    if actual_cc_here != default_cc:
        layout["can_contain"] = {k: sorted(actual_cc_here.get(k, set())) for k in rec_kinds}
    if floor:
        layout["floor_objects"] = floor
    return layout


def load_alfworld_dir(directory: str | Path) -> dict[str, Any]:
    """Read <directory>/game.tw-pddl and, if present, traj_data.json."""
    directory = Path(directory)
    try:
        game = json.loads((directory / "game.tw-pddl").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"cannot read {directory / 'game.tw-pddl'}: {e}") from None
    traj = None
    tp = directory / "traj_data.json"
    if tp.exists():
        try:
            traj = json.loads(tp.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"cannot read {tp}: {e}") from None
    return load_alfworld_game(game, traj)
