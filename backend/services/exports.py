"""Exports of what the episode filters select: tables as JSONL or CSV, and the ABA-FT records, streamed.

Rows are read in streamed partitions (``store.exports``) and leave in chunks of encoded lines, so memory stays
flat however many rows there are.

The answers also carry their automatic score (``auto``) and the human model's ``reference`` answer, computed as
they are read, as the review pages do (``services.judging``).

``aba-ft``: the human-answered household episodes (a volunteer answered at least one question)
as the paper's ABA-FT records that ``askloop dataset`` writes (``agents.dataset``), one JSON line
each with ``dataset`` (``d_qa`` or ``d_pi``) and ``episode`` added.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
from collections.abc import Callable, Iterator
from datetime import datetime
from typing import Any, Literal

from sqlalchemy import JSON, DateTime, Engine, Row, Select, String, TypeDecorator

from askloop.backend.core.spreadsheet import inert_text
from askloop.backend.schemas.filters import EpisodeFilters
from askloop.backend.services.judging import score
from askloop.backend.store import exports as export_store
from askloop.backend.store.exports import CHUNK_ROWS, RowTable
from askloop.sim.errors import AskloopError

Table = RowTable | Literal["aba-ft"]
Format = Literal["jsonl", "csv"]
TABLES: tuple[Table, ...] = ("episodes", "turns", "questions", "offers", "answers", "volunteers", "aba-ft")
MEDIA_TYPES = {"jsonl": "application/x-ndjson", "csv": "text/csv; charset=utf-8"}


class ExportError(AskloopError, ValueError):
    """The export asked for cannot be made (the message says why)."""

    status = 422


def export(engine: Engine, table: Table, fmt: Format, filters: EpisodeFilters) -> Iterator[bytes]:
    """The export as chunks of encoded lines (a CSV starts with its header); ``ExportError`` at once if it cannot be."""
    if table == "aba-ft":
        if fmt != "jsonl":
            raise ExportError("the ABA-FT records are JSON objects: export them with format=jsonl")
        return _chunks(json.dumps(r, ensure_ascii=False) + "\n" for r in aba_ft_records(engine, filters))
    return _rows(engine, table, fmt, filters)


def _rows(engine: Engine, table: RowTable, fmt: Format, filters: EpisodeFilters) -> Iterator[bytes]:
    query = export_store.statement(table, filters)
    names = [column.name for column in query.selected_columns]
    converted = _conversions(query, fmt)
    scored = table == "answers"
    if scored:
        names += ["auto", "reference"]
        if fmt == "csv":
            converted.append((len(names) - 1, inert_text))
    with export_store.streamed(engine, query) as result:
        if fmt == "csv":
            yield _csv([names])
        for rows in result.partitions():
            values = [_converted([*row, *_score(row)] if scored else list(row), converted) for row in rows]
            if fmt == "csv":
                yield _csv(values)
            else:
                lines = [json.dumps(dict(zip(names, row, strict=True)), ensure_ascii=False) for row in values]
                yield ("\n".join(lines) + "\n").encode()


Conversion = Callable[[Any], Any]


def _conversions(query: Select[Any], fmt: Format) -> list[tuple[int, Conversion]]:
    """Which columns to write otherwise than as they come: dates as ISO 8601; in a CSV, JSON columns as JSON text and
    texts ``inert_text``."""
    conversions: list[tuple[int, Conversion]] = []
    for position, column in enumerate(query.selected_columns):
        stored = column.type.impl_instance if isinstance(column.type, TypeDecorator) else column.type
        if isinstance(stored, DateTime):
            conversions.append((position, datetime.isoformat))
        elif fmt == "csv" and isinstance(stored, JSON):
            conversions.append((position, json.dumps))
        elif fmt == "csv" and isinstance(stored, String):
            conversions.append((position, inert_text))
    return conversions


def _score(answer: Row[Any]) -> list[str]:
    """An exported answer's automatic score and the human model's reference answer (``judging.score``)."""
    scored = score(answer.env, answer.question, answer.facts, answer.text)
    return [scored.auto, scored.reference]


def _converted(values: list[Any], conversions: list[tuple[int, Conversion]]) -> list[Any]:
    for position, convert in conversions:
        if values[position] is not None:
            values[position] = convert(values[position])
    return values


def _csv(rows: list[list[Any]]) -> bytes:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\r\n").writerows(rows)  # RFC 4180: a lone carriage return is quoted
    return buffer.getvalue().encode()


def _chunks(lines: Iterator[str]) -> Iterator[bytes]:
    while chunk := list(itertools.islice(lines, CHUNK_ROWS)):
        yield "".join(chunk).encode()


def aba_ft_records(engine: Engine, filters: EpisodeFilters) -> Iterator[dict[str, Any]]:
    """The ABA-FT records (D_QA, then D_pi, per episode) of the human-answered household episodes selected."""
    # Imported here: the agents package loads the OpenAI client, which the server otherwise never needs.
    from askloop.agents.dataset import Trajectory, policy_records, qa_records
    from askloop.agents.dataset import Turn as DatasetTurn

    with export_store.streamed(engine, export_store.answered_dialogues(filters)) as rows:
        for _, turns in itertools.groupby(rows, key=lambda row: row.id):
            first = next(turns)
            trajectory = Trajectory(first.seed, first.config.get("variant", "standard"), first.observation)
            trajectory.turns = [DatasetTurn(t.text, t.reply) for t in itertools.chain([first], turns)]
            for dataset, records in (("d_qa", qa_records(trajectory)), ("d_pi", policy_records(trajectory))):
                for record in records:
                    yield {"dataset": dataset, "episode": first.public_id, **record}
