"""sim/household/alfworld_import.py: ALFWorld game files -> askloop layouts (askloop's own venv).

Games are written by tests/alfworld_ref/make_game.py; names are checked against what the real
alfworld==0.4.2 demangler printed (tests/alfworld_ref/fixtures/demangler.json, captured by
tests/alfworld_ref/capture_fixtures.py).
"""

from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path

import pytest

from askloop.sim.household.alfworld_import import demangle_ids, load_alfworld_dir, load_alfworld_game
from askloop.sim.household.pddl import parse_problem
from tests.alfworld_ref.capture_fixtures import CASES, scramble
from tests.alfworld_ref.layouts import TASK_TYPES, random_layout
from tests.alfworld_ref.make_game import EXAMPLE, build, default_description, write_game

FIXTURES = Path(__file__).parent / "alfworld_ref" / "fixtures"


def _type(name: str) -> str:
    return name.rsplit(" ", 1)[0]


def _key(name: str):
    t, n = name.rsplit(" ", 1)
    return t, int(n)


def normalize(layout: dict) -> dict:
    """A layout in the importer's canonical form (sorted, defaults dropped, location keys as groups)."""
    groups: dict[str, list[str]] = {}
    for r in layout["receptacles"]:
        groups.setdefault(r.get("location", r["name"]), []).append(r["name"])
    group_of = {n: tuple(sorted(g)) for g in groups.values() for n in g}

    def rec(r):
        out = {"name": r["name"]}
        if r.get("openable"):
            out["openable"] = True
            out["open"] = bool(r.get("open", False))
        if len(group_of[r["name"]]) > 1:
            out["location"] = group_of[r["name"]]
        return out

    def ent(o):
        out = {k: v for k, v in o.items() if k not in ("location",)}
        if not out.get("on", False):
            out.pop("on", None)
        return out

    floor = []
    for f in layout.get("floor_objects", []):
        loc = f["location"]
        where = group_of.get(loc) or (tuple(sorted(groups[loc])) if loc in groups else None)
        floor.append({"name": f["name"], "location": where})
    out = {
        "scene": layout.get("scene"),
        "receptacles": sorted((rec(r) for r in layout["receptacles"]), key=lambda r: _key(r["name"])),
        "objects": sorted((ent(o) for o in layout.get("objects", [])), key=lambda o: _key(o["name"])),
        "toggles": sorted((ent(o) for o in layout.get("toggles", [])), key=lambda o: _key(o["name"])),
        "task": {k: v for k, v in layout["task"].items() if k != "description"},
        "task_text": layout.get("task_text") or default_description(layout["task"]),
        "start": group_of[layout["start"]] if layout.get("start") else None,
        "floor_objects": sorted(floor, key=lambda f: _key(f["name"])),
        "can_contain": layout.get("can_contain"),
    }
    return out


def normalize_loaded(loaded: dict) -> dict:
    """The importer's output in the same canonical form (its location keys are 'loc N')."""
    groups: dict[str, list[str]] = {}
    for r in loaded["receptacles"]:
        if "location" in r:
            groups.setdefault(r["location"], []).append(r["name"])
    fake = copy.deepcopy(loaded)
    fake.setdefault("floor_objects", [])
    for f in fake["floor_objects"]:
        if f["location"] not in groups and f["location"] not in {r["name"] for r in loaded["receptacles"]}:
            f["location"] = "__nowhere__" + f["location"]
    out = normalize(fake)
    for f, orig in zip(out["floor_objects"], sorted(fake["floor_objects"], key=lambda f: _key(f["name"])), strict=True):
        if orig["location"].startswith("__nowhere__"):
            f["location"] = None
    return out


def roundtrip(layout: dict) -> tuple[dict, dict]:
    game, traj = build(layout)
    return normalize(layout), normalize_loaded(load_alfworld_game(game, traj))


LAYOUTS = {"example": EXAMPLE, **CASES}
for _i, _tt in enumerate(TASK_TYPES):
    for _seed in range(4):
        LAYOUTS[f"random_{_tt}_{_seed}"] = random_layout(1000 + 10 * _i + _seed, _tt)


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_load_gives_back_the_layout(name):
    expected, got = roundtrip(LAYOUTS[name])
    assert got == expected


def test_example_layout_literally():
    game, traj = build(EXAMPLE)
    loaded = load_alfworld_game(game, traj)
    assert loaded["task"] == {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"}
    assert loaded["task_text"] == "put a mug in sidetable"
    assert loaded["scene"] == "kitchen"
    assert {"name": "drawer 2", "openable": True, "open": True} in loaded["receptacles"]
    assert {"name": "diningtable 1"} in loaded["receptacles"]
    assert {"name": "mug 2", "in": "countertop 1"} in loaded["objects"]
    assert loaded["toggles"] == []
    assert "start" not in loaded and "can_contain" not in loaded


@pytest.mark.parametrize("task_type", TASK_TYPES)
def test_every_task_type_is_recognised_from_the_goal_alone(task_type):
    layout = random_layout(7, task_type)
    game, _ = build(layout)
    loaded = load_alfworld_game(game)  # no traj_data
    assert loaded["task"] == layout["task"]


def test_load_from_directory(tmp_path):
    layout = random_layout(3, "pick_heat_then_place_in_recep")
    write_game(layout, tmp_path)
    assert normalize_loaded(load_alfworld_dir(tmp_path)) == normalize(layout)


def _demangler_cases():
    return json.loads((FIXTURES / "demangler.json").read_text())


@pytest.mark.parametrize("case", _demangler_cases(), ids=lambda c: c["case"])
def test_names_are_the_real_demanglers(case):
    game, traj = build(case["layout"])
    problem = scramble(game["pddl_problem"], 7) if case["scrambled"] else game["pddl_problem"]
    assert hashlib.sha256(problem.encode()).hexdigest() == case["problem_sha256"], (
        "make_game output changed: rerun tests/alfworld_ref/capture_fixtures.py with the alfworld venv"
    )
    prob = parse_problem(problem)
    ids = {a for fact in prob["init"] for a in fact[1:]}
    ours = {k: v for k, v in demangle_ids(ids).items() if "_bar_" in k and not k.startswith("loc_bar_")}
    assert ours == case["names"]
    loaded = load_alfworld_game({**game, "pddl_problem": problem}, traj)
    real = set(case["names"].values())
    names = {r["name"] for r in loaded["receptacles"]} | {o["name"] for o in loaded["objects"] + loaded["toggles"]}
    assert names <= real
    # the banner lists every receptacle, in the engine's order
    listed = (
        case["initial_obs"].split("you see ", 1)[1].split(".\n\n", 1)[0]
        if "middle of a room" in case["initial_obs"]
        else None
    )
    if listed:
        assert sorted(listed.replace(", and ", ", ").replace("a ", "").split(", ")) == sorted(
            r["name"] for r in loaded["receptacles"]
        )
    if not case["scrambled"]:
        assert normalize_loaded(loaded) == normalize(case["layout"])


def test_demangler_numbers_from_the_first_sorted_id_down():
    ids = [
        "mug_bar__plus_01_dot_00",
        "mug_bar__minus_01_dot_00",
        "mug_bar_00_dot_00",
        "sink_bar__plus_01_dot_00_bar_sinkbasin",
        "sink_bar__plus_02_dot_00",
        "agent1",
        "mugtype",
    ]
    names = demangle_ids(ids)
    assert names["mug_bar_00_dot_00"] == "mug 3"
    assert names["mug_bar__minus_01_dot_00"] == "mug 2"
    assert names["mug_bar__plus_01_dot_00"] == "mug 1"
    assert names["sink_bar__plus_01_dot_00_bar_sinkbasin"] == "sinkbasin 1"
    assert names["sink_bar__plus_02_dot_00"] == "sink 1"
    assert names["agent1"] == "agent1 "


def test_ids_without_a_fact_do_not_count():
    layout = copy.deepcopy(EXAMPLE)
    layout["generic_objects"] = True  # "Mug - object" etc., in no fact
    game, traj = build(layout)
    assert "        Mug - object" in game["pddl_problem"]
    assert normalize_loaded(load_alfworld_game(game, traj)) == normalize(EXAMPLE)


def test_can_contain_different_from_alfred_is_kept():
    layout = copy.deepcopy(EXAMPLE)
    layout["can_contain"] = {"sidetable": ["mug"], "countertop": ["knife", "mug"]}
    game, traj = build(layout)
    loaded = load_alfworld_game(game, traj)
    assert loaded["can_contain"]["sidetable"] == ["mug"]
    assert loaded["can_contain"]["drawer"] == []


def test_non_default_object_flags_are_kept():
    layout = copy.deepcopy(EXAMPLE)
    layout["objects"][0] = {"name": "mug 1", "in": "diningtable 1", "heatable": False, "pickupable": False}
    game, traj = build(layout)
    loaded = load_alfworld_game(game, traj)
    assert {"name": "mug 1", "in": "diningtable 1", "pickupable": False, "heatable": False} in loaded["objects"]


def test_numeric_facts_in_init_are_accepted_and_ignored():
    layout = random_layout(3, "pick_heat_then_place_in_recep")
    game, traj = build({**layout, "numeric_facts": True})
    assert "(= (distance loc_bar_" in game["pddl_problem"] and "(= (totalCost) 0)" in game["pddl_problem"]
    assert load_alfworld_game(game, traj) == load_alfworld_game(*build(layout))
    for bad in ("(= (distance a b) far)", "(= (totalCost (f x)) 0)", "(= (totalCost) 0 1)"):
        problem = game["pddl_problem"].replace("(= (totalCost) 0)", bad)
        with pytest.raises(ValueError, match="unsupported :init fact"):
            load_alfworld_game({**game, "pddl_problem": problem})


BAD = [
    ("not a dict", "game must be"),
    ({}, "no 'pddl_problem'"),
    ({"pddl_problem": 3}, "must be a string"),
    ({"pddl_problem": ""}, "empty"),
    ({"pddl_problem": "(define (problem p) (:objects a - agent)"}, "unbalanced"),
    ({"pddl_problem": "(define (problem p)) )"}, "text after"),
    ({"pddl_problem": ") (define (problem p))"}, "unexpected"),
    ({"pddl_problem": "(problem p)"}, "start with (define"),
    ({"pddl_problem": "(define (problem p) (:objects a - agent) (:goal (and)))"}, "no :init"),
    (
        {"pddl_problem": "(define (problem p) (:objects a - (either agent object)) (:init) (:goal (and)))"},
        "bad typed list",
    ),
    (
        {"pddl_problem": "(define (problem p) (:objects a - agent) (:init (atLocation a l)) (:goal (and)))"},
        "undeclared",
    ),
    (
        {
            "pddl_problem": "(define (problem p) (:objects a - agent l - location) (:init (atLocation a l)) (:goal (and)))"
        },
        "no receptacles",
    ),
]


@pytest.mark.parametrize("game,message", BAD, ids=[m for _, m in BAD])
def test_malformed_input_raises_value_error(game, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace("'", "'")):
        load_alfworld_game(game)


def test_bad_goal_and_traj_data_raise():
    game, traj = build(EXAMPLE)
    with pytest.raises(ValueError, match="disagrees"):
        load_alfworld_game(game, {**traj, "task_type": "pick_two_obj_and_place"})
    with pytest.raises(ValueError, match="unsupported task_type"):
        load_alfworld_game(game, {**traj, "task_type": "pick_and_place_with_movable_recep"})
    sliced = game["pddl_problem"].replace("(inReceptacle ?o ?r)", "(inReceptacle ?o ?r) (isSliced ?o)", 1)
    with pytest.raises(ValueError, match="sliced"):
        load_alfworld_game({**game, "pddl_problem": sliced})
    with pytest.raises(ValueError, match="traj_data must be"):
        load_alfworld_game(game, ["x"])


def test_missing_directory_raises_value_error(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        load_alfworld_dir(tmp_path)
