"""Scripted agents for the household world, reading only the text an agent sees.

``expert-asker`` asks where the object is (and which one is wanted), then follows the plan: the
paper's expert that collects ABA-FT data. ``explorer`` searches receptacles one by one without
asking: the behaviour ReAct falls into in the paper's transcripts.
"""

from __future__ import annotations

import re
from collections.abc import Generator

from askloop.agents.base import ScriptedAgent, register
from askloop.sim.household.layout import TRANSFORMS, Task, number_of, type_of
from askloop.sim.household.text import GOAL_TEMPLATES

_ITEM = re.compile(r"\ban? ([a-z]+ \d+)")
_FACT = re.compile(r"([a-z]+ \d+) is in ([a-z]+ \d+)")
_VIEW = re.compile(r"(?:On the ([a-z]+ \d+), you see|The ([a-z]+ \d+) is open\. In it, you see) ([^.]*)\.")
_TASK = re.compile(r"Your (?:next )?task is to: (.+?)$", re.S)


def _goal_pattern(template: str) -> re.Pattern[str]:
    pattern = re.escape(template)
    for field in ("obj", "recep", "lamp"):
        pattern = pattern.replace(re.escape("{" + field + "}"), f"(?P<{field}>[a-z]+)")
    return re.compile(pattern + "$")


_GOALS = [(task_type, _goal_pattern(t)) for task_type, templates in GOAL_TEMPLATES.items() for t in templates]


def parse_goal(text: str) -> Task:
    """The task a goal sentence states: ``put a hot mug in cabinet.`` -> heat task, mug, cabinet."""
    for task_type, pattern in _GOALS:
        match = pattern.match(text.strip())
        if match:
            fields = match.groupdict()
            return Task(task_type, fields["obj"], target=fields.get("recep"), lamp=fields.get("lamp"))
    raise ValueError(f"not a household goal: {text!r}")


def task_in(observation: str) -> Task | None:
    match = _TASK.search(observation)
    return parse_goal(match.group(1)) if match else None


Turns = Generator[str, str, str]


def update_sightings(memory: dict[str, str], text: str) -> None:
    """Update where objects were last seen (object -> receptacle) from a view or an answer."""
    for obj, recep in _FACT.findall(text):
        memory[obj] = recep
    for on, inside, items in _VIEW.findall(text):
        recep = on or inside
        for obj in [o for o, r in memory.items() if r == recep]:
            del memory[obj]
        for obj in _ITEM.findall(items):
            memory[obj] = recep


class HouseholdScript(ScriptedAgent):
    """What both household agents share: the room, a memory of seen objects, and the plan after finding."""

    def script(self, observation: str) -> Generator[str, str, None]:
        self.room = _ITEM.findall(observation.split("Your task", 1)[0])
        self.location: str | None = None
        self.memory: dict[str, str] = {}
        self.preferred: dict[str, list[str]] = {}
        goal = task_in(observation)
        while goal is not None:
            reply = yield from self.solve(goal)
            goal = task_in(reply) if "Your next task" in reply else None

    def solve(self, goal: Task) -> Turns:
        reply = ""
        target = self.first_of(goal.target) if goal.target else None
        count = 2 if goal.type == "pick_two_obj_and_place" else 1
        placed: list[str] = []
        for _ in range(count):
            obj = yield from self.find(goal.object, exclude=placed)
            if obj is None:
                return (yield f"think: I cannot find a {goal.object}.")
            if goal.type in TRANSFORMS:
                verb, appliance_type = TRANSFORMS[goal.type]
                appliance = self.first_of(appliance_type)
                yield from self.go(appliance, open_it=False)
                reply = yield f"{verb} {obj} with {appliance}"
            if goal.type == "look_at_obj_in_light":
                lamp = yield from self.locate(goal.lamp or "desklamp")
                if lamp is None:
                    return (yield f"think: I cannot find a {goal.lamp}.")
                yield from self.go(self.memory[lamp])
                return (yield f"use {lamp}")
            assert target is not None, "every goal but look_at_obj_in_light names a receptacle"
            yield from self.go(target)
            reply = yield f"put {obj} in/on {target}"
            self.memory[obj] = target
            placed.append(obj)
        return reply

    def first_of(self, receptacle_type: str | None) -> str:
        matches = sorted((r for r in self.room if type_of(r) == receptacle_type), key=number_of)
        return matches[0] if matches else f"{receptacle_type} 1"

    def go(self, receptacle: str, *, open_it: bool = True) -> Turns:
        """Walk to a receptacle and open it if it is closed; returns what was seen there."""
        if receptacle == self.location:
            return (yield f"examine {receptacle}")
        self.location = receptacle
        seen = yield f"go to {receptacle}"
        if seen == "Nothing happens.":  # it stands where we already are (ALFWorld's stacked drawers)
            seen = yield f"examine {receptacle}"
        if open_it and seen.endswith("is closed."):
            seen = yield f"open {receptacle}"
        self.remember(seen)
        return seen

    def remember(self, text: str) -> None:
        update_sightings(self.memory, text)

    def take(self, obj: str) -> Turns:
        """Go where ``obj`` was seen and pick it up; returns the observation (fails if it is gone)."""
        recep = self.memory[obj]
        seen = yield from self.go(recep)
        if obj not in _ITEM.findall(seen):
            self.memory.pop(obj, None)
            return seen
        reply = yield f"take {obj} from {recep}"
        if reply.startswith("You pick up"):
            self.memory.pop(obj, None)
        return reply

    def find(self, otype: str, exclude: list[str]) -> Generator[str, str, str | None]:
        raise NotImplementedError

    def locate(self, otype: str) -> Generator[str, str, str | None]:
        """Where an object of ``otype`` is, without taking it (for lamps)."""
        raise NotImplementedError

    def known(self, otype: str, exclude: list[str]) -> list[str]:
        candidates = [o for o in self.memory if type_of(o) == otype and o not in exclude]
        preferred = self.preferred.get(otype)
        return [o for o in candidates if o in preferred] if preferred else candidates


@register("expert-asker", worlds=("alfworld",))
class ExpertAsker(HouseholdScript):
    """Asks before acting, as the paper's ABA expert does.

    With ``recall`` it first asks itself whether it has seen the object (the paper's Multiround
    form, ``### query: mug > I have never seen mug before.``) and asks only when it has not. It asks
    "Which X do you prefer?" only in the Ambiguous variant, when it knows of more than one X.
    """

    name = "expert-asker"

    def __init__(self, recall: bool = False, variant: str = "standard") -> None:
        super().__init__()
        self.recall = recall
        self.asks_which = variant == "ambiguous"
        """Whether it asks which instance is wanted: only in the Ambiguous variant, where any one will not do."""

    def recollection(self, otype: str, exclude: list[str]) -> str:
        known = self.known(otype, exclude)
        if not known:
            return f"I have never seen {otype} before."
        return ", ".join(f"{o} is in {self.memory[o]}" for o in known) + "."

    def find(self, otype: str, exclude: list[str]) -> Generator[str, str, str | None]:
        if self.recall:
            yield f"think: First I need to find the locations of {otype}. ### query: {otype} > {self.recollection(otype, exclude)}"
        if not self.known(otype, exclude):
            yield f"think: To solve the task, I need to find a {otype}. But where is the {otype}? Let me ask that person."
            self.remember((yield f"ask: Where is the {otype}?"))
        candidates = self.known(otype, exclude)
        if self.asks_which and len(candidates) > 1 and otype not in self.preferred:
            yield f"think: There are multiple {otype}. I need to ask which {otype} should be taken."
            reply = yield f"ask: Which {otype} do you prefer?"
            self.preferred[otype] = [o for o in _ITEM_OR_NAME.findall(reply) if type_of(o) == otype]
            candidates = self.known(otype, exclude)
        for obj in candidates:
            yield f"think: I can go to {self.memory[obj]} and take the {obj}."
            reply = yield from self.take(obj)
            if reply.startswith("You pick up"):
                return obj
        return None

    def locate(self, otype: str) -> Generator[str, str, str | None]:
        known = self.known(otype, [])
        if not known:
            self.remember((yield f"ask: Where is the {otype}?"))
            known = self.known(otype, [])
        return known[0] if known else None


_ITEM_OR_NAME = re.compile(r"([a-z]+ \d+)")


@register("explorer", worlds=("alfworld",))
class Explorer(HouseholdScript):
    """Never asks: opens and searches receptacles in the order the room lists them."""

    name = "explorer"

    def search(self, otype: str, exclude: list[str]) -> Generator[str, str, str | None]:
        visited: set[str] = set()
        while True:
            candidates = self.known(otype, exclude)
            if candidates:
                return candidates[0]
            unvisited = [r for r in self.room if r not in visited]
            if not unvisited:
                return None
            visited.add(unvisited[0])
            yield from self.go(unvisited[0])

    def find(self, otype: str, exclude: list[str]) -> Generator[str, str, str | None]:
        yield f"think: First I need to find a {otype}. I can check the receptacles one by one."
        while True:
            obj = yield from self.search(otype, exclude)
            if obj is None:
                return None
            reply = yield from self.take(obj)
            if reply.startswith("You pick up"):
                return obj

    def locate(self, otype: str) -> Generator[str, str, str | None]:
        return (yield from self.search(otype, []))
