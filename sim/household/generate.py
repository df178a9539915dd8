"""Seeded household rooms and tasks, with train, in-distribution and out-of-distribution splits.

The evaluation splits have ALFWorld's task-type counts and room sizes (``splits``). Out-of-distribution rooms use receptacle layouts and object-receptacle pairings that are never
generated for train or in-distribution rooms: a fixed fifth of the pairings and a fixed quarter
of the layouts (chosen by a stable hash) are held out for them.
"""

from __future__ import annotations

import zlib

import numpy as np

from askloop.sim.errors import AskloopError
from askloop.sim.household.layout import TASK_TYPES, TRANSFORMS, Layout, Receptacle, Task, type_of
from askloop.sim.household.splits import EVAL_SIZES, room_shape, scheduled_task_type
from askloop.sim.household.vocab import SCENES, TASK_OBJECTS, Scene

SPLITS = ("train", "id", "ood")
__all__ = ["EVAL_SIZES", "SPLITS", "draw_wanted", "generate_layout", "sample_task", "split_rng"]


class GenerationError(AskloopError, RuntimeError):
    """No room fits the request (e.g. a task type no scene supports)."""


def split_rng(split: str, seed: int | None) -> np.random.Generator:
    """The generator for room ``seed`` of ``split``: different splits never share a stream."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    return np.random.default_rng(None if seed is None else [SPLITS.index(split), seed])


def _held_out(*key: object, one_in: int) -> bool:
    return zlib.crc32(repr(key).encode()) % one_in == 0


def pairing_is_ood(scene: str, obj: str, recep: str) -> bool:
    """Whether an object-receptacle pairing is reserved for out-of-distribution rooms."""
    holders = SCENES[scene].holders(obj)
    return bool(holders) and recep != holders[0] and _held_out(scene, obj, recep, one_in=5)


def layout_is_ood(scene: str, counts: tuple[int, ...]) -> bool:
    return _held_out(scene, counts, one_in=4)


def scenes_for(task_type: str) -> list[Scene]:
    """The room kinds in which a task type can be posed."""
    wanted_objects = TASK_OBJECTS.get(task_type)
    appliance = TRANSFORMS.get(task_type, (None, None))[1]
    fits = []
    for scene in SCENES.values():
        if appliance and scene.receptacles.get(appliance, (0, 0, False))[1] == 0:
            continue
        if task_type == "look_at_obj_in_light" and not scene.lamps:
            continue
        if wanted_objects is not None and not wanted_objects & set(scene.objects):
            continue
        fits.append(scene)
    return fits


def generate_layout(
    rng: np.random.Generator,
    *,
    split: str = "train",
    task_types: tuple[str, ...] | None = None,
    ambiguous: bool = False,
    seed: int | None = None,
) -> Layout:
    """A room of ``split`` with a task of one of ``task_types`` (all six by default). Room ``seed`` of an evaluation
    split, when no task types are given, has the task type ALFWorld's counts schedule for it."""
    types = task_types or TASK_TYPES
    scheduled = (
        scheduled_task_type(split, seed) if split in EVAL_SIZES and not task_types and seed is not None else None
    )
    for _ in range(200):
        task_type = scheduled or types[int(rng.integers(len(types)))]
        scenes = scenes_for(task_type)
        if not scenes:
            raise GenerationError(f"no room kind supports {task_type}")
        scene = scenes[int(rng.integers(len(scenes)))]
        layout = _room(rng, scene, split)
        if layout is None:
            continue
        task = sample_task(rng, layout, task_types=(task_type,), ambiguous=ambiguous)
        if task is not None:
            layout.task = task
            if ambiguous:
                layout.wanted = draw_wanted(rng, layout)
            return layout
    raise GenerationError(f"could not generate a {split} room for {types}")


def _room(rng: np.random.Generator, scene: Scene, split: str) -> Layout | None:
    shape = room_shape(split, scene.kind)
    counts = tuple(int(rng.integers(lo, hi + 1)) for lo, hi in shape.receptacles.values())
    if layout_is_ood(scene.kind, counts) != (split == "ood"):
        return None
    receptacles = []
    for (rtype, (_, _, openable)), count in zip(scene.receptacles.items(), counts, strict=True):
        for number in range(1, count + 1):
            is_openable = openable and (rtype != "drawer" or rng.random() < 0.85)
            receptacles.append(Receptacle(f"{rtype} {number}", is_openable, is_openable and rng.random() < 0.1))
    present = {type_of(r.name) for r in receptacles}
    objects: dict[str, str] = {}
    used_ood_pairing = False
    object_types = list(scene.objects)
    fewest, most = shape.object_types
    chosen = rng.choice(
        len(object_types), size=min(len(object_types), int(rng.integers(fewest, most + 1))), replace=False
    )
    for index in sorted(int(i) for i in chosen):
        otype = object_types[index]
        holders = [
            r
            for r in receptacles
            if type_of(r.name) in scene.holders(otype)
            and (split == "ood" or not pairing_is_ood(scene.kind, otype, type_of(r.name)))
        ]
        if not holders:
            continue
        for number in range(1, int(rng.integers(shape.instances[0], shape.instances[1] + 1)) + 1):
            holder = holders[int(rng.integers(len(holders)))].name
            objects[f"{otype} {number}"] = holder
            used_ood_pairing |= pairing_is_ood(scene.kind, otype, type_of(holder))
    if (split == "ood" and not used_ood_pairing) or not shape.fits(len(receptacles), len(objects)):
        return None
    toggles = {}
    for lamp in scene.lamps:
        spots = [r.name for r in receptacles if type_of(r.name) in scene.holders(lamp)]
        if spots and present:
            toggles[f"{lamp} 1"] = spots[int(rng.integers(len(spots)))]
    placeholder = Task("pick_and_place_simple", "")
    return Layout(receptacles=receptacles, objects=objects, task=placeholder, toggles=toggles, scene=scene.kind)


def _compatible_holders(layout: Layout, otype: str) -> set[str]:
    scenes = [SCENES[layout.scene]] if layout.scene else list(SCENES.values())
    return {h for s in scenes for h in s.holders(otype)}


def sample_task(
    rng: np.random.Generator,
    layout: Layout,
    *,
    task_types: tuple[str, ...] = TASK_TYPES,
    ambiguous: bool = False,
) -> Task | None:
    """A task that the room (objects where they are now) allows and does not already satisfy."""
    receptacle_types = sorted(
        {type_of(r) for r in layout.objects.values()} | {type_of(r.name) for r in layout.receptacles}
    )
    instances: dict[str, list[str]] = {}
    for obj in layout.objects:
        instances.setdefault(type_of(obj), []).append(obj)
    options: list[Task] = []
    for task_type in task_types:
        needed = (2 if task_type == "pick_two_obj_and_place" else 1) + (1 if ambiguous else 0)
        appliance = TRANSFORMS.get(task_type, (None, None))[1]
        if appliance and appliance not in receptacle_types:
            continue
        for otype, objs in sorted(instances.items()):
            if len(objs) < needed or otype not in TASK_OBJECTS.get(task_type, {otype}):
                continue
            if task_type == "look_at_obj_in_light":
                options += [Task(task_type, otype, lamp=type_of(lamp)) for lamp in sorted(layout.toggles)]
                continue
            already = {type_of(layout.objects[o]) for o in objs}
            for target in sorted(_compatible_holders(layout, otype) & set(receptacle_types)):
                if target not in already and target != appliance:
                    options.append(Task(task_type, otype, target=target))
    if not options:
        return None
    return options[int(rng.integers(len(options)))]


def draw_wanted(rng: np.random.Generator, layout: Layout) -> tuple[str, ...]:
    """The Ambiguous variant's wanted instances of the task's object (two for a pick-two task), drawn by ``rng``."""
    candidates = sorted(o for o in layout.objects if layout.kind(o) == layout.task.object and o not in layout.untyped)
    count = 2 if layout.task.type == "pick_two_obj_and_place" else 1
    picks = rng.choice(len(candidates), size=count, replace=False)
    return tuple(candidates[int(i)] for i in sorted(picks))
