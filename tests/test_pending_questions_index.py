"""A routing round reads the few questions it offers through the index of the questions waiting, however many wait and
whether or not PostgreSQL has statistics of the table yet (a backlog just asked): not every one of them, sorted."""

from __future__ import annotations

from typing import Any, cast

import pytest
from sqlalchemy import Table, create_engine, insert, select, text
from sqlalchemy.orm import Session

from askloop.backend.models import Question
from askloop.backend.store import questions as question_store
from tests.support.volunteers import ask, serving, start

QUESTIONS = cast(Table, Question.__table__)
BACKLOG = 2_000


def _plan(connection: Any, statement: Any, parameters: dict[str, Any]) -> str:
    """PostgreSQL's plan of ``statement`` as the desk runs it."""
    expanded = statement.params(**parameters).compile(dialect=connection.dialect).construct_expanded_state()
    return "\n".join(row[0] for row in connection.exec_driver_sql("EXPLAIN " + expanded.statement, expanded.parameters))


@pytest.mark.postgres
@pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)
def test_a_round_reads_the_oldest_waiting_through_the_index_without_statistics(database_url: str) -> None:
    with serving(database_url) as client:
        episode = start(client)
        assert ask(client, episode["id"]).status_code == 202
    engine = create_engine(database_url)
    try:
        with engine.begin() as connection:
            asked = dict(connection.execute(select(QUESTIONS)).mappings().one())
            copy = {k: v for k, v in asked.items() if k != "id"}
            connection.execute(
                insert(QUESTIONS), [{**copy, "index": asked["index"] + n} for n in range(1, BACKLOG + 1)]
            )
            connection.execute(text("UPDATE questions SET status = 'answered' WHERE id = :id"), {"id": asked["id"]})
        with engine.connect() as connection:
            free = _plan(
                connection, question_store._SELECT_FREE_QUESTIONS, {"after": 0, "held_episodes": [], "limit": 6}
            )
            due = _plan(connection, question_store._SELECT_NEXT_DUE, {"now": asked["created_at"]})
        with Session(engine) as session:
            oldest = question_store.free_questions(session, [], 3)
    finally:
        engine.dispose()
    assert "ix_questions_pending" in free and "Sort" not in free, free
    assert "ix_questions_pending_model_after" in due, due
    assert [q.index for q in oldest] == [asked["index"] + 1, asked["index"] + 2, asked["index"] + 3]
