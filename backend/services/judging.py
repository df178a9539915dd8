"""Automatic scores of volunteers' answers: does a person's answer agree with the human model's?

The reference is the world's rule-based human model (``sim.spec(env).default_answerer()``)
answering the same question from the same privileged facts (the question's briefing). Only what
both answers name is compared, so free text scores where it can:

* household: the places named (receptacles as ``drawer 2``, ``drawer``, ``dining table``, or
  ``your hand``); for "Which X do you prefer?" the instances named (``mug 1``). A person's answer
  agrees when it names at least one and all are among the reference's; naming a type without a
  number agrees with any instance of it.
* arm: the colour for a base; for the red block, its rank from the left (``second``, ``2nd``,
  ``leftmost``) or its position (``(0.6, -0.43)``, within 3 cm).

"not checkable" when the human model has no answer to compare with ("I don't know.", "Any mug is
fine."), or the person's answer names nothing comparable (a refusal, a rank from the right).
Negations ("not in the fridge") are not understood; a researcher's mark overrides the score.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache
from typing import Literal

from askloop import sim
from askloop.sim.arm.human import ArmFacts
from askloop.sim.arm.scene import COLORS
from askloop.sim.arm.tasks import ORDINALS
from askloop.sim.core import classify
from askloop.sim.household.alfworld_import import vocab
from askloop.sim.household.human import IN_HAND
from askloop.sim.household.layout import type_of

Auto = Literal["agrees", "disagrees", "not checkable"]
AUTO_SCORES: tuple[Auto, ...] = ("agrees", "disagrees", "not checkable")
NEAR_M = 0.03


@dataclass(frozen=True)
class Score:
    auto: Auto
    reference: str
    """The human model's answer to the question."""
    model_answered: bool
    """The human model's answer names something to compare (False: it could not answer)."""


def score(env: str, question: str, briefing: str, answer: str) -> Score:
    """Score ``answer`` to the ``ask:`` turn ``question`` of a ``env`` episode whose answerer read ``briefing``."""
    compare = _COMPARERS.get(env)
    if compare is None:
        return Score("not checkable", "", False)
    _, body = classify(question)
    reference = sim.spec(env).default_answerer()(body, briefing)
    expected, named = compare(reference, answer, briefing)
    if not expected:
        return Score("not checkable", reference, False)
    if not named:
        return Score("not checkable", reference, True)
    return Score("agrees" if named <= expected else "disagrees", reference, True)


# -- household ----------------------------------------------------------------------------------

_FACT = re.compile(r"([a-z]+ \d+) is in ([a-z]+ \d+|your hand)")
_CHOSEN = re.compile(r"^I mean (.*)\.$")
_HAND = re.compile(r"\b(?:your hand|in hand|holding|carrying)\b", re.IGNORECASE)
_CAMEL = re.compile(r"[A-Z][a-z]+|[A-Z]+(?![a-z])")


@cache
def _spellings() -> dict[str, str]:
    """Every type of the household world -> a regular expression of the ways people write it."""
    forms = {}
    for otype, pddl in vocab()["pddl_name"].items():
        parts = [part.lower() for part in _CAMEL.findall(pddl)] or [otype]
        alternatives = [r"\s*".join(parts)] + ([otype[: -len("basin")]] if otype.endswith("basin") else [])
        forms[otype] = "|".join(alternatives)
    return forms


@cache
def _names() -> re.Pattern[str]:
    """Types, then an optional number; the longest spelling first so that "desk lamp" is not read as "desk"."""
    spellings = sorted(_spellings().items(), key=lambda item: -len(item[1]))
    groups = "|".join(f"(?P<t_{otype}>{pattern})" for otype, pattern in spellings)
    return re.compile(rf"\b(?:{groups})(?:s|es)?(?:\s*(?:#|number|no\.?)?\s*(\d+))?\b", re.IGNORECASE)


def named_things(text: str) -> set[str]:
    """The household things a text names: ``mug 1`` for an instance, ``mug`` for a bare type, ``your hand``."""
    found = set()
    for match in _names().finditer(text):
        otype = next(name[2:] for name, value in match.groupdict().items() if value is not None)
        number = match.groups()[-1]
        found.add(f"{otype} {number}" if number else otype)
    if _HAND.search(text):
        found.add(IN_HAND)
    return found


def _household(reference: str, answer: str, briefing: str) -> tuple[set[str], set[str]]:
    """(what the reference names, what the answer names of the same kind: places, or the instances chosen)."""
    if chosen := _CHOSEN.match(reference):
        expected = set(chosen.group(1).split(" and "))
        asked = {type_of(o) for o in expected}
        return expected, _instances({n for n in named_things(answer) if type_of(n) in asked}, expected)
    placements = _FACT.findall(reference)
    objects = {type_of(o) for o, _ in placements}
    expected = {place for _, place in placements}
    # The asked objects are no places, even those that hold things ("mug 1 is in cabinet 2").
    return expected, _instances({n for n in named_things(answer) if type_of(n) not in objects}, expected)


def _instances(named: set[str], expected: set[str]) -> set[str]:
    """A bare type named stands for the expected instances of it ("in a drawer" for ``drawer 2``), if any."""
    return {next((e for e in expected if type_of(e) == n), n) if n in _spellings() else n for n in named}


# -- arm ----------------------------------------------------------------------------------------

_RANK = re.compile(r"The (\w+) red block from the left\.")
_COLOR = re.compile(r"You should put the (\w+) block")
_RANK_WORDS = {word: str(i + 1) for i, word in enumerate(ORDINALS)} | {"leftmost": "1"}
_ORDINAL = re.compile(r"\b(" + "|".join(_RANK_WORDS) + r"|(\d+)(?:st|nd|rd|th))\b", re.IGNORECASE)
_POINT = re.compile(r"\(\s*(-?\d*\.?\d+)\s*,\s*(-?\d*\.?\d+)\s*\)")
_COLOR_WORD = re.compile(r"\b(" + "|".join(COLORS) + r")\b", re.IGNORECASE)


def _arm(reference: str, answer: str, briefing: str) -> tuple[set[str], set[str]]:
    if color := _COLOR.search(reference):
        return {color.group(1)}, {c.lower() for c in _COLOR_WORD.findall(answer)}
    rank = _RANK.search(reference)
    if rank is None:
        return set(), set()
    expected = _RANK_WORDS[rank.group(1)]
    target = ArmFacts.read(briefing).target_xy
    points = [(float(x), float(y)) for x, y in _POINT.findall(answer)]
    if points and target is not None:
        near = {"at the target" if _close(p, target) else "elsewhere" for p in points}
        return {"at the target"}, near
    if re.search(r"\bright\b", answer, re.IGNORECASE):  # a rank from the right needs the count of red blocks
        return {expected}, set()
    return {expected}, {m.group(2) or _RANK_WORDS[m.group(1).lower()] for m in _ORDINAL.finditer(answer)}


def _close(point: tuple[float, float], target: tuple[float, float]) -> bool:
    return abs(point[0] - target[0]) <= NEAR_M and abs(point[1] - target[1]) <= NEAR_M


_COMPARERS = {"alfworld": _household, "arm": _arm}
