"""ALFWorld's household vocabulary: the four room kinds, what is in them, and what can hold what.

The rules (which receptacle holds which objects, what opens, heats, cools, cleans and lights) come
from ALFRED/ALFWorld (MIT license) through ``data/alfred_vocab.json``. The room kinds below pick
from them the receptacles and objects we generate, with counts in the ranges ALFWorld's rooms use.
All names here are the lowercase text names (``sinkbasin``, ``desklamp``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from importlib.resources import files

_ALFRED = json.loads((files("askloop.sim.household") / "data" / "alfred_vocab.json").read_text())


def _lower(names: list[str]) -> frozenset[str]:
    return frozenset(n.lower() for n in names)


CAN_CONTAIN = {r.lower(): _lower(objs) for r, objs in _ALFRED["can_contain"].items()}
OPENABLE = _lower(_ALFRED["openable"])
HEATABLE = _lower(_ALFRED["heatable"])
COOLABLE = _lower(_ALFRED["coolable"])
CLEANABLE = _lower(_ALFRED["cleanable"])
SLICEABLE = _lower(_ALFRED["sliceable"])
LAMPS = _lower(_ALFRED["lamps"])
RECEPTACLE_OBJECTS = _lower(_ALFRED["movable_receptacles"])
KNOWN_OBJECTS = _lower(_ALFRED["object_types"])
# ALFRED places lamps on furniture outside its receptacle rules; these are where ALFWorld's rooms have them.
LAMP_HOLDERS = {
    "desklamp": frozenset({"desk", "sidetable", "dresser"}),
    "floorlamp": frozenset({"sidetable", "dresser"}),
}


def can_contain(receptacle_type: str, object_type: str) -> bool:
    """ALFRED's rule; receptacle or object types it does not know are allowed anything."""
    allowed = CAN_CONTAIN.get(receptacle_type)
    return allowed is None or object_type not in KNOWN_OBJECTS or object_type in allowed


@dataclass(frozen=True)
class Scene:
    """A room kind: receptacle type -> (fewest, most, openable); the object and lamp types it has."""

    kind: str
    receptacles: dict[str, tuple[int, int, bool]]
    objects: tuple[str, ...]
    lamps: tuple[str, ...] = ()

    def holders(self, object_type: str) -> tuple[str, ...]:
        """The receptacle types of this room kind that may hold ``object_type``."""
        return _holders(self.kind, object_type)


def _scene(kind: str, receptacles: dict[str, tuple[int, int]], objects: str, lamps: str = "") -> Scene:
    return Scene(
        kind=kind,
        receptacles={r: (lo, hi, r in OPENABLE) for r, (lo, hi) in receptacles.items()},
        objects=tuple(objects.split()),
        lamps=tuple(lamps.split()),
    )


SCENES = {
    s.kind: s
    for s in (
        _scene(
            "kitchen",
            {
                "cabinet": (3, 12),
                "coffeemachine": (1, 1),
                "countertop": (1, 3),
                "diningtable": (0, 2),
                "drawer": (1, 6),
                "fridge": (1, 1),
                "garbagecan": (1, 1),
                "microwave": (1, 1),
                "shelf": (0, 3),
                "sinkbasin": (1, 1),
                "stoveburner": (2, 4),
                "toaster": (1, 1),
            },
            "apple bowl bread butterknife cup dishsponge egg fork kettle knife ladle lettuce mug pan "
            "peppershaker plate pot potato saltshaker soapbottle spatula spoon tomato winebottle",
        ),
        _scene(
            "bathroom",
            {
                "bathtubbasin": (0, 1),
                "cabinet": (0, 4),
                "countertop": (1, 1),
                "drawer": (0, 4),
                "dresser": (0, 1),
                "garbagecan": (1, 1),
                "handtowelholder": (0, 2),
                "shelf": (0, 2),
                "sinkbasin": (1, 2),
                "toilet": (1, 1),
                "toiletpaperhanger": (1, 1),
                "towelholder": (0, 1),
            },
            "candle cloth handtowel soapbar soapbottle spraybottle tissuebox toiletpaper towel",
        ),
        _scene(
            "bedroom",
            {
                "armchair": (0, 1),
                "bed": (1, 1),
                "desk": (0, 2),
                "diningtable": (0, 1),
                "drawer": (1, 6),
                "dresser": (0, 1),
                "garbagecan": (1, 1),
                "shelf": (0, 6),
                "sidetable": (1, 2),
            },
            "alarmclock book bowl cd cellphone creditcard keychain laptop mug pen pencil pillow",
            "desklamp",
        ),
        _scene(
            "livingroom",
            {
                "armchair": (0, 2),
                "cabinet": (0, 4),
                "coffeetable": (1, 1),
                "diningtable": (0, 1),
                "drawer": (0, 4),
                "dresser": (0, 1),
                "garbagecan": (1, 1),
                "shelf": (0, 4),
                "sidetable": (1, 2),
                "sofa": (1, 1),
                "tvstand": (0, 1),
            },
            "box creditcard keychain laptop newspaper pillow remotecontrol statue vase watch",
            "floorlamp desklamp",
        ),
    )
}


@cache
def _holders(kind: str, object_type: str) -> tuple[str, ...]:
    allowed = {r for r, objs in CAN_CONTAIN.items() if object_type in objs} | LAMP_HOLDERS.get(object_type, set())
    return tuple(r for r in SCENES[kind].receptacles if r in allowed)


# Which object types each task type may be about (ALFWorld's task constraints); word lists as in the scenes above.
EXAMINABLE = frozenset(
    "alarmclock book bowl box cd cellphone creditcard keychain laptop mug newspaper pen pencil pillow "  # noqa: SIM905
    "remotecontrol statue vase watch".split()
)
TASK_OBJECTS = {
    "pick_clean_then_place_in_recep": CLEANABLE,
    "pick_heat_then_place_in_recep": HEATABLE,
    "pick_cool_then_place_in_recep": COOLABLE,
    "look_at_obj_in_light": EXAMINABLE,
}
