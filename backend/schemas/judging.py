"""Researchers review volunteers: their figures, pausing and erasure, and the judgements of their answers."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class VolunteerPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str = Field(description="The volunteer's anonymous id (what their turns carry).")
    display_name: str | None
    answered: int = Field(description="Answers delivered to an agent.")
    skipped: int
    expired: int = Field(description="Offers that lapsed: the lease ran out, the page closed, or another answered.")
    median_seconds_to_answer: float | None
    accuracy: float | None = Field(
        description="Share of their answers that are right: a researcher's mark, else the automatic score."
    )
    consent_version: str
    paused: bool
    invitation_id: int | None = Field(
        description="The invitation they joined with (None: a researcher registered them)."
    )
    external_ids: dict[str, str] | None = Field(
        description="A participant pool's ids of them from the invitation link (PROLIFIC_PID, STUDY_ID, SESSION_ID, "
        "external_id)."
    )
    joined_at: datetime
    first_answer_at: datetime | None
    last_answer_at: datetime | None
    active_seconds: float = Field(description="Seconds they held questions (offered to ended, or to now while held).")
    gold_answered: int = Field(description="Gold questions (with a known answer, reaching no agent) they answered.")
    gold_accuracy: float | None = Field(description="Share of their gold answers that agree with the known answer.")
    pause_reason: str | None = Field(
        description="Why they were paused automatically (until a researcher pauses or resumes them)."
    )


class PauseRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra={"examples": [{"paused": True}]})

    paused: bool = Field(description="True: offer them no question; false: offer them questions again.")


class ErasurePublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    volunteer: str
    erased_by: str
    erased_at: datetime
    answers: int = Field(description="Answers whose text was replaced by the erasure marker.")
    turns: int = Field(description="Turns whose reply was replaced by the erasure marker.")


Auto = Literal["agrees", "disagrees", "not checkable"]
Verdict = Literal["correct", "wrong", "unclear"]


class AnswerPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    question_id: int
    episode_id: str
    index: int = Field(description="The turn the question became.")
    env: str
    volunteer: str
    question: str
    briefing: str = Field(description="The privileged facts the volunteer read.")
    text: str
    seconds_to_answer: float
    late: bool = Field(description="Not delivered to the agent (another had the lease, or it was answered).")
    created_at: datetime
    reference: str = Field(description="The human model's answer to the same question from the same facts.")
    auto: Auto = Field(description="Whether the answer agrees with the human model's, where that can be checked.")
    verdict: Verdict | None = Field(description="A researcher's mark, which overrides the automatic score.")
    note: str
    marked_by: str | None = Field(description="Who made the mark (None: no mark).")
    marked_at: datetime | None


class JudgementRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={"examples": [{"verdict": "correct", "note": "the mug is where the volunteer said"}]},
    )

    verdict: Verdict
    note: str = Field("", max_length=2000, pattern="^[^\x00]*$")


class JudgementPublic(BaseModel):
    answer_id: int
    verdict: Verdict
    note: str
    auto: Auto
    marked_by: str
    marked_at: datetime


class RoomPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    episode_id: str
    right: int
    asked: int
    accuracy: float


class HumanModelTablePublic(BaseModel):
    """The paper's human-model table, on the questions people were asked and researchers marked."""

    model_config = ConfigDict(from_attributes=True)

    env: str
    questions: int = Field(description="Questions per room, at most.")
    rooms: list[RoomPublic]
    mean: float | None
    std: float | None = Field(description="Population standard deviation over rooms, as the paper's.")
    line: str
