"""Typed SQLAlchemy models: episodes and their turns, the model calls behind them, volunteers and their questions,
evaluator keys, review sessions and invitations (the screening of volunteers is in ``models.screening``)."""

from __future__ import annotations

import secrets
from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from askloop.backend.models.base import Base, UTCDateTime, utcnow


def new_public_id() -> str:
    """An episode's public id: 96 random bits, url-safe (16 characters), not starting with "-" (which a spreadsheet
    reads as a formula, and a command line as an option)."""
    while (public_id := secrets.token_urlsafe(12)).startswith("-"):
        pass
    return public_id


class ApiKey(Base):
    """An evaluator's API key; only its SHA-256 is stored."""

    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64))
    key_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    quotas: Mapped[dict[str, int] | None] = mapped_column(JSON, nullable=True)
    """The researcher's quotas for this key, by name (``schemas.access.KeyQuotas``); the others are the settings'."""


class ModelEndpoint(Base):
    """A model endpoint the researcher registered: the server calls only these for an evaluator, named by ``name``."""

    __tablename__ = "model_endpoints"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    base_url: Mapped[str] = mapped_column(String(2000))
    model: Mapped[str] = mapped_column(String(200))
    api_key_env: Mapped[str | None] = mapped_column(String(128), nullable=True)
    """The environment variable holding its API key, read by the server (never the key itself)."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class ReviewSession(Base):
    """A researcher signed in on the review pages: only its cookie's SHA-256 is stored; signing out deletes it."""

    __tablename__ = "review_sessions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    cookie_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime)


class Invitation(Base):
    """A link by which volunteers join a study; only its code's SHA-256 is stored."""

    __tablename__ = "invitations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    code_hash: Mapped[str] = mapped_column(String(64), unique=True)
    max_uses: Mapped[int | None] = mapped_column(Integer, nullable=True)
    """How many volunteers may join with it; any number if None."""
    uses: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    """After it nobody joins with it, and the study is over for those who did."""
    questions_per_volunteer: Mapped[int | None] = mapped_column(Integer, nullable=True)
    """The quota: a volunteer who joined with it is offered nothing after this many delivered answers."""
    completion_url: Mapped[str | None] = mapped_column(String(2000), nullable=True)
    """Where the page's "Finish" link goes once the volunteer is done (a participant pool's completion code)."""
    screened_out_url: Mapped[str | None] = mapped_column(String(2000), nullable=True)
    """Where a volunteer the study screens out is sent."""
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    """Revoked: nobody joins with it, and its volunteers are offered nothing more."""


class InvitationRun(Base):
    """A run of an invitation's study: its volunteers are offered only the questions of its runs' episodes."""

    __tablename__ = "invitation_runs"

    invitation_id: Mapped[int] = mapped_column(ForeignKey("invitations.id", ondelete="CASCADE"), primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True, index=True)


class Episode(Base):
    __tablename__ = "episodes"
    __table_args__ = tuple(  # the review table: each filter and sort in its order, newest first (migrations 0009, 0010)
        Index(f"ix_episodes_{name}_created_at", name, "created_at")
        for name in ("env", "agent", "answerer", "outcome", "total_reward", "run_id")
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    public_id: Mapped[str] = mapped_column(String(32), unique=True, default=new_public_id)
    """The id the API shows: random, so that nobody can guess another's episode."""
    owner_key_id: Mapped[int | None] = mapped_column(ForeignKey("api_keys.id"), nullable=True, index=True)
    """The evaluator key that created the episode; None for the researcher's (and the CLI's)."""
    env: Mapped[str] = mapped_column(String(32), index=True)
    seed: Mapped[int] = mapped_column(BigInteger)
    """Up to 2**31 - 1 when the creator chose it; 53 random bits when the server did (too many to search)."""
    seed_chosen: Mapped[bool] = mapped_column(Boolean, default=False)
    """The creator chose the seed (then it may see it again); a seed the server chose is shown only to researchers."""
    task: Mapped[str] = mapped_column(Text)
    observation: Mapped[str] = mapped_column(Text)
    """The first observation, as the agent received it."""
    config: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    """Everything the world was built from (dialect, variant, layout, task parameters...)."""
    public_settings: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    """What anyone may read of ``config``, fixed when the episode is created (a custom room's layout is not in it)."""
    answerer: Mapped[str] = mapped_column(String(32))
    """``model``, ``llm_model``, ``volunteer`` or ``volunteer_then_model``."""
    agent: Mapped[str | None] = mapped_column(String(64), nullable=True)
    agent_config: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    """Everything that determines the agent's turns (temperature, seed, stop, step limit...), minus secrets."""
    task_type: Mapped[str | None] = mapped_column(String(40), nullable=True)
    """The household task's ALFWorld type (``pick_and_place_simple``, ...; the first task in Multiround)."""
    status: Mapped[str] = mapped_column(String(16), index=True, default="running")
    outcome: Mapped[str | None] = mapped_column(String(16), nullable=True)
    total_reward: Mapped[float] = mapped_column(Float, default=0.0)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    run_id: Mapped[str | None] = mapped_column(
        ForeignKey("runs.id", ondelete="SET NULL", name="fk_episodes_run_id_runs"), nullable=True
    )
    """The evaluation run that played this episode, if any."""

    turns: Mapped[list[Turn]] = relationship(
        back_populates="episode", order_by="Turn.index", lazy="raise", cascade="all, delete-orphan"
    )


class Turn(Base):
    __tablename__ = "turns"
    __table_args__ = (UniqueConstraint("episode_id", "index", name="uq_turn_episode_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[int] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"), index=True)
    index: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(8))
    """``think``, ``ask`` or ``act``."""
    text: Mapped[str] = mapped_column(Text)
    reply: Mapped[str] = mapped_column(Text)
    actor: Mapped[str] = mapped_column(String(16))
    """Who produced the reply: ``env``, ``model`` (the human model) or ``volunteer``."""
    volunteer: Mapped[str | None] = mapped_column(String(32), nullable=True, index=True)
    """The anonymous id of the volunteer who answered, when ``actor`` is ``volunteer``."""
    reward: Mapped[float] = mapped_column(Float, default=0.0)
    facts: Mapped[str | None] = mapped_column(Text, nullable=True)
    """For an ``ask`` turn: the privileged facts the answerer read when it was asked (researchers only)."""
    motion: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True, deferred=True, deferred_raiseload=True)
    """The arm's recorded physical motion during this turn (compact, see ``sim.arm.motion``); loaded only when asked."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    replied_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)

    episode: Mapped[Episode] = relationship(back_populates="turns", lazy="raise")


class LLMCall(Base):
    """One model call behind a turn: the agent's (its turn's text) or the LLM human model's (its answer)."""

    __tablename__ = "llm_calls"
    __table_args__ = (UniqueConstraint("episode_id", "index", "number", name="uq_llm_call_turn_number"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[int] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"), index=True)
    index: Mapped[int] = mapped_column(Integer)
    """The index of the turn the call belongs to."""
    number: Mapped[int] = mapped_column(Integer)
    """The call's place among its turn's calls, from 0."""
    role: Mapped[str] = mapped_column(String(16))
    """``agent`` or ``answerer``."""
    kind: Mapped[str] = mapped_column(String(16))
    """``chat`` or ``completions``."""
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    """Everything sent but the prompt: model, temperature, seed, stop, max_tokens..."""
    prompt: Mapped[list[Any]] = mapped_column(JSON)
    """Exactly what the model was given: chat messages, or completion prompts."""
    reply: Mapped[str] = mapped_column(Text)
    finish_reason: Mapped[str | None] = mapped_column(String(32), nullable=True)
    """Why the reply ended, as the server said: ``stop``, or ``length`` when it was cut at ``max_tokens``."""
    tokens_in: Mapped[int | None] = mapped_column(Integer, nullable=True)
    tokens_out: Mapped[int | None] = mapped_column(Integer, nullable=True)
    latency_s: Mapped[float] = mapped_column(Float)
    retries: Mapped[int] = mapped_column(Integer)
    errors: Mapped[list[str]] = mapped_column(JSON)
    """The failures that were retried, in order."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


# Volunteers answering agents' questions (issue 7). A question is an ``ask:`` turn waiting for its
# answer; it becomes a turn when the answer arrives. Offers are the leases by which one volunteer
# at a time holds a question; answers keep everything a volunteer typed, delivered or not.


class Volunteer(Base):
    __tablename__ = "volunteers"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    anonymous_id: Mapped[str] = mapped_column(String(32), unique=True)
    """What is stored with the turns they answer: random, says nothing about the person."""
    session_hash: Mapped[str] = mapped_column(String(64), unique=True)
    """SHA-256 of the session secret kept by the volunteer's browser."""
    display_name: Mapped[str | None] = mapped_column(String(64), nullable=True)
    consent_version: Mapped[str] = mapped_column(String(32))
    invitation_id: Mapped[int | None] = mapped_column(ForeignKey("invitations.id"), nullable=True)
    """The invitation they joined with (None when a researcher registered them)."""
    external_ids: Mapped[dict[str, str] | None] = mapped_column(JSON, nullable=True)
    """A participant pool's ids of them from the invitation link (``PROLIFIC_PID``...): researchers only."""
    consented_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    paused: Mapped[bool] = mapped_column(default=False, server_default=text("false"))
    """Set by a researcher: no question is offered to them until it is cleared."""


class VolunteerConnection(Base):
    __tablename__ = "volunteer_connections"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    volunteer_id: Mapped[int] = mapped_column(ForeignKey("volunteers.id", ondelete="CASCADE"), index=True)
    connected_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    disconnected_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    server_key: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    """The advisory lock its server process holds (PostgreSQL): while it is held, the process lives."""


_FALSE = text("false")


_PENDING = text("status = 'pending'")


class Question(Base):
    __tablename__ = "questions"
    __table_args__ = (
        UniqueConstraint("episode_id", "index", name="uq_question_episode_index"),
        # The questions waiting, oldest first, and by when the human model answers them: a routing round reads a few of
        # them, however many wait (and whether the table's statistics are fresh or not).
        Index("ix_questions_pending", "id", sqlite_where=_PENDING, postgresql_where=_PENDING),
        Index("ix_questions_pending_model_after", "model_after", sqlite_where=_PENDING, postgresql_where=_PENDING),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[int] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"), index=True)
    index: Mapped[int] = mapped_column(Integer)
    """The index of the turn this question becomes."""
    text: Mapped[str] = mapped_column(Text)
    """The agent's turn as typed (``ask: ...``)."""
    briefing: Mapped[str] = mapped_column(Text)
    """What the answerer needs and the agent never sees (the room's true placement of objects...)."""
    status: Mapped[str] = mapped_column(String(16), index=True, default="pending")
    """``pending``, ``answered``, or ``withdrawn`` (its run was cancelled while it waited: offered to nobody again)."""
    model_after: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    """When the human model answers instead (``volunteer_then_model``); never if None."""
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    """The step result the evaluator receives, once answered."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    answered_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    kind: Mapped[str] = mapped_column(String(8), default="question", server_default="question")
    """``question``; in the open world also ``look`` (the first observation, index -1) and ``action`` (to carry out)."""
    sticky: Mapped[bool] = mapped_column(default=False, server_default=_FALSE)
    """Offered only to the volunteer who holds the episode (``EpisodeHold``), once someone does: the open world."""


_OPEN = text("ended IS NULL")


class Offer(Base):
    __tablename__ = "offers"
    __table_args__ = (  # one holder per question, one question per holder, even with several server processes
        Index("uq_offer_open_question", "question_id", unique=True, sqlite_where=_OPEN, postgresql_where=_OPEN),
        Index("uq_offer_open_volunteer", "volunteer_id", unique=True, sqlite_where=_OPEN, postgresql_where=_OPEN),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    question_id: Mapped[int] = mapped_column(ForeignKey("questions.id", ondelete="CASCADE"), index=True)
    volunteer_id: Mapped[int] = mapped_column(ForeignKey("volunteers.id", ondelete="CASCADE"), index=True)
    offered_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    lease_until: Mapped[datetime] = mapped_column(UTCDateTime)
    left_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    """When the holder's connection closed; the lease then ends after a short grace unless they come back."""
    ended: Mapped[str | None] = mapped_column(String(16), nullable=True, index=True)
    """``answered``, ``skipped``, ``expired``, ``disconnected`` or ``withdrawn`` (its run was cancelled); None while the
    lease is held."""
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class Answer(Base):
    __tablename__ = "answers"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    question_id: Mapped[int] = mapped_column(ForeignKey("questions.id", ondelete="CASCADE"), index=True)
    volunteer_id: Mapped[int] = mapped_column(ForeignKey("volunteers.id", ondelete="CASCADE"), index=True)
    text: Mapped[str] = mapped_column(Text)
    seconds_to_answer: Mapped[float] = mapped_column(Float)
    """From the question being offered to this volunteer (or asked, if it never was) to the answer."""
    late: Mapped[bool] = mapped_column(default=False)
    """Not delivered: the lease was not theirs (any more) or the question was already answered."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


# Evaluation runs (issue 8). A run is an agent played on rooms x seeds; each (room, seed) is a run
# item, claimed by one worker process at a time under a lease that its heartbeat renews.


class Run(Base):
    __tablename__ = "runs"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    status: Mapped[str] = mapped_column(String(16), index=True, default="queued")
    """``queued``, ``running``, ``paused`` (it starts no new episode), ``done``, ``failed`` or ``cancelled``."""
    max_active: Mapped[int | None] = mapped_column(Integer, nullable=True)
    """A run with people: the most episodes it plays at once (None: as many as volunteers are connected)."""
    agent_name: Mapped[str] = mapped_column(String(64))
    agent_config: Mapped[dict[str, Any]] = mapped_column(JSON)
    """Everything that determines the agent's turns, minus secrets (an API key's variable name, never its value)."""
    agent_options: Mapped[dict[str, Any]] = mapped_column(JSON)
    """The options the agent is built with for each episode (the request's, with the episode's settings)."""
    episode: Mapped[dict[str, Any]] = mapped_column(JSON)
    """The body of ``POST /api/episodes`` each episode is created with, minus its seed."""
    rooms: Mapped[list[int]] = mapped_column(JSON)
    seeds: Mapped[list[int]] = mapped_column(JSON)
    examples_sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    code_version: Mapped[str] = mapped_column(String(80))
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    owner_key_id: Mapped[int | None] = mapped_column(ForeignKey("api_keys.id"), nullable=True, index=True)
    """The evaluator key that started the run (None: the researcher); its episodes are that evaluator's."""


class RunItem(Base):
    __tablename__ = "run_items"
    __table_args__ = (UniqueConstraint("run_id", "number", name="uq_run_item_number"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    number: Mapped[int] = mapped_column(Integer)
    room: Mapped[int] = mapped_column(Integer)
    """The world's seed."""
    seed: Mapped[int] = mapped_column(Integer)
    """The agent's seed (its sampling seed, for an LLM agent)."""
    status: Mapped[str] = mapped_column(String(16), index=True, default="queued")
    """``queued``, ``claimed``, ``done``, ``failed`` or ``cancelled``."""
    episode_id: Mapped[int | None] = mapped_column(
        ForeignKey("episodes.id", ondelete="SET NULL"), nullable=True, index=True
    )
    """The episode that played it (the last attempt's)."""
    worker: Mapped[str | None] = mapped_column(String(96), nullable=True)
    lease_until: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


# Review (issue 9): a researcher's mark on a volunteer's answer, and the log of erasures done on request.


class Judgement(Base):
    __tablename__ = "judgements"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    answer_id: Mapped[int] = mapped_column(ForeignKey("answers.id", ondelete="CASCADE"), unique=True)
    verdict: Mapped[str] = mapped_column(String(16))
    """``correct``, ``wrong`` or ``unclear``; overrides the automatic score."""
    note: Mapped[str] = mapped_column(Text, default="")
    judged_by: Mapped[str] = mapped_column(String(64))
    judged_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Erasure(Base):
    __tablename__ = "erasures"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    volunteer: Mapped[str] = mapped_column(String(32), index=True)
    """The anonymous id of the volunteer whose data was erased (kept: it says nothing about the person)."""
    erased_by: Mapped[str] = mapped_column(String(64))
    erased_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    answers: Mapped[int] = mapped_column(Integer)
    """How many of their answers had their text replaced."""
    turns: Mapped[int] = mapped_column(Integer)
    """How many turns they had answered had their reply replaced."""


# The open world (issue 7, item 7): one volunteer holds an episode for its whole life, carrying out
# its actions; what they see may come with a photo.


class EpisodeHold(Base):
    __tablename__ = "episode_holds"
    __table_args__ = (  # one holder per episode, one episode per holder
        Index("uq_hold_open_episode", "episode_id", unique=True, sqlite_where=_OPEN, postgresql_where=_OPEN),
        Index("uq_hold_open_volunteer", "volunteer_id", unique=True, sqlite_where=_OPEN, postgresql_where=_OPEN),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[int] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"), index=True)
    volunteer_id: Mapped[int] = mapped_column(ForeignKey("volunteers.id", ondelete="CASCADE"), index=True)
    taken_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    left_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    """When the holder's connection closed; the episode goes back to others after the grace unless they come back."""
    ended: Mapped[str | None] = mapped_column(String(16), nullable=True)
    """``finished`` (the episode ended) or ``disconnected``; None while held."""
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class Photo(Base):
    __tablename__ = "photos"
    __table_args__ = (UniqueConstraint("episode_id", "index", name="uq_photo_episode_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode_id: Mapped[int] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"), index=True)
    index: Mapped[int] = mapped_column(Integer)
    """The turn whose observation it goes with (-1: the first observation)."""
    volunteer_id: Mapped[int] = mapped_column(ForeignKey("volunteers.id", ondelete="CASCADE"), index=True)
    media_type: Mapped[str] = mapped_column(String(16))
    """``image/jpeg`` or ``image/png``."""
    size: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


# Safe retries (issue 23): the reply to a request sent with an ``Idempotency-Key``, committed with what it reports.


class IdempotentReply(Base):
    """The reply a caller's ``Idempotency-Key`` got: a retry with the same key and body is given it again."""

    __tablename__ = "idempotent_replies"
    __table_args__ = (UniqueConstraint("caller", "key", name="uq_idempotent_reply_caller_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    caller: Mapped[str] = mapped_column(String(32))
    """Whose key it is: ``key:<id>`` for an evaluator's API key, ``researcher`` for the researcher."""
    key: Mapped[str] = mapped_column(String(255))
    fingerprint: Mapped[str] = mapped_column(String(64))
    """The SHA-256 of the request (its method, path and body): the same key with another request is refused."""
    status: Mapped[int] = mapped_column(Integer)
    body: Mapped[str | None] = mapped_column(Text, nullable=True)
    """The reply's JSON; None for a pending question (202), whose reply is read again at each retry."""
    question_id: Mapped[int | None] = mapped_column(ForeignKey("questions.id", ondelete="CASCADE"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime, index=True)


# The screening's tables are in their own module; importing it here puts them on ``Base.metadata`` with the rest.
from askloop.backend.models import screening  # noqa: E402, F401
