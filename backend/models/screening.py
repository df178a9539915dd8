"""The screening of volunteers: an invitation's practice round and gold questions, and what each of its volunteers
made of them. Screening questions are built from seeded rooms, never from an agent's episode, and reach no agent."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column

from askloop.backend.models.base import Base, UTCDateTime, utcnow


class InvitationScreening(Base):
    """How an invitation screens and checks its volunteers."""

    __tablename__ = "invitation_screening"

    invitation_id: Mapped[int] = mapped_column(ForeignKey("invitations.id", ondelete="CASCADE"), primary_key=True)
    practice_questions: Mapped[int] = mapped_column(Integer, default=0)
    """How many practice questions a volunteer answers before any real one (0: no practice round)."""
    practice_pass: Mapped[float] = mapped_column(Float, default=0.0)
    """The share of them answered right that admits a volunteer."""
    gold_rate: Mapped[float] = mapped_column(Float, default=0.0)
    """The chance that the next question a volunteer is given is a gold one (with a known answer)."""
    pause_below: Mapped[float | None] = mapped_column(Float, nullable=True)
    """A volunteer whose gold accuracy falls below it (after ``MIN_GOLD`` gold answers) is paused; never if None."""


class VolunteerScreening(Base):
    """Where a volunteer stands in their invitation's screening."""

    __tablename__ = "volunteer_screening"

    volunteer_id: Mapped[int] = mapped_column(ForeignKey("volunteers.id", ondelete="CASCADE"), primary_key=True)
    practice: Mapped[str | None] = mapped_column(String(8), nullable=True)
    """``passed`` or ``failed``, once the practice round is over."""
    gold_draws: Mapped[int] = mapped_column(Integer, default=0)
    """How many times it was drawn whether their next question is a gold one (each draw is seeded by its number)."""
    pause_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    """Why they were paused automatically (their gold accuracy), for the researcher."""


_ITEM_OPEN = text("ended IS NULL")


class ScreeningItem(Base):
    """A practice or gold question given to one volunteer: its room, what they were shown, and their answer."""

    __tablename__ = "screening_items"
    __table_args__ = (
        UniqueConstraint("volunteer_id", "stage", "number", name="uq_screening_item_number"),
        Index(  # one open screening question per volunteer
            "uq_screening_open_volunteer",
            "volunteer_id",
            unique=True,
            sqlite_where=_ITEM_OPEN,
            postgresql_where=_ITEM_OPEN,
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    volunteer_id: Mapped[int] = mapped_column(ForeignKey("volunteers.id", ondelete="CASCADE"), index=True)
    stage: Mapped[str] = mapped_column(String(8))
    """``practice`` or ``gold``."""
    number: Mapped[int] = mapped_column(Integer)
    """Its place among the volunteer's questions of its stage, from 0 (it seeds the room)."""
    env: Mapped[str] = mapped_column(String(32))
    seed: Mapped[int] = mapped_column(BigInteger)
    task: Mapped[str] = mapped_column(Text)
    dialogue: Mapped[list[dict[str, str]]] = mapped_column(JSON)
    question: Mapped[str] = mapped_column(Text)
    briefing: Mapped[str] = mapped_column(Text)
    reference: Mapped[str] = mapped_column(Text)
    """The known answer: the human model's, from the same facts."""
    answer: Mapped[str | None] = mapped_column(Text, nullable=True)
    correct: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    """The answer agrees with the known answer (the automatic score); a skip or an unscorable answer is wrong."""
    ended: Mapped[str | None] = mapped_column(String(16), nullable=True)
    """``answered``, ``skipped``, or ``withdrawn`` (unanswered when the volunteer's part in the study was over); None
    while it is the volunteer's to answer."""
    offered_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    answered_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
