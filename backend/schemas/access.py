"""The researcher's keys to the API: evaluator API keys and volunteers' invitations."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated
from urllib.parse import urlsplit

from pydantic import AfterValidator, AwareDatetime, BaseModel, ConfigDict, Field, model_validator

from askloop.backend.core.numbers import INTEGRAL

Quota = Annotated[int, Field(ge=0, le=1_000_000), *INTEGRAL]


class KeyQuotas(BaseModel):
    """What one evaluator key may hold at once, and start: beyond a quota the request is a 429 naming it, with
    ``Retry-After``. A quota left out (or null) is the server's (``ASKLOOP_QUOTA_<NAME>``)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    live_episodes: Quota | None = Field(
        None, description="Its own episodes (not a run's) running at once: those with a turn in the last 10 minutes."
    )
    live_arm_episodes: Quota | None = Field(None, description="Of those, arm episodes.")
    queued_run_items: Quota | None = Field(None, description="Episodes waiting in its runs, a new run's included.")
    runs_at_once: Quota | None = Field(None, description="Its runs not yet ended (queued, running or paused).")
    episodes_per_minute: Quota | None = Field(None, description="Episodes it creates in any minute.")


class KeyCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={"examples": [{"name": "ci runner"}, {"name": "student", "quotas": {"live_episodes": 5}}]},
    )

    name: str = Field(min_length=1, max_length=64, pattern="^[^\x00-\x1f\x7f]*$", description="Who holds the key.")
    quotas: KeyQuotas = Field(default_factory=KeyQuotas, description="The key's own quotas; the server's otherwise.")


class KeyUpdate(BaseModel):
    model_config = ConfigDict(
        extra="forbid", strict=True, json_schema_extra={"examples": [{"quotas": {"runs_at_once": 2}}]}
    )

    quotas: KeyQuotas = Field(
        description="The quotas to set: each one given replaces the key's, null gives it the server's again; those "
        "left out stay as they are."
    )


class KeyPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    created_at: datetime
    revoked_at: datetime | None
    quotas: dict[str, int] = Field(description="Every quota of the key as it stands: its own, else the server's.")


class KeyCreated(KeyPublic):
    key: str = Field(description="The key itself, shown this once: send it as Authorization: Bearer <key>.")


RunRef = Annotated[str, Field(min_length=1, max_length=32, pattern="^[0-9a-zA-Z_-]+$")]
MAX_URL = 2000
Share = Annotated[float, Field(ge=0, le=1)]


class PracticeRound(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, populate_by_name=True)

    questions: Annotated[int, Field(ge=1, le=20), *INTEGRAL] = Field(
        description="How many practice questions a volunteer answers before any real one."
    )
    pass_share: Share = Field(
        alias="pass", description="The share answered right (to two decimals: 0.67 is two of three) that admits them."
    )


def _web_address(url: str | None) -> str | None:
    """An http or https URL with a host, as given; ValueError otherwise."""
    if url is None:
        return None
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc or any(c.isspace() or ord(c) < 32 for c in url):
        raise ValueError("must be an http:// or https:// URL with a host, without spaces")
    return url


WebAddress = Annotated[str, Field(max_length=MAX_URL), AfterValidator(_web_address)]
LATEST_EXPIRY = datetime(9000, 1, 1, tzinfo=UTC)


def _storable_expiry(expires_at: datetime) -> datetime:
    """An expiry every database stores in UTC (the year 9999 less a zone's hours is not a date)."""
    if expires_at >= LATEST_EXPIRY:
        raise ValueError("must be before the year 9000")
    return expires_at


class InvitationCreate(BaseModel):
    """A study's invitation: who may join with it, for how long, what they are offered, how they are screened, and
    where they go at the end."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {
                    "max_uses": 20,
                    "questions_per_volunteer": 10,
                    "completion_url": "https://app.prolific.com/submissions/complete?cc=C1A2B3C4",
                },
                {"max_uses": 20, "practice": {"questions": 3, "pass": 0.67}, "gold_rate": 0.1, "pause_below": 0.5},
            ]
        },
    )

    runs: list[RunRef] = Field(
        default_factory=list,
        max_length=100,
        description="The study: volunteers who join with it are offered only these runs' questions and open-world "
        "episodes; none: any question.",
    )
    max_uses: Annotated[int, Field(ge=1, le=1_000_000), *INTEGRAL] | None = Field(
        None, description="How many volunteers may join with it."
    )
    expires_at: Annotated[AwareDatetime, Field(strict=False), AfterValidator(_storable_expiry)] | None = Field(
        None, description="ISO 8601 with its zone: after it nobody joins, and the study is over for those who did."
    )
    questions_per_volunteer: Annotated[int, Field(ge=1, le=1_000_000), *INTEGRAL] | None = Field(
        None, description="The quota: after this many answers a volunteer is offered nothing more and may finish."
    )
    completion_url: WebAddress | None = Field(
        None, description="The Finish link of a volunteer who is done (Prolific: .../submissions/complete?cc=CODE)."
    )
    screened_out_url: WebAddress | None = Field(None, description="Where a volunteer the study screens out is sent.")
    practice: PracticeRound | None = Field(
        None, description="A practice round before any real question: failing it screens the volunteer out."
    )
    gold_rate: Share = Field(
        0.0,
        description="About this share of a volunteer's questions are gold ones (a known answer, reaching no agent).",
    )
    pause_below: Share | None = Field(
        None, description="Pause a volunteer whose gold accuracy is below this, after 5 gold answers (needs gold_rate)."
    )

    @model_validator(mode="after")
    def _pause_needs_gold(self) -> InvitationCreate:
        if self.pause_below is not None and not self.gold_rate:
            raise ValueError("pause_below needs gold_rate above 0: it reads the volunteer's gold accuracy")
        return self


class InvitationPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    runs: list[str]
    max_uses: int | None
    uses: int = Field(description="How many volunteers joined with it.")
    expires_at: datetime | None
    questions_per_volunteer: int | None
    completion_url: str | None
    screened_out_url: str | None
    created_at: datetime
    revoked_at: datetime | None
    revoked: bool
    expired: bool
    practice: PracticeRound | None = None
    gold_rate: float = 0.0
    pause_below: float | None = None


class InvitationCreated(InvitationPublic):
    code: str
    link: str = Field(
        description="The volunteer page with the invitation, relative to the server's address; a participant pool "
        "adds its own parameters (PROLIFIC_PID, STUDY_ID, SESSION_ID, or external_id)."
    )
