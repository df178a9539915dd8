"""Runs with people: what the scripted asker asks in a room, a volunteer answering a run's questions over the real
socket as the human model would, and the database's own account of a run's questions and episodes."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from sqlalchemy import create_engine, text

from askloop import sim
from askloop.agents import make_agent, rollout
from askloop.agents.rollout import EnvEpisode
from tests.support.runs import world
from tests.support.volunteers import RECEIVE_WITHIN_S, receive_json

HOUSEHOLD = {"env": "alfworld", "split": "id"}


def questions_in(room: int, body: dict[str, Any] = HOUSEHOLD) -> int:
    """How many questions the expert asker asks in this room (as the human model answers them)."""
    return rollout(make_agent("expert-asker"), EnvEpisode(world(body), room)).count("ask")


def human_reply(offered: dict[str, Any]) -> str:
    """What the human model answers to an offered question, from the facts the volunteer is shown."""
    question = offered["question"].removeprefix("ask:").strip()
    return sim.spec("alfworld").default_answerer()(question, offered["briefing"])


def answer(
    socket: Any, how_many: int, between: Callable[[], None] | None = None, *, within: float = RECEIVE_WITHIN_S
) -> list[int]:
    """Answer the next ``how_many`` questions offered on the volunteer's ``socket`` as the human model would; the ids
    answered. ``between`` is called before each answer. Each question must come within ``within`` seconds of the
    call or of the answer before it, else the test fails saying which question it waited for."""
    answered: list[int] = []
    deadline = time.monotonic() + within
    while len(answered) < how_many:
        waiting_for = f"question {len(answered) + 1} of {how_many} (answered so far: {answered})"
        message = receive_json(socket, within=deadline - time.monotonic(), waiting_for=waiting_for)
        if message["type"] != "question":
            continue
        if between is not None:
            between()
        socket.send_json({"type": "answer", "question_id": message["question_id"], "text": human_reply(message)})
        answered.append(message["question_id"])
        deadline = time.monotonic() + within
    return answered


def rows(database_url: str, query: str, **params: Any) -> list[Any]:
    engine = create_engine(database_url)
    try:
        with engine.connect() as connection:
            return list(connection.execute(text(query), params))
    finally:
        engine.dispose()


def pending(database_url: str, run_id: str) -> int:
    """The run's questions waiting for an answer."""
    query = (
        "SELECT count(*) FROM questions q JOIN episodes e ON e.id = q.episode_id"
        " WHERE e.run_id = :run AND q.status = 'pending'"
    )
    return rows(database_url, query, run=run_id)[0][0]


def until(condition: Callable[[], Any], timeout: float = 30.0, what: str = "the condition") -> Any:
    """``condition()`` once it is true, polling; fails after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not (value := condition()):
        assert time.monotonic() < deadline, f"{what} did not happen in {timeout} s"
        time.sleep(0.02)
    return value


def one_episode_each_and_no_question_twice(database_url: str, run_id: str) -> list[str]:
    """Check the run's account: every item done with one finished episode per room and seed, and each question asked
    once (one row per episode turn), answered; returns the episodes' outcomes."""
    finished = rows(
        database_url,
        "SELECT i.room, i.seed, count(e.id) FROM run_items i JOIN episodes e ON e.run_id = i.run_id"
        " AND e.seed = i.room AND e.status = 'finished' AND e.outcome <> 'abandoned'"
        " WHERE i.run_id = :run GROUP BY i.room, i.seed",
        run=run_id,
    )
    assert finished and all(count == 1 for _, _, count in finished), finished
    asked = rows(
        database_url,
        'SELECT q.episode_id, q."index", count(*), min(q.status) FROM questions q JOIN episodes e'
        ' ON e.id = q.episode_id WHERE e.run_id = :run GROUP BY q.episode_id, q."index"',
        run=run_id,
    )
    assert all(count == 1 and status == "answered" for _, _, count, status in asked), asked
    turns = rows(
        database_url,
        "SELECT count(*) FROM turns t JOIN episodes e ON e.id = t.episode_id WHERE e.run_id = :run AND t.kind = 'ask'",
        run=run_id,
    )[0][0]
    assert turns == len(asked)  # every question's answer reached its turn, and no turn asked without a question
    return [row[0] for row in rows(database_url, "SELECT outcome FROM episodes WHERE run_id = :run", run=run_id)]
