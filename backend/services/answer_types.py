"""What answering a pending question is made of, shared by the episodes' answers and the question desk."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel
from sqlalchemy import Connection

from askloop.backend.store.questions import QuestionRow


@dataclass(frozen=True)
class PendingQuestion:
    """An ``ask:`` turn stored as a question: the turn ``index`` is completed when its answer arrives."""

    episode_row_id: int
    index: int
    question_id: int


@dataclass(frozen=True)
class Reply:
    """Who answers a pending question: a volunteer with ``text``, or the human model (``text`` None)."""

    actor: Literal["volunteer", "model"]
    text: str | None = None
    volunteer: str | None = None
    """The volunteer's anonymous id."""
    photo: bool = False
    """Open world: a photo comes with the observation (the claim stores it)."""
    ending: bool | None = None
    """Open world: the volunteer ends the episode with this reply, saying whether the task was done."""


Answered = tuple[QuestionRow, BaseModel]
"""A pending question and what its answer delivers (a step result, or an open world's ``EpisodeCreated``)."""
Claim = Callable[[Connection, Sequence[Answered]], Sequence[bool]]
"""Marks questions answered in the transaction that stores their turns (or an open world's first observation); says
which were claimed (the others were answered already)."""
ENDINGS = {
    True: "The volunteer ended the episode: the task is done.",
    False: "The volunteer ended the episode: the task is not done.",
}
