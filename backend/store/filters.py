"""The one definition of which episodes a researcher selects, as SQL: the review table and the exports share it.

``apply(statement, filters)`` adds the conditions of an ``EpisodeFilters`` to a statement that selects from
``episodes`` (alone or joined). Every condition has an index
(migrations ``0009`` and ``0010``): the world's variant and split are read from the stored ``config`` with the
same expression the indexes are built on, and the text in the dialogue is searched through a
trigram index of every turn's text and reply (SQLite's FTS5 ``trigram`` tokenizer, PostgreSQL's
``pg_trgm``; SQLite's LIKE, which reads common texts faster, folds the case of ASCII letters only).
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, date, datetime, time, timedelta
from typing import Any, TypeVar

from sqlalchemy import (
    Boolean,
    ColumnElement,
    Select,
    String,
    and_,
    case,
    column,
    func,
    literal_column,
    or_,
    select,
    table,
)
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.orm import Session
from sqlalchemy.sql.compiler import SQLCompiler
from sqlalchemy.sql.visitors import InternalTraversal

from askloop.backend.models import Episode, Turn
from askloop.backend.schemas.filters import EpisodeFilters

SEARCH_TABLE = "turns_search"
"""SQLite's FTS5 index of the turns' text and reply (its shadow tables start with this name too)."""
PER_DATABASE_INDEXES = (
    "ix_episodes_config_variant",
    "ix_episodes_config_task",
    "ix_episodes_config_split",
    "ix_turns_text_trigram",
    "ix_turns_reply_trigram",
)
"""Migration 0009's indexes that are written differently for each database, and so are not in the models."""
DENSE_SEARCH = 2000
"""Matching turns from which SQLite reads a search episode by episode instead of from its index."""

Statement = TypeVar("Statement", bound=Select[Any])


def config_field(name: str) -> ColumnElement[str]:
    """``episodes.config[name]`` as text, written exactly as migration 0009 indexes it."""
    return _ConfigField(name)


def apply(statement: Statement, filters: EpisodeFilters, session: Session | None = None) -> Statement:
    """``statement`` (selecting from ``episodes``) restricted to the episodes ``filters`` select.

    Given the ``session`` it will run in, a dialogue search on SQLite counts its matches first, so
    that a page of a rare text is read from its few matches rather than by checking every episode.
    """
    conditions: list[ColumnElement[bool]] = []
    if filters.variant is not None:
        variant = config_field("task" if filters.variant.startswith("task") else "variant")
        conditions.append(variant == filters.variant)
    for selected, value in (
        (Episode.env, filters.env),
        (Episode.agent, filters.agent),
        (Episode.answerer, filters.answerer),
        (Episode.run_id, filters.run),
        (config_field("split"), filters.split),
    ):
        if value is not None:
            conditions.append(selected == value)
    if filters.outcome == "running":
        conditions.append(Episode.status == "running")
    elif filters.outcome is not None:
        conditions.append(Episode.outcome == filters.outcome)
    if filters.date_from is not None:
        conditions.append(Episode.created_at >= _midnight(filters.date_from))
    if filters.date_to is not None and filters.date_to < date.max:  # after the calendar's last day: nothing
        conditions.append(Episode.created_at < _midnight(filters.date_to + timedelta(days=1)))
    if filters.volunteer is not None:
        answered = select(Turn.episode_id).where(Turn.volunteer == filters.volunteer).correlate(None)
        conditions.append(Episode.id.in_(answered))
    if filters.text is not None:
        dense = None if session is None else _dense_search(session, filters.text)
        conditions.append(_DialogueContains(filters.text, dense))
    return statement.where(and_(*conditions)) if conditions else statement


def _midnight(day: date) -> datetime:
    return datetime.combine(day, time(), tzinfo=UTC)


class _ConfigField(ColumnElement[str]):
    inherit_cache = True  # the name is the whole statement it writes: statements with it can be cached
    _traverse_internals = [("name", InternalTraversal.dp_string)]  # noqa: RUF012 (SQLAlchemy's own declaration)
    type = String()

    def __init__(self, name: str) -> None:
        self.name = name


@compiles(_ConfigField, "sqlite")
def _config_field_sqlite(element: _ConfigField, compiler: SQLCompiler, **kw: Any) -> str:
    return f"json_extract(episodes.config, '$.{element.name}')"


@compiles(_ConfigField)
def _config_field_postgresql(element: _ConfigField, compiler: SQLCompiler, **kw: Any) -> str:
    return f"(episodes.config ->> '{element.name}')"


class _DialogueContains(ColumnElement[bool]):
    """The episode has a turn whose text or reply contains ``words`` (any case).

    ``dense``: on SQLite, whether the search index has many matches (None: the statement counts them as it runs).
    """

    inherit_cache = False
    type = Boolean()

    def __init__(self, words: str, dense: bool | None) -> None:
        self.words = words
        self.dense = dense

    def self_group(self, against: Any = None) -> _DialogueContains:
        # As it is, not as ``... = 1``, which SQLAlchemy writes for a boolean on SQLite and which no index serves.
        return self


def _matching_turns(words: str) -> Select[Any]:
    """The ids of the turns SQLite's search index finds ``words`` in."""
    phrase = '"' + words.replace('"', '""') + '"'  # one FTS5 phrase: the words as a substring
    search = table(SEARCH_TABLE, column("rowid"))
    return select(search.c.rowid).where(literal_column(SEARCH_TABLE).op("MATCH")(phrase))


def _matches_up_to_dense(words: str) -> Select[Any]:
    """How many turns the search index finds ``words`` in, counted up to ``DENSE_SEARCH``."""
    return select(func.count()).select_from(_matching_turns(words).limit(DENSE_SEARCH).subquery())


def _dense_search(session: Session, words: str) -> bool | None:
    """Whether ``words`` are common in the dialogues (SQLite only: None elsewhere)."""
    if session.get_bind().dialect.name != "sqlite":
        return None
    return session.execute(_matches_up_to_dense(words)).scalar_one() >= DENSE_SEARCH


@compiles(_DialogueContains, "sqlite")
def _dialogue_sqlite(element: _DialogueContains, compiler: SQLCompiler, **kw: Any) -> str:
    # The FTS5 index finds a rare text's few turns at once, but reads every match of a common one;
    # a common text is found sooner by reading the episodes in the page's order until the page is
    # full. SQLite's planner cannot weigh the two: the matches up to DENSE_SEARCH are counted
    # first, before the statement (then the planner reads a rare text's episodes from its few
    # matches), or in it, evaluated once (then every episode is checked against them).
    matching = _matching_turns(element.words)
    rare = Episode.id.in_(select(Turn.episode_id).where(Turn.id.in_(matching)).correlate(None))
    common = _episode_turn(_said(element.words, Turn.text.like, Turn.reply.like))
    if element.dense is not None:
        return compiler.process(common if element.dense else rare, **kw)
    probe = _matches_up_to_dense(element.words).scalar_subquery()
    return compiler.process(case((probe < DENSE_SEARCH, rare), else_=common), **kw)


@compiles(_DialogueContains)
def _dialogue_postgresql(element: _DialogueContains, compiler: SQLCompiler, **kw: Any) -> str:
    said = _said(element.words, Turn.text.ilike, Turn.reply.ilike)  # pg_trgm's GIN indexes serve ILIKE
    return compiler.process(_episode_turn(said), **kw)


def _episode_turn(condition: ColumnElement[bool]) -> ColumnElement[bool]:
    """The episode has a turn meeting ``condition`` (``turns`` read afresh even where the statement selects turns)."""
    return select(Turn.id).where(Turn.episode_id == Episode.id, condition).correlate(Episode).exists()


def _said(words: str, *likes: Callable[..., ColumnElement[bool]]) -> ColumnElement[bool]:
    pattern = "%" + words.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
    return or_(*(like(pattern, escape="\\") for like in likes))
