"""What the review pages read: a page of the episodes table, and one episode with everything behind its turns.

The table pages by key (keyset paging): a page is the episodes just after (or, going back, just
before) a cursor, the key of the last (first) episode of the page before, in an order an index
reads directly: the sort column, then the time created, then the id. So a page reads only its own
rows however deep it is, and one row more than the page tells whether another follows; the table
never counts the matching episodes, which for a broad filter or a common text would read them all.
"""

from __future__ import annotations

import base64
import binascii
import json
from contextlib import suppress
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy.orm import InstrumentedAttribute, Session

from askloop.backend.models import Episode, Question
from askloop.backend.schemas.filters import EpisodeFilters
from askloop.backend.schemas.review import AnswerRow, EpisodeRow, QuestionRow, ReviewTurn
from askloop.backend.services import volunteer_review
from askloop.backend.store import review as review_store
from askloop.backend.store.review import Sort, key_columns
from askloop.sim.errors import AskloopError

FINITE = 1e300
"""Beyond this a cursor's number is not one the table wrote."""


class BadCursor(AskloopError, ValueError):
    """A cursor this table did not write, or wrote for another order."""

    status = 422


@dataclass(frozen=True)
class Cursor:
    """Where a page starts: just after an episode's key in the table's order, or (``backward``) just before it."""

    sort: Sort
    descending: bool
    backward: bool
    key: tuple[Any, ...]
    """The episode's values of ``key_columns(sort)``."""

    def token(self) -> str:
        """The cursor as an opaque url-safe string."""
        key = [value.isoformat() if isinstance(value, datetime) else value for value in self.key]
        text = json.dumps([self.sort, self.descending, self.backward, key], separators=(",", ":"))
        return base64.urlsafe_b64encode(text.encode()).decode().rstrip("=")

    @classmethod
    def read(cls, token: str, sort: Sort, descending: bool) -> Cursor:
        """The cursor ``token`` writes, for the table sorted by ``sort`` in that direction (else ``BadCursor``)."""
        try:
            written = json.loads(base64.urlsafe_b64decode(token + "=" * (-len(token) % 4)))
        except (binascii.Error, UnicodeDecodeError, ValueError) as error:
            raise BadCursor("the cursor is not one this table gave") from error
        if not (isinstance(written, list) and len(written) == 4 and isinstance(written[3], list)):
            raise BadCursor("the cursor is not one this table gave")
        if written[:2] != [sort, descending] or not isinstance(written[2], bool):
            raise BadCursor("the cursor belongs to another order of the table: start again from the first page")
        columns = key_columns(sort)
        if len(written[3]) != len(columns):
            raise BadCursor("the cursor is not one this table gave")
        return cls(sort, descending, written[2], tuple(map(_key_value, columns, written[3])))


EARLIEST = datetime.min.replace(tzinfo=UTC) + timedelta(days=1)
LATEST = datetime.max.replace(tzinfo=UTC) - timedelta(days=1)
"""A cursor's times lie between these: whatever their time zone, a date of the calendar in UTC too."""


def _key_value(column: InstrumentedAttribute[Any], value: Any) -> Any:
    """A cursor's value of ``column``, checked to be of its type and one both databases compare."""
    kind = column.type.python_type
    if value is None and column.nullable:
        return None
    if kind is datetime and isinstance(value, str):
        with suppress(ValueError):
            moment = datetime.fromisoformat(value)
            if moment.tzinfo is not None and EARLIEST < moment < LATEST:
                return moment
    elif isinstance(value, bool):
        pass
    elif kind is float and isinstance(value, int | float) and abs(value) < FINITE:
        return float(value)
    elif kind in (int, str) and isinstance(value, kind) and _storable(value):
        return value
    raise BadCursor(f"the cursor's {column.key} is not one this table gave")


def _storable(value: int | str) -> bool:
    """Within SQLite's integers, or free of the NUL that PostgreSQL's text refuses."""
    return abs(value) < 2**63 if isinstance(value, int) else "\x00" not in value


@dataclass(frozen=True)
class EpisodesPage:
    rows: list[EpisodeRow]
    next: Cursor | None
    """The page after this one, if another follows."""
    previous: Cursor | None
    """The page before this one, unless this is the first."""


def episodes_page(
    session: Session,
    filters: EpisodeFilters,
    *,
    sort: Sort = "created",
    descending: bool = True,
    limit: int,
    cursor: Cursor | None = None,
) -> EpisodesPage:
    """A page of the episodes ``filters`` select, in the order asked (ties by time created, then id, alike), from ``cursor``."""
    backward = cursor is not None and cursor.backward
    columns = key_columns(sort)
    reading_descending = descending != backward  # a page before the cursor is read in the other direction
    found = review_store.table_lines(
        session,
        filters,
        sort=sort,
        descending=reading_descending,
        after=None if cursor is None else cursor.key,
        limit=limit + 1,
    )
    more, found = len(found) > limit, found[:limit]
    if backward:
        found.reverse()
    rows = [EpisodeRow(**{**row._asdict(), "id": row.public_id}) for row in found]
    keys = [tuple(getattr(row, column.key) for column in columns) for row in found]
    if not keys:
        return EpisodesPage(rows, None, None)
    return EpisodesPage(
        rows,
        next=Cursor(sort, descending, False, keys[-1]) if more or backward else None,
        previous=Cursor(sort, descending, True, keys[0]) if (more if backward else cursor is not None) else None,
    )


@dataclass(frozen=True)
class ReviewEpisode:
    episode: Episode
    turns: list[ReviewTurn]
    pending: QuestionRow | None
    """A question still waiting for its answer (it is not a turn yet)."""
    pending_text: str | None


def review_episode(session: Session, episode_id: int) -> ReviewEpisode | None:
    """The episode with, beside each question, the facts its answerer read and every volunteer's answer with its
    automatic score and mark; None if there is none."""
    stored = review_store.episode_for_review(session, episode_id)
    if stored is None:
        return None
    episode, turns = stored.episode, stored.turns
    questions = {q.index: q for q in stored.questions}
    answers: dict[int, list[AnswerRow]] = {}
    for answer in volunteer_review.answers(session, episode=episode.public_id):
        answers.setdefault(answer.question_id, []).append(
            AnswerRow(
                answer.id,
                answer.volunteer,
                answer.display_name,
                answer.text,
                answer.seconds_to_answer,
                answer.late,
                answer.created_at,
                answer.auto,
                answer.reference,
                answer.verdict,
                answer.note,
                answer.marked_by,
                answer.marked_at,
            )
        )

    def question_row(question: Question) -> QuestionRow:
        return QuestionRow(
            question.id,
            question.briefing,
            question.status,
            question.created_at,
            question.answered_at,
            answers.get(question.id, []),
        )

    turned = {turn.index for turn in turns}
    # an open episode's first look, once seen, is no turn and not pending
    pending = next((q for i, q in sorted(questions.items()) if i not in turned and q.status == "pending"), None)
    return ReviewEpisode(
        episode=episode,
        turns=[
            ReviewTurn(
                turn.index,
                turn.kind,
                turn.text,
                turn.reply,
                turn.actor,
                turn.volunteer,
                turn.reward,
                turn.created_at,
                turn.replied_at,
                turn.facts or (questions[turn.index].briefing if turn.index in questions else None),
                question_row(questions[turn.index]) if turn.index in questions else None,
            )
            for turn in turns
        ],
        pending=None if pending is None else question_row(pending),
        pending_text=None if pending is None else pending.text,
    )
