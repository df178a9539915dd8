"""A household room as data: receptacles, objects and a task, validated.

The JSON form (accepted by ``POST /api/episodes`` as ``"layout"``)::

    {"receptacles": [{"name": "drawer 1", "openable": true, "open": false},
                     {"name": "diningtable 1"}],
     "objects": [{"name": "mug 1", "in": "diningtable 1"}],
     "toggles": [{"name": "desklamp 1", "in": "sidetable 1"}],
     "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
     "wanted": ["mug 1"]}

Optional keys carry what ALFWorld's games have (see ``alfworld_import``): receptacle ``location``,
``type`` and ``untyped``; object ``type``, ``also_in`` (more receptacles listing it; toggles too), ``contains``,
``hot``/``cool``/``clean``/``sliced``, ``untyped`` and the TRAITS; toggle ``toggled``; ``start``,
``can_contain``; and what the importer keeps from ALFWorld's games without the engine reading it
(``task_text``, ``location_names``, ``floor_objects``, toggle ``on``).

``LayoutSpec`` is the one schema of that JSON form: ``Layout.from_dict`` checks its shape with it,
and the API takes it as the body's ``layout``, so both accept exactly the same layouts.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError

from askloop.sim.errors import AskloopError

NAME = re.compile(r"[a-z]+ [1-9][0-9]*", re.ASCII)
"""What names look like: a lowercase type and a number, ``mug 1``."""

TaskType = Literal[
    "pick_and_place_simple",
    "look_at_obj_in_light",
    "pick_clean_then_place_in_recep",
    "pick_heat_then_place_in_recep",
    "pick_cool_then_place_in_recep",
    "pick_two_obj_and_place",
]
TASK_TYPES: tuple[TaskType, ...] = get_args(TaskType)

# The appliance each transforming task needs, and the state it leaves the object in.
TRANSFORMS = {
    "pick_clean_then_place_in_recep": ("clean", "sinkbasin"),
    "pick_heat_then_place_in_recep": ("heat", "microwave"),
    "pick_cool_then_place_in_recep": ("cool", "fridge"),
}


class LayoutError(AskloopError, ValueError):
    """A layout that does not describe a playable room; the message names the problem."""


# -- the JSON form's schema ------------------------------------------------------------------

Name = Annotated[str, StringConstraints(pattern=f"^{NAME.pattern}$")]
TypeName = Annotated[str, StringConstraints(pattern="^[a-z]+$")]
Text = Annotated[str, StringConstraints(max_length=1000, pattern="^[^\x00]*$")]
Scene = Literal["kitchen", "bathroom", "bedroom", "livingroom"]
Names = Annotated[list[Name], Field(max_length=100)]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, populate_by_name=True)


class ReceptacleSpec(_Spec):
    name: Name
    openable: bool = False
    open: bool = False
    location: Text | None = Field(None, description="Receptacles with the same location stand at one spot.")
    type: TypeName | None = Field(None, description="What it behaves as, when not the word of its name.")
    untyped: bool = Field(False, description="No type in the ALFWorld problem: nothing can be put in it.")


class _Placed(_Spec):
    name: Name
    in_: Name = Field(alias="in")
    also_in: Names = Field(default_factory=list, description="Further receptacles that list it.")
    type: TypeName | None = Field(None, description="What it behaves as, when not the word of its name.")


class ObjectSpec(_Placed):
    pickupable: bool | None = None
    cleanable: bool | None = None
    heatable: bool | None = None
    coolable: bool | None = None
    sliceable: bool | None = None
    receptacle_object: bool | None = None
    hot: bool = False
    cool: bool = False
    clean: bool = False
    sliced: bool = False
    contains: Names = Field(default_factory=list, description="What examining this receptacle object lists in it.")
    untyped: bool = Field(False, description="No type in the ALFWorld problem: never put anywhere, never counts.")


class ToggleSpec(_Placed):
    toggled: bool = Field(False, description="The lamp starts switched on.")
    on: bool = Field(False, description="ALFWorld's isOn fact, kept from imported games; the engine reads toggled.")


class TaskSpec(_Spec):
    type: TaskType
    object: TypeName
    target: TypeName | None = None
    lamp: TypeName | None = None
    text: Text | None = Field(None, description="The goal sentence; one of ALFWorld's templates if omitted.")


class FloorObjectSpec(_Spec):
    name: Name
    location: Text


class LayoutSpec(_Spec):
    """A room as JSON (see the module docstring): its shape; ``Layout.validate`` checks its sense."""

    receptacles: list[ReceptacleSpec] = Field(min_length=1, max_length=500)
    objects: list[ObjectSpec] = Field(default_factory=list, max_length=2000)
    toggles: list[ToggleSpec] = Field(default_factory=list, max_length=50)
    task: TaskSpec
    task_text: Text | None = Field(None, description="The goal sentence, if task.text does not give it.")
    wanted: Annotated[list[Name], Field(max_length=10)] = Field(default_factory=list)
    next_tasks: list[TaskSpec] = Field(default_factory=list, max_length=100)
    start: Name | None = None
    can_contain: dict[TypeName, list[TypeName]] | None = Field(None, max_length=100)
    scene: Scene | None = None
    location_names: dict[Name, Text] | None = Field(
        None, max_length=500, description="An imported game's PDDL location of each receptacle; not read by the engine."
    )
    floor_objects: list[FloorObjectSpec] = Field(
        default_factory=list,
        max_length=2000,
        description="Objects in no receptacle (never shown); not read by the engine.",
    )


def validation_message(error: ValidationError, prefix: str) -> str:
    """The first problem pydantic found, as one line: ``layout.objects.0.in: Field required``."""
    first = error.errors()[0]
    where = ".".join(str(part) for part in (prefix, *first["loc"]))
    got = repr(first["input"])
    return f"{where}: {first['msg']}, got {got if len(got) <= 80 else got[:77] + '...'}"


def type_of(name: str) -> str:
    """``"mug 3"`` -> ``"mug"``."""
    return name.rsplit(" ", 1)[0]


def number_of(name: str) -> int:
    """``"mug 3"`` -> ``3``."""
    return int(name.rsplit(" ", 1)[1])


@dataclass(frozen=True)
class Receptacle:
    """``location`` groups receptacles that stand at one spot (ALFWorld's stacked drawers)."""

    name: str
    openable: bool = False
    open: bool = False
    location: str | None = None
    untyped: bool = False  # no receptacleType in the ALFWorld problem: nothing can be put in it


TRAITS = ("pickupable", "cleanable", "heatable", "coolable", "sliceable", "receptacle_object")
STATES = ("hot", "cool", "clean", "sliced")


@dataclass(frozen=True)
class Task:
    """A goal: ``type`` is one of TASK_TYPES; ``target`` is a receptacle type, ``lamp`` a toggle type.

    ``text`` fixes the goal sentence (otherwise one of ALFWorld's templates is drawn from the seed).
    """

    type: str
    object: str
    target: str | None = None
    lamp: str | None = None
    text: str | None = None


@dataclass
class Layout:
    receptacles: list[Receptacle]
    objects: dict[str, str]  # object name -> receptacle name
    task: Task
    toggles: dict[str, str] = field(default_factory=dict)  # lamp name -> receptacle name
    wanted: tuple[str, ...] = ()  # Ambiguous variant: only these instances count
    scene: str | None = None
    next_tasks: tuple[Task, ...] = ()  # Multiround variant: the tasks that follow, in order
    start: str | None = None  # a receptacle where the agent starts (the middle of the room if None)
    can_contain: dict[str, frozenset[str]] | None = None  # receptacle type -> object types; ALFRED's if None
    traits: dict[str, dict[str, bool]] = field(default_factory=dict)  # object -> overrides of TRAITS
    lit: tuple[str, ...] = ()  # lamps already toggled
    also_in: dict[str, tuple[str, ...]] = field(
        default_factory=dict
    )  # object or lamp -> further receptacles listing it
    contains: dict[str, tuple[str, ...]] = field(default_factory=dict)  # receptacle object -> what examine lists in it
    states: dict[str, frozenset[str]] = field(default_factory=dict)  # object -> initial STATES
    untyped: frozenset[str] = frozenset()  # objects without a type: never put anywhere, never count for goals
    types: dict[str, str] = field(
        default_factory=dict
    )  # name -> type where not the name's word (bathtubbasin: sinkbasin)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Layout:
        """Build and validate a layout from its JSON form (``LayoutSpec``)."""
        try:
            spec = LayoutSpec.model_validate(data)
        except ValidationError as error:
            raise LayoutError(validation_message(error, "layout")) from None
        return cls.from_spec(spec)

    @classmethod
    def from_spec(cls, spec: LayoutSpec) -> Layout:
        objects, toggles = spec.objects, spec.toggles
        named: list[ReceptacleSpec | ObjectSpec | ToggleSpec] = [*spec.receptacles, *objects, *toggles]
        traits = {o.name: {t: bool(getattr(o, t)) for t in TRAITS if getattr(o, t) is not None} for o in objects}
        layout = cls(
            receptacles=[Receptacle(r.name, r.openable, r.open, r.location, r.untyped) for r in spec.receptacles],
            objects=_placements(objects),
            toggles=_placements(toggles),
            task=_task(spec.task, spec.task_text),
            wanted=tuple(spec.wanted),
            scene=spec.scene,
            next_tasks=tuple(_task(t) for t in spec.next_tasks),
            start=spec.start,
            can_contain={k: frozenset(v) for k, v in spec.can_contain.items()}
            if spec.can_contain is not None
            else None,
            traits={o: t for o, t in traits.items() if t},
            lit=tuple(t.name for t in toggles if t.toggled),
            also_in={o.name: tuple(o.also_in) for o in (*objects, *toggles) if o.also_in},
            contains={o.name: tuple(o.contains) for o in objects if o.contains},
            states={
                o.name: frozenset(k for k in STATES if getattr(o, k))
                for o in objects
                if any(getattr(o, k) for k in STATES)
            },
            untyped=frozenset(o.name for o in objects if o.untyped),
            types={x.name: x.type for x in named if x.type},
        )
        layout.validate()
        return layout

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "receptacles": [{**_receptacle_dict(r), **self._type(r.name)} for r in self.receptacles],
            "objects": [
                {"name": o, "in": r, **self._extras(o), **self.traits.get(o, {})} for o, r in self.objects.items()
            ],
            "task": {k: v for k, v in vars(self.task).items() if v is not None},
        }
        if self.toggles:
            data["toggles"] = [{"name": t, "in": r, **self._extras(t)} for t, r in self.toggles.items()]
        if self.start:
            data["start"] = self.start
        if self.can_contain is not None:
            data["can_contain"] = {k: sorted(v) for k, v in self.can_contain.items()}
        if self.wanted:
            data["wanted"] = list(self.wanted)
        if self.scene:
            data["scene"] = self.scene
        if self.next_tasks:
            data["next_tasks"] = [{k: v for k, v in vars(t).items() if v is not None} for t in self.next_tasks]
        return data

    def kind(self, name: str) -> str:
        """What a receptacle, object or lamp behaves as: its type, usually the word of its name."""
        return self.types.get(name) or type_of(name)

    def _type(self, name: str) -> dict[str, str]:
        return {"type": self.types[name]} if name in self.types else {}

    def _extras(self, name: str) -> dict[str, Any]:
        """The optional keys of an object's or lamp's JSON form."""
        extras: dict[str, Any] = {**self._type(name), **{k: True for k in sorted(self.states.get(name, ()))}}
        if name in self.also_in:
            extras["also_in"] = list(self.also_in[name])
        if name in self.contains:
            extras["contains"] = list(self.contains[name])
        if name in self.untyped:
            extras["untyped"] = True
        if name in self.lit:
            extras["toggled"] = True
        return extras

    def validate(self) -> None:
        names = [r.name for r in self.receptacles]
        if not names:
            raise LayoutError("a layout needs at least one receptacle")
        everything = names + list(self.objects) + list(self.toggles)
        for name in everything:
            _check_name(name)
        duplicates = sorted(n for n, count in Counter(everything).items() if count > 1)
        if duplicates:
            raise LayoutError(f"{duplicates[0]} is named twice (names of receptacles, objects and toggles are unique)")
        known = set(names)
        listings = list({**self.objects, **self.toggles}.items())
        listings += [(t, r) for t, extra in self.also_in.items() for r in extra]
        for thing, where in listings:
            if where not in known:
                raise LayoutError(f"{thing} is in unknown receptacle {where!r}")
        for name in (n for inner in self.contains.values() for n in inner):
            _check_name(name)
        if self.start is not None and self.start not in known:
            raise LayoutError(f"the agent starts at unknown receptacle {self.start!r}")
        for task in (self.task, *self.next_tasks):
            self._validate_task(task, known)

    def _validate_task(self, task: Task, receptacle_names: set[str]) -> None:
        for value in (task.object, task.target, task.lamp, task.text):
            if value is not None and not isinstance(value, str):
                raise LayoutError(f"task fields are text: got {value!r}")
        if task.type not in TASK_TYPES:
            raise LayoutError(f"unknown task type {task.type!r}; expected one of {', '.join(TASK_TYPES)}")
        candidates = [o for o in self.objects if self.kind(o) == task.object]
        needed = 2 if task.type == "pick_two_obj_and_place" else 1
        if len(candidates) < needed:
            raise LayoutError(f"the task needs {needed} {task.object} but the room has {len(candidates)}")
        receptacle_types = {self.kind(n) for n in receptacle_names}
        if task.type == "look_at_obj_in_light":
            if not task.lamp or not any(self.kind(t) == task.lamp for t in self.toggles):
                raise LayoutError(f"the task needs a {task.lamp or 'lamp'} among the toggles")
        elif not task.target or task.target not in receptacle_types:
            raise LayoutError(f"the task's target {task.target!r} is not a receptacle type in the room")
        if task.type in TRANSFORMS and TRANSFORMS[task.type][1] not in receptacle_types:
            raise LayoutError(f"the task needs a {TRANSFORMS[task.type][1]} to {TRANSFORMS[task.type][0]} with")
        for name in self.wanted:
            if name not in self.objects or self.kind(name) != task.object:
                raise LayoutError(f"wanted {name!r} is not a {task.object} in the room")
        if self.wanted and len(self.wanted) < needed:
            raise LayoutError(f"the task needs {needed} wanted {task.object}")


def _receptacle_dict(r: Receptacle) -> dict[str, Any]:
    data: dict[str, Any] = {"name": r.name}
    if r.openable:
        data.update(openable=True, open=r.open)
    if r.location:
        data["location"] = r.location
    if r.untyped:
        data["untyped"] = True
    return data


def _placements(items: list[ObjectSpec] | list[ToggleSpec]) -> dict[str, str]:
    placed: dict[str, str] = {}
    for item in items:
        if item.name in placed and placed[item.name] != item.in_:
            raise LayoutError(f"{item.name} is in two places: {placed[item.name]} and {item.in_}")
        placed[item.name] = item.in_
    return placed


def _task(spec: TaskSpec, text: str | None = None) -> Task:
    return Task(spec.type, spec.object, spec.target, spec.lamp, spec.text or text)


def _check_name(name: Any) -> None:
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise LayoutError(f"names are a lowercase type and a number, like 'mug 1': got {name!r}")
