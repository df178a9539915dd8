"""ALFWorld's household vocabulary: the four room kinds, what is in them, and what can hold what.

The names and pairings follow ALFRED/ALFWorld (MIT license); counts per room follow the ranges
seen in ALFWorld's rooms. ``Scene.receptacles`` maps a receptacle type to
``(fewest, most, openable)``; ``Scene.objects`` maps an object type to the receptacle types
that may hold it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Scene:
    kind: str
    receptacles: dict[str, tuple[int, int, bool]]
    objects: dict[str, tuple[str, ...]]
    lamps: dict[str, tuple[str, ...]]


def _holders(spec: str) -> tuple[str, ...]:
    return tuple(spec.split())


KITCHEN = Scene(
    kind="kitchen",
    receptacles={
        "cabinet": (3, 12, True), "coffeemachine": (1, 1, False), "countertop": (1, 3, False),
        "diningtable": (1, 2, False), "drawer": (1, 6, True), "fridge": (1, 1, True),
        "garbagecan": (1, 1, False), "microwave": (1, 1, True), "shelf": (0, 3, False),
        "sinkbasin": (1, 1, False), "stoveburner": (2, 4, False), "toaster": (1, 1, False),
    },
    objects={
        "apple": _holders("countertop diningtable fridge sinkbasin microwave garbagecan"),
        "bowl": _holders("cabinet countertop diningtable fridge microwave sinkbasin shelf"),
        "bread": _holders("countertop diningtable fridge cabinet microwave garbagecan"),
        "butterknife": _holders("countertop diningtable drawer sinkbasin"),
        "cup": _holders("cabinet countertop diningtable fridge microwave sinkbasin shelf"),
        "dishsponge": _holders("cabinet countertop diningtable drawer sinkbasin garbagecan"),
        "egg": _holders("countertop diningtable fridge sinkbasin microwave garbagecan"),
        "fork": _holders("countertop diningtable drawer sinkbasin"),
        "kettle": _holders("cabinet countertop diningtable stoveburner sinkbasin"),
        "knife": _holders("countertop diningtable drawer sinkbasin"),
        "ladle": _holders("countertop diningtable drawer sinkbasin"),
        "lettuce": _holders("countertop diningtable fridge sinkbasin garbagecan"),
        "mug": _holders("cabinet countertop diningtable fridge microwave sinkbasin coffeemachine shelf"),
        "pan": _holders("cabinet countertop diningtable stoveburner fridge sinkbasin"),
        "peppershaker": _holders("cabinet countertop diningtable drawer shelf"),
        "plate": _holders("cabinet countertop diningtable fridge microwave sinkbasin shelf"),
        "pot": _holders("cabinet countertop diningtable stoveburner fridge sinkbasin"),
        "potato": _holders("countertop diningtable fridge sinkbasin microwave garbagecan"),
        "saltshaker": _holders("cabinet countertop diningtable drawer shelf"),
        "soapbottle": _holders("cabinet countertop diningtable garbagecan shelf"),
        "spatula": _holders("countertop diningtable drawer sinkbasin"),
        "spoon": _holders("countertop diningtable drawer sinkbasin"),
        "tomato": _holders("countertop diningtable fridge sinkbasin microwave garbagecan"),
        "winebottle": _holders("cabinet countertop diningtable fridge garbagecan shelf"),
    },
    lamps={},
)

BATHROOM = Scene(
    kind="bathroom",
    receptacles={
        "bathtubbasin": (1, 1, False), "cabinet": (0, 4, True), "countertop": (1, 1, False),
        "drawer": (0, 4, True), "dresser": (0, 1, False), "garbagecan": (1, 1, False),
        "handtowelholder": (0, 2, False), "shelf": (0, 2, False), "sinkbasin": (1, 2, False),
        "toilet": (1, 1, False), "toiletpaperhanger": (1, 1, False), "towelholder": (1, 1, False),
    },
    objects={
        "candle": _holders("cabinet countertop drawer dresser shelf toilet bathtubbasin"),
        "cloth": _holders("bathtubbasin cabinet countertop drawer dresser sinkbasin toilet garbagecan"),
        "handtowel": _holders("handtowelholder countertop"),
        "soapbar": _holders("bathtubbasin cabinet countertop drawer dresser sinkbasin toilet garbagecan"),
        "soapbottle": _holders("bathtubbasin cabinet countertop drawer dresser shelf toilet garbagecan"),
        "spraybottle": _holders("cabinet countertop drawer dresser shelf toilet garbagecan"),
        "tissuebox": _holders("cabinet countertop dresser shelf toilet"),
        "toiletpaper": _holders("cabinet countertop drawer dresser shelf toilet toiletpaperhanger garbagecan"),
        "towel": _holders("towelholder bathtubbasin"),
    },
    lamps={},
)

BEDROOM = Scene(
    kind="bedroom",
    receptacles={
        "armchair": (0, 1, False), "bed": (1, 1, False), "desk": (0, 2, False),
        "diningtable": (0, 1, False), "drawer": (1, 6, True), "dresser": (0, 1, False),
        "garbagecan": (1, 1, False), "shelf": (0, 6, False), "sidetable": (1, 2, False),
    },
    objects={
        "alarmclock": _holders("desk dresser shelf sidetable diningtable"),
        "book": _holders("bed desk drawer dresser shelf sidetable diningtable"),
        "bowl": _holders("desk dresser shelf sidetable diningtable"),
        "cd": _holders("desk drawer dresser shelf sidetable diningtable garbagecan"),
        "cellphone": _holders("bed desk drawer dresser shelf sidetable diningtable armchair"),
        "creditcard": _holders("desk drawer dresser shelf sidetable diningtable armchair"),
        "keychain": _holders("desk drawer dresser shelf sidetable diningtable"),
        "laptop": _holders("bed desk dresser sidetable diningtable armchair"),
        "mug": _holders("desk dresser shelf sidetable diningtable"),
        "pen": _holders("desk drawer dresser shelf sidetable diningtable"),
        "pencil": _holders("desk drawer dresser shelf sidetable diningtable"),
        "pillow": _holders("bed armchair"),
    },
    lamps={"desklamp": _holders("desk sidetable dresser")},
)

LIVINGROOM = Scene(
    kind="livingroom",
    receptacles={
        "armchair": (0, 2, False), "cabinet": (0, 4, True), "coffeetable": (1, 1, False),
        "diningtable": (0, 1, False), "drawer": (0, 4, True), "dresser": (0, 1, False),
        "garbagecan": (1, 1, False), "shelf": (0, 4, False), "sidetable": (1, 2, False),
        "sofa": (1, 1, False), "tvstand": (0, 1, False),
    },
    objects={
        "box": _holders("armchair coffeetable diningtable dresser shelf sidetable sofa tvstand cabinet"),
        "creditcard": _holders("armchair coffeetable diningtable drawer dresser shelf sidetable sofa"),
        "keychain": _holders("armchair coffeetable diningtable drawer dresser shelf sidetable sofa"),
        "laptop": _holders("armchair coffeetable diningtable dresser sidetable sofa"),
        "newspaper": _holders("armchair coffeetable diningtable dresser shelf sidetable sofa"),
        "pillow": _holders("armchair sofa"),
        "remotecontrol": _holders("armchair coffeetable diningtable dresser shelf sidetable sofa tvstand"),
        "statue": _holders("coffeetable diningtable dresser shelf sidetable tvstand cabinet"),
        "vase": _holders("coffeetable diningtable dresser shelf sidetable tvstand cabinet"),
        "watch": _holders("coffeetable diningtable drawer dresser shelf sidetable tvstand"),
    },
    lamps={"floorlamp": _holders("sidetable coffeetable dresser"), "desklamp": _holders("sidetable dresser")},
)

SCENES = {s.kind: s for s in (KITCHEN, BATHROOM, BEDROOM, LIVINGROOM)}

# Which object types each task type may be about (ALFWorld's task constraints).
HEATABLE = frozenset("apple bread cup egg mug plate potato tomato".split())
COOLABLE = frozenset("apple bowl bread cup egg lettuce mug pan plate pot potato tomato winebottle".split())
CLEANABLE = frozenset(
    "apple bowl butterknife cloth cup dishsponge egg fork kettle knife ladle lettuce mug pan plate pot potato "
    "soapbar spatula spoon tomato".split()
)
EXAMINABLE = frozenset(
    "alarmclock book bowl box cd cellphone creditcard keychain laptop mug newspaper pen pencil pillow "
    "remotecontrol statue vase watch".split()
)
TASK_OBJECTS = {
    "pick_clean_then_place_in_recep": CLEANABLE,
    "pick_heat_then_place_in_recep": HEATABLE,
    "pick_cool_then_place_in_recep": COOLABLE,
    "look_at_obj_in_light": EXAMINABLE,
}
