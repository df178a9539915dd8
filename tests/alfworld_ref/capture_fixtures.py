"""Capture small fixtures from the real alfworld==0.4.2 engine.

    .cache/alfworld-venv/bin/python tests/alfworld_ref/capture_fixtures.py

fixtures/demangler.json   layouts (the PDDL problem is make_game.build(layout), optionally
                          scramble()d; its sha256 is kept to notice a changed generator) and
                          the names AlfredDemangler(shuffle=False) gives the ids
fixtures/transcripts.json one game per task type: layout, winning plan + random walk, and
                          the engine's observation / admissible commands / won after each step
"""

import hashlib
import json
import random
import re
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
try:
    from .client import Reference
    from .layouts import TASK_TYPES, random_layout, solve
    from .make_game import EXAMPLE, build, mangle, write_game
except ImportError:  # run as a script
    sys.path.insert(0, str(HERE))
    from client import Reference
    from layouts import TASK_TYPES, random_layout, solve
    from make_game import EXAMPLE, build, mangle, write_game

FIX = HERE / "fixtures"

CASES = {
    "example": EXAMPLE,
    "many_instances": {
        "scene": "bathroom",
        "seed": 11,
        "generic_objects": True,
        "receptacles": [{"name": f"cabinet {i}", "openable": True, "open": i % 3 == 0} for i in range(1, 13)]
        + [
            {"name": "countertop 1"},
            {"name": "sinkbasin 1"},
            {"name": "sinkbasin 2"},
            {"name": "desk 1"},
            {"name": "bathtubbasin 1"},
            {"name": "sidetable 1"},
        ],
        "objects": [
            {"name": "pen 1", "in": "desk 1"},
            {"name": "pencil 1", "in": "desk 1"},
            {"name": "pen 2", "in": "desk 1"},
            {"name": "soapbar 1", "in": "countertop 1"},
            {"name": "soapbottle 1", "in": "countertop 1"},
        ]
        + [{"name": f"plate {i}", "in": "countertop 1"} for i in range(1, 12)],
        "toggles": [{"name": "desklamp 1", "in": "desk 1"}, {"name": "floorlamp 1", "in": "cabinet 3"}],
        "floor_objects": [{"name": "sink 1", "location": "sinkbasin 1"}, {"name": "window 1", "location": "nowhere"}],
        "task": {"type": "look_at_obj_in_light", "object": "pen", "lamp": "floorlamp"},
    },
    "shared_locations": {
        "scene": "kitchen",
        "seed": 9,
        "start": "countertop 1",
        "receptacles": [
            {"name": "countertop 1"},
            {"name": "countertop 2"},
            {"name": "fridge 1", "openable": True},
            {"name": "sinkbasin 1"},
            {"name": "cabinet 1", "openable": True, "location": "K"},
            {"name": "cabinet 2", "openable": True, "location": "K"},
        ],
        "objects": [
            {"name": "apple 1", "in": "countertop 1"},
            {"name": "apple 2", "in": "countertop 2"},
            {"name": "plate 1", "in": "cabinet 1"},
            {"name": "egg 1", "in": "fridge 1", "also_in": ["countertop 2"]},
        ],
        "floor_objects": [{"name": "chair 1", "location": "countertop 1"}, {"name": "window 1", "location": "K"}],
        "task": {"type": "pick_two_obj_and_place", "object": "apple", "target": "countertop"},
    },
    "states_and_contents": {
        "scene": "kitchen",
        "seed": 13,
        "receptacles": [
            {"name": "countertop 1"},
            {"name": "fridge 1", "openable": True, "open": True},
            {"name": "sidetable 1"},
            {"name": "cabinet 1", "openable": True, "untyped": True},
            {"name": "microwave 1", "openable": True},
        ],
        "objects": [
            {"name": "mug 1", "in": "countertop 1", "contains": ["fork 1"]},
            {"name": "fork 1", "in": "countertop 1"},
            {"name": "apple 1", "in": "fridge 1", "cool": True},
            {"name": "apple 2", "in": "cabinet 1", "untyped": True},
            {"name": "egg 1", "in": "sidetable 1", "hot": True, "clean": True},
        ],
        "toggles": [{"name": "desklamp 1", "in": "sidetable 1", "toggled": True}],
        "task": {"type": "pick_cool_then_place_in_recep", "object": "apple", "target": "sidetable"},
    },
}


def scramble(problem: str, seed: int) -> str:
    """Give every instance a fresh random id (ALFWorld's ids are not in any particular order)."""
    rng = random.Random(seed)
    ids = sorted(set(re.findall(r"\b[A-Za-z]+_bar_[A-Za-z0-9_]+", problem)))
    new = {}
    for old in ids:
        if old.startswith("loc_bar_"):
            continue
        kind, _, _ = old.partition("_bar_")
        xyz = "|".join(("+" if rng.random() < 0.5 else "-") + f"{rng.uniform(0, 3):05.2f}" for _ in range(3))
        suffix = (
            "|SinkBasin"
            if old.endswith("_bar_SinkBasin")
            else "|BathtubBasin"
            if old.endswith("_bar_BathtubBasin")
            else ""
        )
        new[old] = mangle(f"{kind}|{xyz}{suffix}")
    return re.sub(r"\b[A-Za-z]+_bar_[A-Za-z0-9_]+", lambda m: new.get(m.group(0), m.group(0)), problem)


def task_line(grammar: str) -> str:
    m = re.search(r'"rhs": "(Your task is to: [^"]*)"', grammar)
    return m.group(1)


def main():
    FIX.mkdir(exist_ok=True)
    demangler = []
    transcripts = []
    with Reference() as ref, tempfile.TemporaryDirectory() as tmp:
        cases = dict(CASES)
        for i, tt in enumerate(TASK_TYPES):
            cases[f"random_{tt}"] = random_layout(100 + i, tt)
        for name, layout in cases.items():
            game, traj = build(layout)
            for variant in ("", "_scrambled"):
                g = dict(game)
                if variant:
                    g["pddl_problem"] = scramble(game["pddl_problem"], 7)
                path = Path(tmp) / (name + variant) / "game.tw-pddl"
                path.parent.mkdir(parents=True)
                path.write_text(json.dumps(g))
                (path.parent / "traj_data.json").write_text(json.dumps(traj))
                answer = ref.play(path, [], names=True)
                names = {k: v for k, v in answer["names"].items() if "_bar_" in k and not k.startswith("loc_bar_")}
                demangler.append(
                    {
                        "case": name + variant,
                        "layout": layout,
                        "scrambled": bool(variant),
                        "problem_sha256": hashlib.sha256(g["pddl_problem"].encode()).hexdigest(),
                        "names": names,
                        "initial_obs": answer["initial"]["obs"],
                    }
                )
        for i, tt in enumerate(TASK_TYPES):
            layout = random_layout(200 + i, tt)
            path = write_game(layout, Path(tmp) / f"t{i}")
            plan = solve(layout)
            answer = ref.walk(path, seed=i, steps=8, prefix=plan, bias=0.5)
            transcripts.append(
                {"task_type": tt, "layout": layout, "initial": answer["initial"], "steps": answer["steps"]}
            )
    (FIX / "demangler.json").write_text(json.dumps(demangler, indent=None) + "\n")
    (FIX / "transcripts.json").write_text(json.dumps(transcripts, indent=None) + "\n")
    for f in ("demangler.json", "transcripts.json"):
        print(f, (FIX / f).stat().st_size, "bytes")


if __name__ == "__main__":
    main()
