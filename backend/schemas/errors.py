"""The body of every error answer."""

from __future__ import annotations

from pydantic import BaseModel, Field


class ErrorItem(BaseModel):
    loc: list[str | int] = Field(description="Where the problem is: body, query or path, then the field.")
    msg: str
    type: str = Field(description="The kind of problem, as pydantic names it (missing, extra_forbidden, ...).")


class ErrorBody(BaseModel):
    """Every error answer (4xx and 5xx): what is wrong in one sentence and, for a 422, each problem found."""

    detail: str
    errors: list[ErrorItem] = []
    question_id: int | None = Field(
        None, description="With a 409 while the episode waits for the answer to a question: that question."
    )
