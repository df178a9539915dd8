"""The desk's routing with a backlog, and an offer racing another desk's, on SQLite and PostgreSQL."""

from __future__ import annotations

from datetime import timedelta

from fastapi.testclient import TestClient
from sqlalchemy import select

from askloop.backend.models import Volunteer
from askloop.backend.store import offers as offer_store
from tests.support.volunteers import ask, connected, join, serving, start

LEASE = timedelta(minutes=1)


def asked_questions(client: TestClient, count: int) -> list[int]:
    """The ids of ``count`` questions asked in as many volunteer episodes, oldest first."""
    return [ask(client, start(client, seed=seed)["id"]).json()["question_id"] for seed in range(count)]


def test_offers_leave_out_a_question_another_desk_offered_and_make_the_others(database_url: str) -> None:
    """Another process's desk offered the first question meanwhile: the offers of this one are made but that one's, and
    nothing is raised (its volunteer is free for the next question)."""
    with serving(database_url) as client:
        first, second = asked_questions(client, 2)
        elsewhere, here, other = (volunteer_row_id(client, join(client)) for _ in range(3))
        with client.app.state.session_factory() as session:
            (taken,) = offer_store.add_offers(session, [(first, elsewhere, LEASE)])
            made = offer_store.add_offers(session, [(first, here, LEASE), (second, other, LEASE)])
            assert [(offer.question_id, offer.volunteer_id) for offer in made] == [(second, other)]
            assert {(o.question_id, o.volunteer_id) for o in offer_store.open_offers(session)} == {
                (first, elsewhere),
                (second, other),
            }
            assert taken.question_id == first


def test_with_a_backlog_a_volunteer_is_offered_the_oldest_question_each_time(database_url: str) -> None:
    """A round reads only the few oldest questions nobody holds: the volunteer answering goes through the backlog in
    the order it was asked."""
    with serving(database_url) as client:
        backlog = asked_questions(client, 12)
        volunteer = join(client)
        offered = []
        with connected(client, volunteer) as socket:
            for _ in backlog:
                question = socket.receive_json()
                assert question["type"] == "question", question
                offered.append(question["question_id"])
                socket.send_json({"type": "answer", "question_id": question["question_id"], "text": "Here."})
                assert socket.receive_json()["late"] is False
    assert offered == backlog


def volunteer_row_id(client: TestClient, joined: dict[str, object]) -> int:
    """The volunteer's row id, read from the database as the desk knows them."""
    with client.app.state.session_factory() as session:
        return session.scalars(select(Volunteer.id).where(Volunteer.anonymous_id == joined["anonymous_id"])).one()
