"""Group commit: SQLite's writes that come at once share commits (``db.write``), and one that fails undoes only itself;
evaluators' steps that come at once share a transaction on either database, each committed before its response."""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import Connection, event, text
from sqlalchemy.exc import IntegrityError

from askloop.backend.core.db import make_engine, make_session_factory, write
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import app_in_a_thread

WRITERS = 20
EVALUATORS = 16


def test_writes_at_once_share_commits_and_a_failing_one_undoes_only_its_own(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'group.db'}")
    with engine.begin() as connection:
        connection.exec_driver_sql("CREATE TABLE notes (n INTEGER UNIQUE, by INTEGER)")
    commits: list[str] = []
    event.listen(
        engine, "before_cursor_execute", lambda *args: commits.append(args[2]) if args[2] == "COMMIT" else None
    )
    sessions = make_session_factory(engine)
    together = threading.Barrier(WRITERS)

    def note(writer: int) -> int:
        def two_rows(connection: Connection) -> int:
            connection.execute(text("INSERT INTO notes VALUES (:n, :by)"), {"n": 1000 + writer, "by": writer})
            # writer 19 repeats writer 0's note: its own first row goes with it, nobody else's
            connection.execute(text("INSERT INTO notes VALUES (:n, :by)"), {"n": writer % (WRITERS - 1), "by": writer})
            return writer

        together.wait()
        with sessions() as session:
            return write(session, two_rows)

    with ThreadPoolExecutor(WRITERS) as pool:
        outcomes: list[Any] = []
        for future in [pool.submit(note, writer) for writer in range(WRITERS)]:
            try:
                outcomes.append(future.result())
            except IntegrityError as error:
                outcomes.append(error)
    failed = [o for o in outcomes if isinstance(o, IntegrityError)]
    assert len(failed) == 1  # writer 0 or writer 19, whichever came second
    with engine.connect() as connection:
        writers = {row.by for row in connection.execute(text("SELECT DISTINCT by FROM notes"))}
        assert connection.execute(text("SELECT count(*) FROM notes")).scalar() == 2 * (WRITERS - 1)
    assert writers == {o for o in outcomes if isinstance(o, int)} and len(writers) == WRITERS - 1
    assert len(commits) < WRITERS - 1  # shared: the writers that came while one committed went in its next commit
    engine.dispose()


def test_a_write_that_raises_writes_nothing_and_the_error_reaches_its_caller(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'group.db'}")
    with engine.begin() as connection:
        connection.exec_driver_sql("CREATE TABLE notes (n INTEGER)")

    def half_then_fail(connection: Connection) -> None:
        connection.execute(text("INSERT INTO notes VALUES (1)"))
        raise LookupError("changed my mind")

    with make_session_factory(engine)() as session, pytest.raises(LookupError, match="changed my mind"):
        write(session, half_then_fail)
    with make_session_factory(engine)() as session:
        assert write(session, lambda connection: connection.execute(text("INSERT INTO notes VALUES (2)")).rowcount) == 1
    with engine.connect() as connection:
        assert [row.n for row in connection.execute(text("SELECT n FROM notes"))] == [2]
    engine.dispose()


def test_steps_that_come_at_once_share_a_transaction_and_each_is_committed_before_its_response(
    database_url: str,
) -> None:
    with app_in_a_thread(database_url) as (base, app), httpx.Client(base_url=base, headers=RESEARCHER_HEADERS) as api:
        episodes = [
            api.post("/api/episodes", json={"env": "alfworld", "seed": seed}).json()["id"] for seed in range(EVALUATORS)
        ]
        engine = app.state.engine
        turn_inserts: list[int] = []  # the turns each INSERT of turns stores

        @event.listens_for(engine, "before_cursor_execute")
        def count_turn_inserts(_c: Any, _cursor: Any, statement: str, parameters: Any, _x: Any, many: bool) -> None:
            if statement.lstrip().upper().startswith("INSERT INTO TURNS"):
                turn_inserts.append(len(parameters) if many else 1)

        def stored_turns(episode_id: str) -> list[str]:
            with engine.connect() as connection:
                query = "SELECT t.text FROM turns t JOIN episodes e ON e.id = t.episode_id WHERE e.public_id = :id"
                return [row.text for row in connection.execute(text(query), {"id": episode_id})]

        async def step_each_at_once() -> list[tuple[int, list[str]]]:
            async with httpx.AsyncClient(base_url=base, headers=RESEARCHER_HEADERS, timeout=60) as client:

                async def step(episode_id: str, action: str) -> tuple[int, list[str]]:
                    response = await client.post(f"/api/episodes/{episode_id}/steps", json={"text": action})
                    response.raise_for_status()
                    # read at once, beside the server's own connections: the response reports a committed turn
                    return response.json()["index"], await asyncio.to_thread(stored_turns, episode_id)

                return await asyncio.gather(
                    *(step(episode_id, "look" if i % 2 else "inventory") for i, episode_id in enumerate(episodes))
                )

        outcomes = asyncio.run(step_each_at_once())
    assert outcomes == [(0, ["look" if i % 2 else "inventory"]) for i in range(EVALUATORS)]
    assert sum(turn_inserts) == EVALUATORS
    assert len(turn_inserts) < EVALUATORS  # steps that came together were stored by one statement, in one transaction
