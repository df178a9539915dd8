"""Regenerate sim/household/data/alfred_vocab.json from the installed alfworld==0.4.2.

Run with the alfworld venv's python:
    .cache/alfworld-venv/bin/python tests/alfworld_ref/build_vocab.py

Reads alfworld.gen.constants (ALFRED's object/receptacle vocabularies),
alfworld.gen.goal_library (goal templates) and the per-floor-plan object lists in
alfworld/gen/layouts/FloorPlan*-objects.json (to know which receptacles occur in which
scene kind). Writes plain JSON data only.
"""

import json
from pathlib import Path

import alfworld.gen.constants as C
import alfworld.gen.goal_library as G
import alfworld.info
from make_game import TASK_TYPES  # run as a script from this directory

REPO = Path(__file__).resolve().parents[2]
OUT = REPO / "sim" / "household" / "data" / "alfred_vocab.json"

SCENE_KINDS = {
    "kitchen": range(1, 31),
    "livingroom": range(201, 231),
    "bedroom": range(301, 331),
    "bathroom": range(401, 431),
}


def main():
    layouts = Path(C.__file__).parent / "layouts"
    receptacle_types = sorted(set(C.VAL_RECEPTACLE_OBJECTS) | {"SinkBasin", "BathtubBasin"})
    per_scene = {}
    objects_per_scene = {}
    for kind, rng in SCENE_KINDS.items():
        recs, objs = set(), set()
        for n in rng:
            f = layouts / f"FloorPlan{n}-objects.json"
            if not f.exists():
                continue
            names = set(json.loads(f.read_text()))
            recs |= names & set(receptacle_types) - set(C.MOVABLE_RECEPTACLES)
            objs |= names - set(receptacle_types) | (names & set(C.MOVABLE_RECEPTACLES))
        per_scene[kind] = sorted(recs)
        objects_per_scene[kind] = sorted(objs)

    def low(xs):
        return sorted({x.lower() for x in xs})

    static_receptacles = sorted(set(receptacle_types) - set(C.MOVABLE_RECEPTACLES))

    def unsliced(s):
        return sorted(x for x in s if not x.endswith("Sliced"))

    vocab = {
        "source": (
            "Derived from ALFRED (askforalfred.com, MIT license) as shipped in ALFWorld "
            f"alfworld=={alfworld.info.__version__} (github.com/alfworld/alfworld, MIT license): "
            "alfworld/gen/constants.py (OBJECTS, RECEPTACLES, VAL_RECEPTACLE_OBJECTS, "
            "VAL_ACTION_OBJECTS, OPENABLE_CLASS_LIST, MOVABLE_RECEPTACLES), "
            "alfworld/gen/goal_library.py (task templates), alfworld/gen/layouts/FloorPlan*-objects.json "
            "(which receptacles occur in which scene kind). Regenerate with "
            "tests/alfworld_ref/build_vocab.py."
        ),
        "notes": {
            "names": "Text names are the PDDL type names lowercased (AlfredDemangler keeps the case of the "
            "PDDL id; the grammar prints the lowercased name). SinkBasin ids look like "
            "Sink|x|y|z|SinkBasin, BathtubBasin ids like Bathtub|x|y|z|BathtubBasin.",
            "pddl_types": "In the PDDL problem a receptacle has (receptacleType R <Name>Type) and an object "
            "(objectType O <Name>Type), e.g. DrawerType, MugType, SinkBasinType.",
            "appliances": "heat needs receptacleType MicrowaveType, cool FridgeType, clean SinkBasinType "
            "(alfred.pddl of 0.4.2; the json_2.1.1 game files' domain also allows SinkType).",
            "can_contain": "receptacle type -> object types it may hold (ALFRED VAL_RECEPTACLE_OBJECTS, "
            "sliced variants dropped). In ALFWorld's problems canContain is listed only "
            "for the object types present in the scene.",
        },
        "task_types": list(TASK_TYPES),
        "goal_templates": {t: G.gdict[t]["templates"] for t in TASK_TYPES},
        "object_types": unsliced(set(C.OBJECTS) - set(static_receptacles) - {"Sink", "Bathtub"}),
        "receptacle_types": static_receptacles,
        "movable_receptacles": sorted(C.MOVABLE_RECEPTACLES),
        "pddl_name": {x.lower(): x for x in sorted(set(C.OBJECTS) | set(receptacle_types))},
        "receptacles_per_scene": per_scene,
        "objects_per_scene": {k: unsliced(v) for k, v in objects_per_scene.items()},
        "can_contain": {r: unsliced(C.VAL_RECEPTACLE_OBJECTS[r]) for r in sorted(C.VAL_RECEPTACLE_OBJECTS)},
        "openable": sorted(C.OPENABLE_CLASS_LIST),
        "heatable": unsliced(C.VAL_ACTION_OBJECTS["Heatable"]),
        "coolable": unsliced(C.VAL_ACTION_OBJECTS["Coolable"]),
        "cleanable": unsliced(C.VAL_ACTION_OBJECTS["Cleanable"]),
        "toggleable": unsliced(C.VAL_ACTION_OBJECTS["Toggleable"]),
        "sliceable": unsliced(C.VAL_ACTION_OBJECTS["Sliceable"]),
        "heat_appliances": ["Microwave"],
        "cool_appliances": ["Fridge"],
        "clean_appliances": ["SinkBasin"],
        "lamps": ["DeskLamp", "FloorLamp"],
        "task_scenes": {t: sorted(s.lower() for s in C.GOALS_VALID[t]) for t in TASK_TYPES},
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(vocab, indent=1, sort_keys=False) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
