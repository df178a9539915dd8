"""Which episodes a researcher selects: the query parameters the review table and the exports share.

``store.filters.apply`` turns them into the conditions of a statement.
"""

from __future__ import annotations

from datetime import date
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, Field, StringConstraints

MIN_SEARCH = 3
"""Characters a dialogue search needs: both trigram indexes find nothing shorter."""


def _iso_day(value: Any) -> Any:
    """A day only as ``YYYY-MM-DD`` (pydantic would also read a number as seconds since 1970)."""
    if not isinstance(value, date) and not (
        isinstance(value, str) and len(value) == 10 and value[4] == value[7] == "-"
    ):
        raise ValueError("a day is written YYYY-MM-DD")
    return value


Day = Annotated[date, BeforeValidator(_iso_day)]
Name = Annotated[str, StringConstraints(min_length=1, max_length=64, pattern="^[^\x00-\x1f\x7f]*$")]
Search = Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=MIN_SEARCH, max_length=200, pattern="^[^\x00-\x1f\x7f]*$")
]


class EpisodeFilters(BaseModel):
    """Which episodes: every filter given must hold (none given: every episode).

    As query parameters (``Annotated[EpisodeFilters, Query()]``) beside a route's others; the app refuses unknown ones.
    """

    env: Literal["alfworld", "arm", "open"] | None = Field(None, description="The world.")
    variant: Literal["standard", "ambiguous", "multiround", "task1", "task2", "task3"] | None = Field(
        None, description="The household world's variant, or the arm's task."
    )
    split: Literal["train", "id", "ood"] | None = Field(None, description="The household world's split.")
    agent: Name | None = Field(None, description="The agent's name, exactly.")
    answerer: Literal["model", "llm_model", "volunteer", "volunteer_then_model"] | None = Field(
        None, description="Who answers the episode's questions."
    )
    outcome: Literal["won", "lost", "truncated", "running"] | None = Field(
        None, description="How the episode ended, or ``running`` for one that has not."
    )
    run: Name | None = Field(None, description="The evaluation run it was played in (its id).")
    volunteer: Name | None = Field(None, description="A volunteer who answered one of its questions (anonymous id).")
    date_from: Day | None = Field(None, description="Created on this day (UTC) or later.")
    date_to: Day | None = Field(None, description="Created on this day (UTC) or earlier.")
    text: Search | None = Field(
        None,
        description=f"Text (at least {MIN_SEARCH} characters, any case) in a turn of its dialogue: what the agent said "
        "or the reply it got.",
    )
