"""Questions over REST: one still waiting for its answer."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class QuestionPending(BaseModel):
    """A question still waiting for its answer: ask again with ``GET /api/questions/{question_id}?wait=S``."""

    index: int
    question_id: int
    pending: Literal[True] = True
    episode_id: str | None = Field(None, description="With a new open episode waiting for its first observation.")
