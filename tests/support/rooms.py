"""Household rooms as layouts (``Layout.from_dict``) for the tests: a small room, and one with ALFWorld 0.4.2's
quirks."""

from __future__ import annotations

# Two mugs on the dining table, one in a drawer that opens; the task puts a mug on the side table.
ROOM = {
    "receptacles": [
        {"name": "sidetable 1"},
        {"name": "drawer 1", "openable": True},
        {"name": "drawer 2"},
        {"name": "microwave 1", "openable": True},
        {"name": "diningtable 1"},
    ],
    "objects": [
        {"name": "mug 1", "in": "drawer 1"},
        {"name": "mug 3", "in": "diningtable 1"},
        {"name": "mug 2", "in": "diningtable 1"},
        {"name": "pen 1", "in": "diningtable 1"},
    ],
    "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
}

# ALFWorld 0.4.2's quirks: drawers already open sharing a location, a mug holding a pen, an apple in two
# receptacles at once, an untyped shelf and apple; the task cools an apple and puts it on the countertop.
QUIRKS_ROOM = {
    "receptacles": [
        {"name": "drawer 1", "openable": True, "open": True, "location": "loc 1"},
        {"name": "drawer 2", "openable": True, "open": True, "location": "loc 1"},
        {"name": "countertop 1"},
        {"name": "fridge 1", "openable": True},
        {"name": "shelf 1", "untyped": True},
    ],
    "objects": [
        {"name": "mug 1", "in": "countertop 1", "contains": ["pen 1"]},
        {"name": "pen 1", "in": "drawer 1"},
        {"name": "apple 1", "in": "fridge 1", "also_in": ["countertop 1"], "cool": True},
        {"name": "apple 2", "in": "drawer 2", "untyped": True},
    ],
    "task": {"type": "pick_cool_then_place_in_recep", "object": "apple", "target": "countertop"},
}
