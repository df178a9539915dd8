"""A volunteer's answer as it comes to the question desk, and how its delivery is claimed with the turn it completes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Protocol

from sqlalchemy import Connection

from askloop.backend.models import utcnow
from askloop.backend.services.answer_types import Answered, Claim, Reply
from askloop.backend.services.volunteer_messages import (
    Refused,
)
from askloop.backend.store import open_world as open_store
from askloop.backend.store import questions as question_store


class Who(Protocol):
    """A volunteer, connected or not."""

    @property
    def volunteer_id(self) -> int: ...

    @property
    def anonymous_id(self) -> str: ...


@dataclass(frozen=True)
class VolunteerRef:
    """A volunteer known by their session, without a socket (an upload over HTTP)."""

    volunteer_id: int
    anonymous_id: str


@dataclass(frozen=True)
class Photo:
    """A photo sent with what a volunteer sees, already checked (``photos.check_photo``)."""

    media_type: str
    data: bytes


@dataclass(frozen=True)
class VolunteerAnswer:
    """A volunteer's answer as it came (or, in the open world, what they see, or their ending of the episode)."""

    who: Who
    question_id: int
    text: str
    photo: Photo | None = None
    ending: bool | None = None
    came_at: datetime = field(default_factory=utcnow)

    @property
    def key(self) -> tuple[int, int]:
        return self.who.volunteer_id, self.question_id

    def reply(self) -> Reply:
        return Reply("volunteer", self.text, self.who.anonymous_id, photo=self.photo is not None, ending=self.ending)

    def row(self, offered: question_store.Answering) -> dict[str, Any]:
        """Its ``answers`` row, but for whether it is late."""
        seconds = (self.came_at - offered.offer.offered_at).total_seconds()
        return {
            "question_id": self.question_id,
            "volunteer_id": self.who.volunteer_id,
            "text": self.text,
            "seconds_to_answer": seconds,
        }


@dataclass(frozen=True)
class Delivering:
    """An answer on its way to its question, under the lease its volunteer holds."""

    offered: question_store.Answering
    answer: VolunteerAnswer


def refusal_of(answer: VolunteerAnswer, offered: question_store.Answering | None) -> Refused | None:
    """Why an answer is refused outright, if it is: nothing of it is stored."""
    if offered is None:
        return Refused(detail=f"question {answer.question_id} was not offered to you")
    if answer.photo is not None and offered.question.kind == "question":
        return Refused(detail="a photo goes with what you see after a step, not with an answer")
    return None


def claim_for(volunteers: dict[int, Delivering]) -> Claim:
    """The claim of answered questions: the volunteers' answers (by question id), or the human model's for the
    others. In the open world whoever answers holds the episode, and their photo is stored with the turn."""

    def claim(connection: Connection, answered: Sequence[Answered]) -> list[bool]:
        claims = []
        for question, result in answered:
            if (delivering := volunteers.get(question.id)) is not None:
                offer_id, row = delivering.offered.offer.id, delivering.answer.row(delivering.offered)
                claims.append(question_store.AnswerClaim(question.id, result.model_dump(), offer_id, row))
            else:
                claims.append(question_store.AnswerClaim(question.id, result.model_dump()))
        claimed = question_store.claim(connection, claims)
        for (question, _), taken in zip(answered, claimed, strict=True):
            if taken and question.sticky and (delivering := volunteers.get(question.id)) is not None:
                volunteer_id = delivering.answer.who.volunteer_id
                open_store.take_hold(connection, question.episode_id, volunteer_id)
                if (photo := delivering.answer.photo) is not None:
                    open_store.add_photo(
                        connection,
                        episode_id=question.episode_id,
                        index=question.index,
                        volunteer_id=volunteer_id,
                        media_type=photo.media_type,
                        data=photo.data,
                    )
        return claimed

    return claim
