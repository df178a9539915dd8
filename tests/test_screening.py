"""Practice rounds and gold questions, through the real volunteer socket on SQLite and PostgreSQL: a volunteer who passes
the practice round is admitted to real questions, one who fails it is thanked and offered nothing, gold questions
come at the seeded rate and never reach an agent, and a careless volunteer is paused with the reason shown."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import create_engine, event, text
from sqlalchemy.orm import Session

from askloop import sim
from askloop.backend.services.screening import draws_gold, question_seed, screening_item
from askloop.backend.services.screening_questions import build_question
from askloop.backend.store import screening as screening_store
from askloop.backend.store import volunteers as volunteer_store
from askloop.sim.core import classify
from tests.support.study import study_run
from tests.support.volunteers import ask, serving, start

WRONG = "It is in the garage."


def invite(client: TestClient, **screening: Any) -> dict[str, Any]:
    response = client.post("/api/invitations", json=screening)
    assert response.status_code == 201, response.text
    return response.json()


def join_by(client: TestClient, invitation: dict[str, Any]) -> dict[str, Any]:
    """A volunteer joining by the invitation's link, as anyone (no researcher token)."""
    version = client.get("/api/volunteers/consent").json()["version"]
    body = {"consent": True, "consent_version": version, "invite": invitation["code"]}
    response = client.post("/api/volunteers", json=body, headers={"Authorization": ""})
    assert response.status_code == 201, response.text
    return response.json()


def right_answer(offered: dict[str, Any]) -> str:
    """What the human model answers from the facts shown: the known answer."""
    _, body = classify(offered["question"])
    env = "arm" if "block" in body or "color" in body else "alfworld"
    return sim.spec(env).default_answerer()(body, offered["briefing"])


def hello(socket: Any, volunteer: dict[str, Any]) -> dict[str, Any]:
    socket.send_json({"type": "hello", "session": volunteer["session"], "showing": None})
    welcome = socket.receive_json()
    assert welcome["type"] == "welcome", welcome
    return welcome


def reply(socket: Any, offered: dict[str, Any], answer: str) -> dict[str, Any]:
    socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": answer})
    stored = socket.receive_json()
    assert stored["type"] == "answered" and stored["late"] is False, stored
    return stored


def row_id(database_url: str, query: str, **params: Any) -> Any:
    engine = create_engine(database_url)
    try:
        with engine.connect() as connection:
            return connection.execute(text(query), params).scalar()
    finally:
        engine.dispose()


def volunteer_id_of(database_url: str, volunteer: dict[str, Any]) -> int:
    """The database id of a volunteer who joined (``join_by``'s answer)."""
    return row_id(database_url, "SELECT id FROM volunteers WHERE anonymous_id = :a", a=volunteer["anonymous_id"])


def test_invitations_take_a_practice_round_and_gold_questions_and_say_what_is_wrong(client: TestClient) -> None:
    made = invite(client, max_uses=5, practice={"questions": 3, "pass": 0.67}, gold_rate=0.1, pause_below=0.5)
    assert (made["practice"], made["gold_rate"], made["pause_below"]) == ({"questions": 3, "pass": 0.67}, 0.1, 0.5)
    plain = invite(client)
    assert (plain["practice"], plain["gold_rate"], plain["pause_below"]) == (None, 0.0, None)
    listed = {row["id"]: row for row in client.get("/api/invitations").json()}
    assert listed[made["id"]]["practice"] == {"questions": 3, "pass": 0.67} and listed[plain["id"]]["practice"] is None
    for body, complaint in [
        ({"pause_below": 0.5}, "pause_below needs gold_rate"),
        ({"gold_rate": 1.5}, "less than or equal to 1"),
        ({"practice": {"questions": 0, "pass": 0.5}}, "greater than or equal to 1"),
        ({"practice": {"questions": 3}}, "pass"),
        ({"practice": {"questions": 3, "pass": 0.5, "passing": 1}}, "passing"),
    ]:
        refused = client.post("/api/invitations", json=body)
        assert refused.status_code == 422 and complaint in refused.text, (body, refused.text)


def test_a_volunteer_who_passes_the_practice_round_is_admitted_to_real_questions(database_url: str) -> None:
    with serving(database_url) as client:
        invitation = invite(client, practice={"questions": 3, "pass": 0.67})
        volunteer = join_by(client, invitation)
        episode = start(client)
        assert ask(client, episode["id"], "ask: Where is the pot?").status_code == 202  # waiting before they come
        volunteer_id = volunteer_id_of(database_url, volunteer)
        seen = []
        with client.websocket_connect("/api/volunteers/socket") as socket:
            hello(socket, volunteer)
            for number in range(3):
                assert socket.receive_json() == {"type": "practice", "number": number + 1, "of": 3}
                offered = socket.receive_json()
                assert offered["type"] == "question" and offered["episode_id"] != episode["id"], offered
                seen.append((offered["question"], offered["briefing"]))
                stored = reply(socket, offered, WRONG if number == 1 else right_answer(offered))
                assert stored["answered"] == 0  # practice counts for nothing
            assert socket.receive_json() == {"type": "admitted", "right": 2, "of": 3}  # 2/3 is 0.67 to two decimals
            real = socket.receive_json()
            assert (real["type"], real["episode_id"], real["question"]) == (
                "question",
                episode["id"],
                "ask: Where is the pot?",
            )
            assert reply(socket, real, "In the cabinet.")["answered"] == 1
        for number, (question, briefing) in enumerate(seen):  # seeded by the invitation and the volunteer
            built = build_question(question_seed(invitation["id"], volunteer_id, "practice", number))
            assert (built.question, built.briefing) == (question, briefing)
        turns = client.get(f"/api/episodes/{episode['id']}").json()["turns"]
        assert [t["reply"] for t in turns] == ["In the cabinet."]  # no practice answer reached the agent


def test_no_commit_leaves_a_volunteer_free_between_a_screening_answer_and_the_gold_question_it_gives(
    database_url: str,
) -> None:
    """Every draw is gold: from their admission on, the volunteer always holds a gold question, so no other desk, reading
    what is committed at any moment, may see them free and offer them the question waiting (as another server process
    once did, between their admission's commit and their first gold question's)."""
    observer = create_engine(database_url)
    free_at_a_commit: list[int] = []

    def look(_session: Session) -> None:
        with Session(observer) as elsewhere:
            free_at_a_commit.extend(volunteer_store.not_paused(elsewhere, [volunteer_id]))

    with serving(database_url) as client:
        invitation = invite(client, practice={"questions": 1, "pass": 1.0}, gold_rate=1.0)
        volunteer = join_by(client, invitation)
        volunteer_id = volunteer_id_of(database_url, volunteer)
        episode = start(client)
        assert ask(client, episode["id"], "ask: Where is the pot?").status_code == 202
        event.listen(Session, "after_commit", look)
        try:
            with client.websocket_connect("/api/volunteers/socket") as socket:
                hello(socket, volunteer)
                assert socket.receive_json() == {"type": "practice", "number": 1, "of": 1}
                offered = socket.receive_json()
                reply(socket, offered, right_answer(offered))
                assert socket.receive_json() == {"type": "admitted", "right": 1, "of": 1}
                for _ in range(2):
                    gold = socket.receive_json()
                    assert (gold["type"], gold["episode_id"] != episode["id"]) == ("question", True), gold
                    reply(socket, gold, right_answer(gold))
        finally:
            event.remove(Session, "after_commit", look)
            observer.dispose()
    assert free_at_a_commit == []


def test_a_screening_question_given_while_one_is_open_is_refused_and_the_rest_of_its_transaction_stands(
    database_url: str,
) -> None:
    """Another tab gave the volunteer a question first: the second is not given, and what its transaction wrote besides
    (a gold draw counted) is committed, whether it wrote that before or after."""
    with serving(database_url) as client:
        invitation = invite(client, gold_rate=1.0)
        volunteer = join_by(client, invitation)
    volunteer_id = volunteer_id_of(database_url, volunteer)

    first, second = (screening_item(invitation["id"], volunteer_id, "gold", number) for number in (0, 1))
    engine = create_engine(database_url)
    try:
        with Session(engine) as session:
            assert screening_store.add_item(session, first) is not None
            session.commit()
        for draw_first in (True, False):
            with Session(engine) as session:
                if draw_first:
                    screening_store.take_draw(session, volunteer_id)
                assert screening_store.add_item(session, second) is None
                if not draw_first:
                    screening_store.take_draw(session, volunteer_id)
                session.commit()
        with Session(engine) as session:
            standing = screening_store.standing(session, volunteer_id)
            assert standing is not None and standing.gold_draws == 2
            assert standing.open_item is not None and standing.open_item.number == 0
    finally:
        engine.dispose()


def test_a_volunteer_who_fails_the_practice_round_is_thanked_and_offered_nothing(database_url: str) -> None:
    with serving(database_url) as client:
        invitation = invite(client, practice={"questions": 2, "pass": 1.0})
        volunteer = join_by(client, invitation)
        with client.websocket_connect("/api/volunteers/socket") as socket:
            hello(socket, volunteer)
            assert socket.receive_json()["type"] == "practice"
            first = socket.receive_json()
        with client.websocket_connect("/api/volunteers/socket") as socket:  # the page reconnected: the same question
            socket.send_json({"type": "hello", "session": volunteer["session"], "showing": first["question_id"]})
            assert socket.receive_json()["type"] == "welcome"
            assert socket.receive_json() == {"type": "practice", "number": 1, "of": 2}  # given again, not withdrawn
            again = socket.receive_json()
            assert again.pop("lease_s") <= first.pop("lease_s") and again == first  # its countdown goes on
            reply(socket, first, right_answer(first))
            assert socket.receive_json() == {"type": "practice", "number": 2, "of": 2}
            second = socket.receive_json()
            assert second["type"] == "question" and second["question_id"] != first["question_id"]
            reply(socket, second, WRONG)
            out = socket.receive_json()
            assert out == {"type": "screened_out", "right": 1, "of": 2, "url": None}  # invitations have no link yet
        episode = start(client)
        asked = ask(client, episode["id"], "ask: Where is the pot?")
        assert asked.status_code == 202
        with client.websocket_connect("/api/volunteers/socket") as socket:  # back later: still screened out
            hello(socket, volunteer)
            assert socket.receive_json()["type"] == "screened_out"
            socket.send_json({"type": "skip", "question_id": asked.json()["question_id"]})
            assert socket.receive_json() == {
                "type": "skipped",
                "question_id": asked.json()["question_id"],
                "skipped": False,
            }
        offers = row_id(
            database_url,
            "SELECT count(*) FROM offers JOIN volunteers ON volunteers.id = offers.volunteer_id WHERE anonymous_id = :a",
            a=volunteer["anonymous_id"],
        )
        assert offers == 0
        waiting = client.get(f"/api/questions/{asked.json()['question_id']}", params={"wait": 0})
        assert waiting.status_code == 202


def test_a_volunteer_screened_out_of_a_study_is_not_sent_its_completion_link_when_it_ends(database_url: str) -> None:
    completion = "https://app.prolific.com/submissions/complete?cc=C1A2B3C4"
    with serving(database_url, run_concurrency=0) as client:
        run_id, _ = study_run(database_url, [6])
        screening = invite(client, runs=[run_id], completion_url=completion, practice={"questions": 1, "pass": 1.0})
        screened, admitted = join_by(client, screening), join_by(client, invite(client, runs=[run_id]))
        with (
            client.websocket_connect("/api/volunteers/socket") as failing,
            client.websocket_connect("/api/volunteers/socket") as other,
        ):
            hello(failing, screened)
            assert failing.receive_json()["type"] == "practice"
            reply(failing, failing.receive_json(), WRONG)
            assert failing.receive_json()["type"] == "screened_out"
            hello(other, admitted)
            assert client.post(f"/api/runs/{run_id}/cancel").status_code == 200  # the study ends
            assert ask(client, start(client)["id"]).status_code == 202  # something for the desk to route
            assert other.receive_json() == {"type": "finished", "reason": "ended", "completion_url": None}
            failing.send_json({"type": "skip", "question_id": 999})  # its reply comes after what that round sent
            assert failing.receive_json() == {"type": "skipped", "question_id": 999, "skipped": False}


def test_a_gold_question_held_when_the_study_ends_is_withdrawn_and_counts_for_nothing(database_url: str) -> None:
    with serving(database_url, run_concurrency=0) as client:
        run_id, _ = study_run(database_url, [6])
        volunteer = join_by(client, invite(client, runs=[run_id], gold_rate=1.0))
        with client.websocket_connect("/api/volunteers/socket") as socket:
            hello(socket, volunteer)
            gold = socket.receive_json()  # every draw gives a gold question: one comes first
            assert gold["type"] == "question", gold
            assert client.post(f"/api/runs/{run_id}/cancel").status_code == 200  # the study ends
            assert ask(client, start(client)["id"]).status_code == 202  # something for the desk to route
            assert socket.receive_json() == {"type": "finished", "reason": "ended", "completion_url": None}
        ended = row_id(database_url, "SELECT ended FROM screening_items WHERE id = :i", i=gold["question_id"])
        assert ended == "withdrawn"  # not left open for ever, and not scored as a wrong answer
        [stats] = client.get("/api/review/volunteers").json()
        assert (stats["gold_answered"], stats["gold_accuracy"]) == (0, None)


def test_the_gold_draw_is_seeded_and_comes_at_its_rate() -> None:
    draws = [draws_gold(3, 7, number, 0.1) for number in range(4000)]
    assert draws == [draws_gold(3, 7, number, 0.1) for number in range(4000)]
    assert 0.08 < sum(draws) / len(draws) < 0.12
    assert draws != [draws_gold(3, 8, number, 0.1) for number in range(4000)]
    assert not any(draws_gold(3, 7, number, 0.0) for number in range(100))


def test_gold_questions_come_where_the_seeded_draw_puts_them_and_reach_no_agent(database_url: str) -> None:
    with serving(database_url) as client:
        invitation = invite(client, gold_rate=0.3)
        volunteer = join_by(client, invitation)
        volunteer_id = volunteer_id_of(database_url, volunteer)
        episode = start(client)
        stream, draw, answered = [], 0, 0
        with client.websocket_connect("/api/volunteers/socket") as socket:
            hello(socket, volunteer)
            for number in range(8):
                asked = ask(client, episode["id"], f"ask: Where is the pot? ({number})")
                assert asked.status_code == 202, asked.text
                while True:
                    expected_gold = draws_gold(invitation["id"], volunteer_id, draw, 0.3)
                    draw += 1
                    offered = socket.receive_json()
                    assert offered["type"] == "question" and set(offered) >= {
                        "briefing",
                        "dialogue",
                        "task",
                        "lease_until",
                    }
                    gold = offered["episode_id"] != episode["id"]
                    assert gold == expected_gold, (number, draw, offered)
                    stream.append(gold)
                    answered += 1
                    stored = reply(socket, offered, right_answer(offered) if gold else f"answer {number}")
                    assert stored["answered"] == answered  # the page counts gold answers as any other
                    if not gold:
                        break
        assert any(stream) and stream.count(False) == 8
        turns = client.get(f"/api/episodes/{episode['id']}").json()["turns"]
        assert [t["reply"] for t in turns] == [f"answer {number}" for number in range(8)]  # no gold answer reached it
        [stats] = client.get("/api/review/volunteers").json()
        assert (stats["answered"], stats["gold_answered"], stats["gold_accuracy"]) == (8, stream.count(True), 1.0)


def test_a_careless_volunteer_is_paused_after_five_gold_answers_and_the_researcher_sees_why(database_url: str) -> None:
    with serving(database_url) as client:
        invitation = invite(client, gold_rate=1.0, pause_below=0.6)
        volunteer = join_by(client, invitation)
        with client.websocket_connect("/api/volunteers/socket") as socket:
            hello(socket, volunteer)
            for number in range(5):
                offered = socket.receive_json()
                assert offered["type"] == "question", offered
                stats = client.get("/api/review/volunteers").json()[0]
                assert stats["paused"] is False and stats["pause_reason"] is None
                reply(socket, offered, right_answer(offered) if number < 2 else WRONG)
            episode = start(client)
            asked = ask(client, episode["id"], "ask: Where is the pot?")
            assert asked.status_code == 202
        [stats] = client.get("/api/review/volunteers").json()
        assert (stats["paused"], stats["gold_answered"], stats["gold_accuracy"]) == (True, 5, 0.4)
        assert "gold accuracy 2/5 (40%)" in stats["pause_reason"] and "60%" in stats["pause_reason"]
        assert client.get(f"/api/questions/{asked.json()['question_id']}", params={"wait": 0}).status_code == 202
        path = f"/api/review/volunteers/{volunteer['anonymous_id']}/pause"
        resumed = client.post(path, json={"paused": False}).json()
        assert resumed["paused"] is False and resumed["pause_reason"] is None
        paused_by_hand = client.post(path, json={"paused": True}).json()  # the researcher's own reasons are not told
        assert paused_by_hand["paused"] is True and paused_by_hand["pause_reason"] is None


def test_the_live_study_shows_each_volunteer_s_gold_accuracy(database_url: str) -> None:
    run_id, _ = study_run(database_url, [7])
    with serving(database_url, run_concurrency=0) as client:
        volunteer = join_by(client, invite(client, gold_rate=1.0))
        with client.websocket_connect("/api/volunteers/socket") as socket:
            hello(socket, volunteer)
            for number in range(4):  # three of four right
                offered = socket.receive_json()
                reply(socket, offered, WRONG if number == 2 else right_answer(offered))
            [person] = client.get(f"/api/review/runs/{run_id}/study").json()["volunteers"]
        assert (person["id"], person["gold_accuracy"], person["answered"]) == (volunteer["anonymous_id"], 0.75, 0)
