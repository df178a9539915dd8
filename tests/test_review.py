"""Reviewing volunteers: automatic scores of their answers, researchers' marks, accuracies, pausing and erasure."""

from __future__ import annotations

import statistics
import time
from typing import Any

import pytest
from fastapi.testclient import TestClient

from askloop import sim
from askloop.backend.services.judging import score
from askloop.backend.store.review import ERASED
from askloop.sim.household import human
from tests.support.volunteers import answer_questions, ask, connected, join, start


@pytest.fixture(scope="module")
def pantry() -> str:
    """The privileged facts of a seeded Ambiguous kitchen: three pots, and the person wants pot 2."""
    _, info = sim.make("alfworld", variant="ambiguous").reset(seed=5)
    return info["privileged"]


def test_household_answers_agree_disagree_or_cannot_be_checked(pantry: str) -> None:
    assert "pot 2 is in countertop 1. " in pantry and "pot 3 is in stoveburner 2. " in pantry
    assert "pot 1 is in cabinet 4. " in pantry and pantry.endswith("You are looking for pot 2.")
    where = "ask: Where is the pot?"
    assert score("alfworld", where, pantry, "x").reference == (
        "pot 2 is in countertop 1, pot 3 is in stoveburner 2, pot 1 is in cabinet 4."
    )
    cases = {
        (where, "In the cabinet 4."): "agrees",
        (where, "pot 1 is in cabinet 4"): "agrees",  # the asked object is no place, though pots hold things
        (where, "On the counter top, or on the stove burner 2."): "agrees",  # a type without its number
        (where, "countertop 1, Stove Burner 2 and cabinet 4"): "agrees",
        (where, "in the fridge"): "disagrees",
        (where, "cabinet 4 or drawer 1"): "disagrees",
        (where, "cabinet 3"): "disagrees",
        (where, "No idea, sorry."): "not checkable",
        ("ask: Which pot do you prefer?", "pot 2 please"): "agrees",
        ("ask: Which pot do you prefer?", "I'd like pot 1."): "disagrees",
        ("ask: Which pot do you prefer?", "The clean one."): "not checkable",
        ("ask: Where is the mug?", "In the cabinet 2."): "not checkable",  # no mug here: the model cannot answer
        ("ask: What's the weather like?", "Sunny."): "not checkable",
    }
    assert {case: score("alfworld", case[0], pantry, case[1]).auto for case in cases} == cases
    assert score("alfworld", where, pantry, "No idea").model_answered
    assert not score("alfworld", "ask: Where is the mug?", pantry, "cabinet 2").model_answered
    assert human.answer("Where is your hand?", pantry) == human.DONT_KNOW


def test_arm_answers_agree_disagree_or_cannot_be_checked() -> None:
    _, info = sim.make("arm", task="task3").reset(seed=1)
    facts = info["privileged"]
    assert facts.startswith("The red block to move is at (0.56, 0.42), the third red block from the left.")
    assert "The # 1 base wants the purple block." in facts
    red, base = "ask: Which red block should I move?", "ask: Which color should be put on the # 1 base?"
    cases = {
        (red, "The third one from the left."): "agrees",
        (red, "3rd"): "agrees",
        (red, "the one at (0.57, 0.41)"): "agrees",
        (red, "the second red block from the left"): "disagrees",
        (red, "leftmost"): "disagrees",
        (red, "the one at (0.6, -0.43)"): "disagrees",
        (red, "second from the right"): "not checkable",  # needs the number of red blocks, which the facts omit
        (base, "Purple."): "agrees",
        (base, "the blue one"): "disagrees",
        (base, "whichever"): "not checkable",
        ("ask: Is the arm tired?", "no"): "not checkable",
    }
    assert {case: score("arm", case[0], facts, case[1]).auto for case in cases} == cases
    assert score("open-world", red, facts, "third").auto == "not checkable"


def model_answer(offered: dict[str, Any]) -> str:
    return human.answer("Where is the pot?", offered["briefing"])


def mine(client: TestClient, *volunteers: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The review's rows of these volunteers (a PostgreSQL test database keeps others' between tests)."""
    ids = {v["anonymous_id"] for v in volunteers}
    return {row["id"]: row for row in client.get("/api/review/volunteers").json() if row["id"] in ids}


def test_answers_are_scored_marked_and_counted_into_accuracies(client: TestClient) -> None:
    ada, bo = join(client, "Ada"), join(client, "Bo")
    first = start(client, variant="ambiguous")["id"]
    began = time.monotonic()
    answer_questions(client, ada, first, [model_answer, lambda _: "in the fridge 1", lambda _: "no idea"])
    answering = time.monotonic() - began
    second = start(client, variant="ambiguous", seed=6)["id"]
    answer_questions(client, bo, second, [model_answer])

    listed = client.get("/api/review/answers", params={"volunteer": ada["anonymous_id"]}).json()
    assert [(a["episode_id"], a["index"], a["auto"], a["verdict"]) for a in listed] == [
        (first, 0, "agrees", None),
        (first, 1, "disagrees", None),
        (first, 2, "not checkable", None),
    ]
    assert listed[0]["text"] == listed[0]["reference"] and listed[1]["text"] == "in the fridge 1"
    assert (
        listed[0]["briefing"].endswith("You are looking for pot 2.") and listed[0]["volunteer"] == ada["anonymous_id"]
    )
    assert [a["volunteer"] for a in client.get("/api/review/answers", params={"episode": second}).json()] == [
        bo["anonymous_id"]
    ]
    rows = mine(client, ada, bo)
    assert rows[ada["anonymous_id"]]["accuracy"] == 0.5  # agrees 1, disagrees 1; "not checkable" left out
    assert (rows[ada["anonymous_id"]]["answered"], rows[ada["anonymous_id"]]["display_name"]) == (3, "Ada")
    seconds = [a["seconds_to_answer"] for a in listed]
    assert all(0 < taken < answering for taken in seconds), (seconds, answering)  # from each offer to its answer
    assert rows[ada["anonymous_id"]]["median_seconds_to_answer"] == statistics.median(seconds)

    wrong_by_rule = listed[1]["id"]
    marked = client.post(
        f"/api/review/answers/{wrong_by_rule}/judgement", json={"verdict": "correct", "note": "the fridge 1, indeed"}
    )
    assert marked.status_code == 200
    assert marked.json() == {
        "answer_id": wrong_by_rule,
        "verdict": "correct",
        "note": "the fridge 1, indeed",
        "auto": "disagrees",
        "marked_by": "researcher",
        "marked_at": marked.json()["marked_at"],
    }
    assert mine(client, ada)[ada["anonymous_id"]]["accuracy"] == 1.0  # the researcher's mark overrides the score
    client.post(f"/api/review/answers/{listed[2]['id']}/judgement", json={"verdict": "wrong", "note": ""})
    assert mine(client, ada)[ada["anonymous_id"]]["accuracy"] == pytest.approx(2 / 3)
    client.post(f"/api/review/answers/{listed[0]['id']}/judgement", json={"verdict": "unclear", "note": "?"})
    assert mine(client, ada)[ada["anonymous_id"]]["accuracy"] == 0.5  # "unclear" leaves it out
    client.post(f"/api/review/answers/{listed[0]['id']}/judgement", json={"verdict": "correct", "note": ""})
    relisted = client.get("/api/review/answers", params={"episode": first}).json()
    assert [(a["verdict"], a["note"], a["marked_by"]) for a in relisted] == [
        ("correct", "", "researcher"),
        ("correct", "the fridge 1, indeed", "researcher"),
        ("wrong", "", "researcher"),
    ]
    assert relisted[1]["marked_at"] == marked.json()["marked_at"]
    # the episode's review shows the same beside each answer, and the facts beside each question
    reviewed = client.get(f"/api/review/episodes/{first}").json()["turns"]
    shown = [
        (t["facts"] == a["briefing"], t["question"]["answers"][0]) for t, a in zip(reviewed, relisted, strict=True)
    ]
    keys = ("auto", "reference", "verdict", "note", "marked_by", "marked_at")
    assert [(same, {k: answer[k] for k in keys}) for same, answer in shown] == [
        (True, {k: a[k] for k in keys}) for a in relisted
    ]

    # The human model, by the marks: right in the first room on the answer it agrees with, wrong where the person was
    # right and it disagreed; the answer marked wrong that it cannot be compared with says nothing of it.
    [bo_answer] = client.get("/api/review/answers", params={"volunteer": bo["anonymous_id"]}).json()
    client.post(f"/api/review/answers/{bo_answer['id']}/judgement", json={"verdict": "correct", "note": ""})
    table = client.get("/api/review/human-model").json()
    assert [(r["episode_id"], r["right"], r["asked"]) for r in table["rooms"]] == [(first, 1, 2), (second, 1, 1)]
    assert (table["mean"], table["std"]) == (0.75, 0.25)
    assert table["line"] == (
        "human model on the questions people were asked: 75.0% ± 25.0 over 2 rooms of up to 5 questions "
        "(per room: 50 100)"
    )
    assert [r["episode_id"] for r in client.get("/api/review/human-model", params={"rooms": 1}).json()["rooms"]] == [
        first
    ]
    assert client.get("/api/review/human-model", params={"questions": 1}).json()["rooms"][0]["asked"] == 1
    assert client.get("/api/review/human-model", params={"env": "arm"}).json()["rooms"] == []


def test_marks_are_checked_and_need_the_researcher(client: TestClient) -> None:
    missing = client.post("/api/review/answers/999999/judgement", json={"verdict": "correct", "note": ""})
    assert missing.status_code == 404 and "999999" in missing.json()["detail"]
    bad = client.post("/api/review/answers/1/judgement", json={"verdict": "maybe", "note": ""})
    assert bad.status_code == 422 and "verdict" in bad.json()["detail"]
    for method, path in (
        ("get", "/api/review/volunteers"),
        ("get", "/api/review/answers"),
        ("get", "/api/review/human-model"),
        ("get", "/api/review/erasures"),
        ("post", "/api/review/volunteers/v-0/erase"),
    ):
        assert getattr(client, method)(path, headers={"Authorization": "Bearer wrong"}).status_code == 401


def test_a_paused_volunteer_is_offered_no_question(client: TestClient) -> None:
    paused, free = join(client), join(client)
    with connected(client, paused) as paused_socket, connected(client, free) as free_socket:
        response = client.post(f"/api/review/volunteers/{paused['anonymous_id']}/pause", json={"paused": True})
        assert response.status_code == 200 and response.json()["paused"] is True
        assert response.json()["id"] == paused["anonymous_id"]
        # Both are free and never had a question: the first to connect would get it, were they not paused.
        first = start(client)["id"]
        question = ask(client, first).json()["question_id"]
        assert free_socket.receive_json()["question_id"] == question
        waiting = ask(client, start(client)["id"]).json()["question_id"]
        free_socket.send_json({"type": "answer", "question_id": question, "text": "Here."})
        assert free_socket.receive_json()["late"] is False
        assert free_socket.receive_json()["question_id"] == waiting  # still not the paused one's, though they are free
        resumed = client.post(f"/api/review/volunteers/{paused['anonymous_id']}/pause", json={"paused": False})
        assert resumed.json()["paused"] is False
        third = ask(client, start(client)["id"]).json()["question_id"]
        assert paused_socket.receive_json()["question_id"] == third
    unknown = client.post("/api/review/volunteers/v-nobody/pause", json={"paused": True})
    assert unknown.status_code == 404
    assert client.post(f"/api/review/volunteers/{free['anonymous_id']}/pause", json={"paused": 1}).status_code == 422


def test_erasure_replaces_the_volunteers_text_keeps_the_structure_and_is_logged(client: TestClient) -> None:
    secret = "My name is Ada Lovelace, the pot is in cabinet 4"
    ada, other = join(client, "Ada"), join(client, "Cy")
    episode = start(client, variant="ambiguous")["id"]
    client.post(f"/api/episodes/{episode}/steps", json={"text": "think: I need a pot."})
    answer_questions(client, ada, episode, [lambda _: secret, lambda _: secret + " again"])
    answer_questions(client, other, episode, [lambda _: "Not erased."])
    quoting = {"kind": "chat", "request": {"model": "m"}, "prompt": [{"role": "user", "content": f"> {secret}\n"}]}
    quoting["reply"] = f"think: {secret} again, she said."
    client.post(f"/api/episodes/{episode}/steps", json={"text": "think: so.", "llm_calls": [quoting]})
    before = client.get(f"/api/episodes/{episode}").json()["turns"]
    question_id = client.get("/api/review/answers", params={"volunteer": ada["anonymous_id"]}).json()[0]["question_id"]

    erased = client.post(f"/api/review/volunteers/{ada['anonymous_id']}/erase")
    assert erased.status_code == 200
    assert {k: v for k, v in erased.json().items() if k != "erased_at"} == {
        "volunteer": ada["anonymous_id"],
        "erased_by": "researcher",
        "answers": 2,
        "turns": 2,
    }
    after = client.get(f"/api/episodes/{episode}").json()["turns"]
    assert [(t["index"], t["kind"], t["text"], t["actor"], t["volunteer"]) for t in after] == [
        (t["index"], t["kind"], t["text"], t["actor"], t["volunteer"]) for t in before
    ]
    assert [t["reply"] for t in after] == ["OK.", ERASED, ERASED, "Not erased.", "OK."]
    (call,) = client.get(f"/api/episodes/{episode}/turns/4/llm").json()["calls"]
    assert (call["prompt"][0]["content"], call["reply"]) == (f"> {ERASED}\n", f"think: {ERASED}, she said.")
    assert client.get(f"/api/questions/{question_id}").json()["observation"] == ERASED
    answers = client.get("/api/review/answers", params={"episode": episode}).json()
    assert [a["text"] for a in answers] == [ERASED, ERASED, "Not erased."]
    row = mine(client, ada)[ada["anonymous_id"]]
    assert (row["display_name"], row["paused"], row["answered"]) == (None, True, 2)
    exported = client.get("/api/review/export", params={"table": "answers"}).text
    exported += client.get("/api/review/export", params={"table": "turns"}).text
    exported += client.get("/api/review/export", params={"table": "questions"}).text
    assert "Lovelace" not in exported and "Not erased." in exported

    again = client.post(f"/api/review/volunteers/{ada['anonymous_id']}/erase").json()
    assert (again["answers"], again["turns"]) == (0, 0)
    log = [e for e in client.get("/api/review/erasures").json() if e["volunteer"] == ada["anonymous_id"]]
    assert [(e["answers"], e["turns"]) for e in log] == [(2, 2), (0, 0)]
    assert client.post("/api/review/volunteers/v-nobody/erase").status_code == 404
