"""The researcher's keys to the API: evaluator API keys and volunteers' invitations."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from askloop.backend.core.numbers import INTEGRAL


class KeyCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra={"examples": [{"name": "ci runner"}]})

    name: str = Field(min_length=1, max_length=64, pattern="^[^\x00-\x1f\x7f]*$", description="Who holds the key.")


class KeyPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    created_at: datetime
    revoked_at: datetime | None


class KeyCreated(KeyPublic):
    key: str = Field(description="The key itself, shown this once: send it as Authorization: Bearer <key>.")


class InvitationCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra={"examples": [{"max_uses": 20}]})

    max_uses: Annotated[int, Field(ge=1, le=1_000_000), *INTEGRAL] | None = Field(
        None, description="How many volunteers may join with it."
    )


class InvitationPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    max_uses: int | None
    uses: int
    created_at: datetime


class InvitationCreated(InvitationPublic):
    code: str
    link: str = Field(description="The volunteer page with the invitation, relative to the server's address.")
