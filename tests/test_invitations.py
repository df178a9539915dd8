"""Study invitations through the API and the volunteers' socket, on SQLite and PostgreSQL: the study's runs, the quota,
expiry, revocation (a held question going to someone else), a participant pool's ids kept for researchers only, the
completion link, and the time on task in the stats and the export."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from askloop.backend.cli.serve import local_trials_code
from askloop.backend.models import Volunteer
from askloop.backend.schemas.worlds import HouseholdEpisodeCreate
from askloop.backend.services import invitations
from askloop.backend.store.runs import volunteers_of
from tests.support.auth import RESEARCHER_HEADERS, evaluator_headers
from tests.support.database import rows
from tests.support.postgres import empty_postgres
from tests.support.served_volunteers import greeted, volunteer_session
from tests.support.serving import running_server
from tests.support.volunteers import ask, connected, join, receive_json, serving, start

NOBODY = {"Authorization": ""}
"""A volunteer's own requests carry no token: they join with an invitation."""
COMPLETION = "https://app.prolific.com/submissions/complete?cc=C1A2B3C4"
PROLIFIC = {"PROLIFIC_PID": "5f1e2d3c4b5a69788796a5b4", "STUDY_ID": "65a0b1c2d3e4f5a6b7c8d9e0", "SESSION_ID": "s-77aa"}
HOUSEHOLD_RUN = {"env": "alfworld", "agent": {"name": "expert-asker"}, "rooms": [3]}


@pytest.fixture
def client(database_url: str) -> Iterator[TestClient]:
    with serving(database_url, run_concurrency=0) as test_client:  # runs stay queued: their studies go on
        yield test_client


def invite(client: TestClient, **settings: Any) -> dict[str, Any]:
    response = client.post("/api/invitations", json=settings)
    assert response.status_code == 201, response.text
    return response.json()


def join_by(client: TestClient, invitation: dict[str, Any], **external_ids: str) -> dict[str, Any]:
    """A volunteer joining with the invitation's code, and the participant pool's parameters of its link."""
    version = client.get("/api/volunteers/consent").json()["version"]
    body = {"consent": True, "consent_version": version, "invite": invitation["code"], "external_ids": external_ids}
    response = client.post("/api/volunteers", json=body, headers=NOBODY)
    assert response.status_code == 201, response.text
    return response.json()


def refused_join(client: TestClient, invitation: dict[str, Any]) -> str:
    version = client.get("/api/volunteers/consent").json()["version"]
    body = {"consent": True, "consent_version": version, "invite": invitation["code"]}
    response = client.post("/api/volunteers", json=body, headers=NOBODY)
    assert response.status_code == 403, response.text
    return str(response.json()["detail"])


def queued_run(client: TestClient) -> str:
    response = client.post("/api/runs", json=HOUSEHOLD_RUN)
    assert response.status_code == 202, response.text
    return str(response.json()["id"])


def run_episode(client: TestClient, run_id: str) -> str:
    """A volunteer-answered household episode of the run, created as the run's worker creates its episodes."""
    app: Any = client.app
    with app.state.session_factory() as session:
        options = HouseholdEpisodeCreate(env="alfworld", seed=5, answerer="volunteer")
        episode, _ = app.state.episodes.create(session, options, run_id=run_id)
        return str(episode.public_id)


def answer_next(socket: Any, text: str = "In the drawer.") -> dict[str, Any]:
    """Answer the question that comes next on the socket; the question."""
    offered = socket.receive_json()
    assert offered["type"] == "question", offered
    socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": text})
    stored = socket.receive_json()
    assert (stored["type"], stored["late"]) == ("answered", False), stored
    return dict(offered)


def test_an_invitation_is_refused_for_unknown_runs_links_that_are_not_web_addresses_and_a_past_expiry(
    client: TestClient,
) -> None:
    run = queued_run(client)
    unknown = client.post("/api/invitations", json={"runs": [run, "nosuchrun"]})
    assert unknown.status_code == 422 and "'nosuchrun'" in unknown.json()["detail"]
    assert run not in unknown.json()["detail"]
    for field in ("completion_url", "screened_out_url"):
        for url in ("javascript:alert(1)", "ftp://files.example/x", "https://", "https://a.example/x y"):
            bad = client.post("/api/invitations", json={field: url})
            assert bad.status_code == 422 and field in json.dumps(bad.json()), (field, url, bad.text)
    past = (datetime.now(UTC) - timedelta(minutes=1)).isoformat()
    gone = client.post("/api/invitations", json={"expires_at": past})
    assert gone.status_code == 422 and "expires_at is in the past" in gone.json()["detail"]
    naive = client.post("/api/invitations", json={"expires_at": "2099-01-01T00:00:00"})
    assert naive.status_code == 422 and "expires_at" in json.dumps(naive.json())
    assert client.post("/api/invitations", json={"questions_per_volunteer": 0}).status_code == 422
    far = client.post("/api/invitations", json={"expires_at": "9999-12-31T23:59:00-23:00"})
    assert far.status_code == 422 and "before the year 9000" in json.dumps(far.json())
    assert client.get("/api/invitations").json() == []  # nothing refused was stored

    until = (datetime.now(UTC) + timedelta(days=7)).replace(microsecond=0)
    made = invite(
        client,
        runs=[run, run],
        max_uses=50,
        expires_at=until.isoformat(),
        questions_per_volunteer=10,
        completion_url=COMPLETION,
        screened_out_url="https://app.prolific.com/submissions/complete?cc=SCREENED",
    )
    assert made["link"] == f"/volunteer?invite={made['code']}"
    [listed] = client.get("/api/invitations").json()
    assert "code" not in listed and {k: v for k, v in made.items() if k not in ("code", "link")} == listed
    assert (listed["runs"], listed["uses"], listed["max_uses"], listed["questions_per_volunteer"]) == ([run], 0, 50, 10)
    assert datetime.fromisoformat(listed["expires_at"]) == until
    assert (listed["revoked"], listed["revoked_at"], listed["expired"]) == (False, None, False)
    assert listed["completion_url"] == COMPLETION
    evaluator = evaluator_headers(client)
    assert client.get("/api/invitations", headers=evaluator).status_code == 403
    assert client.delete(f"/api/invitations/{listed['id']}", headers=evaluator).status_code == 403
    assert client.delete("/api/invitations/999").status_code == 404


def test_a_volunteer_who_answered_their_quota_is_offered_nothing_more_and_gets_the_completion_link(
    client: TestClient, database_url: str
) -> None:
    invitation = invite(client, questions_per_volunteer=2, completion_url=COMPLETION)
    volunteer = join_by(client, invitation, **PROLIFIC)
    episodes = [start(client, seed=seed)["id"] for seed in (1, 2, 3)]
    with connected(client, volunteer) as socket:
        for episode in episodes[:2]:
            assert ask(client, episode).status_code == 202
            answer_next(socket)
        assert socket.receive_json() == {"type": "finished", "reason": "quota", "completion_url": COMPLETION}
        assert ask(client, episodes[2]).status_code == 202
        other = join(client)  # registered by the researcher: no quota
        with connected(client, other) as others:
            assert answer_next(others)["episode_id"] == episodes[2]  # the third question went to the other one
    with connected(client, volunteer) as socket:  # coming back, they are told at once
        assert socket.receive_json()["type"] == "finished"
    offered_to = rows(database_url, "SELECT v.anonymous_id FROM offers o JOIN volunteers v ON v.id = o.volunteer_id")
    assert offered_to.count((volunteer["anonymous_id"],)) == 2


def test_an_expired_invitation_admits_nobody_and_ends_the_study_for_those_who_joined(client: TestClient) -> None:
    expires = datetime.now(UTC) + timedelta(seconds=5)  # time to invite and join on a loaded machine (CI took 1.5 s)
    invitation = invite(client, expires_at=expires.isoformat(), completion_url=COMPLETION)
    volunteer = join_by(client, invitation)
    time.sleep(max(0.0, (expires - datetime.now(UTC)).total_seconds()) + 0.1)
    assert "this invitation has expired" in refused_join(client, invitation)
    episode = start(client)
    assert ask(client, episode["id"]).status_code == 202
    with connected(client, volunteer) as socket:
        assert socket.receive_json() == {"type": "finished", "reason": "ended", "completion_url": COMPLETION}
    [listed] = client.get("/api/invitations").json()
    assert (listed["expired"], listed["uses"]) == (True, 1)


def test_a_revoked_invitation_admits_nobody_and_a_question_its_volunteer_held_goes_to_someone_else(
    client: TestClient, database_url: str
) -> None:
    invitation = invite(client, completion_url=COMPLETION)
    volunteer = join_by(client, invitation)
    episode = start(client)
    with connected(client, volunteer) as socket:
        question_id = ask(client, episode["id"]).json()["question_id"]
        assert socket.receive_json()["question_id"] == question_id
        revoked = client.delete(f"/api/invitations/{invitation['id']}")
        assert revoked.status_code == 200 and revoked.json()["revoked"] is True
        assert socket.receive_json() == {"type": "withdrawn", "question_id": question_id, "reason": "revoked"}
        assert socket.receive_json() == {"type": "finished", "reason": "ended", "completion_url": COMPLETION}
        socket.send_json({"type": "answer", "question_id": question_id, "text": "Too late."})
        assert socket.receive_json()["late"] is True
        other = join(client)
        with connected(client, other) as others:
            assert answer_next(others, "On the shelf.")["question_id"] == question_id
    assert "withdrawn by the study's researcher" in refused_join(client, invitation)
    again = client.delete(f"/api/invitations/{invitation['id']}").json()
    assert again["revoked_at"] == revoked.json()["revoked_at"]  # revoked once
    assert rows(database_url, "SELECT ended FROM offers ORDER BY id") == [("expired",), ("answered",)]
    [turn] = client.get(f"/api/episodes/{episode['id']}").json()["turns"]
    assert (turn["reply"], turn["volunteer"]) == ("On the shelf.", other["anonymous_id"])


def test_the_local_trials_invitation_is_one_reused_on_every_start_until_a_researcher_revokes_it(
    client: TestClient,
) -> None:
    code = local_trials_code("a researcher token of some length")
    with client.app.state.session_factory() as session:
        assert invitations.for_local_trials(session, code) and invitations.for_local_trials(session, code)
    [local] = client.get("/api/invitations").json()
    assert (local["max_uses"], local["expires_at"], local["runs"]) == (None, None, [])
    join_by(client, {"code": code})
    assert local_trials_code("another token of some length") != code
    assert client.delete(f"/api/invitations/{local['id']}").status_code == 200
    with client.app.state.session_factory() as session:
        assert not invitations.for_local_trials(session, code)
    assert len(client.get("/api/invitations").json()) == 1


def test_a_study_s_volunteers_are_offered_only_its_runs_questions_until_its_runs_end(client: TestClient) -> None:
    study, other_run = queued_run(client), queued_run(client)
    invitation = invite(client, runs=[study], completion_url=COMPLETION)
    volunteer = join_by(client, invitation)
    outside, elsewhere, inside = start(client)["id"], run_episode(client, other_run), run_episode(client, study)
    with connected(client, volunteer) as socket:
        for episode in (outside, elsewhere, inside):  # the study's question last: it still comes first
            assert ask(client, episode).status_code == 202
        assert answer_next(socket)["episode_id"] == inside
        assert client.post(f"/api/runs/{study}/cancel").status_code == 200
        assert ask(client, start(client, seed=9)["id"]).status_code == 202  # something for the desk to route
        assert socket.receive_json() == {"type": "finished", "reason": "ended", "completion_url": COMPLETION}
    assert "this study has ended" in refused_join(client, invitation)
    app: Any = client.app
    with app.state.session_factory() as session:
        joined = select(Volunteer.anonymous_id).where(Volunteer.id.in_(volunteers_of(study)))
        assert list(session.scalars(joined)) == [volunteer["anonymous_id"]]
        assert list(session.scalars(select(Volunteer.id).where(Volunteer.id.in_(volunteers_of(other_run))))) == []


def waiting_screen(socket: Any) -> tuple[int, float | None]:
    """The figures of the volunteer's waiting screen, asked for again (``{"type": "queue"}``)."""
    socket.send_json({"type": "queue"})
    while (message := receive_json(socket, waiting_for="the waiting screen's figures"))["type"] != "queue":
        pass  # a question offered meanwhile
    return message["waiting"], message["average_s"]


def test_the_waiting_screen_counts_the_study_s_questions_and_says_what_waits_when_asked_again(
    client: TestClient,
) -> None:
    study, other_run = queued_run(client), queued_run(client)
    studied, anyone = join_by(client, invite(client, runs=[study])), join(client)
    for episode in (start(client)["id"], run_episode(client, other_run), run_episode(client, study)):
        assert ask(client, episode).status_code == 202
    with client.websocket_connect("/api/volunteers/socket") as socket:
        socket.send_json({"type": "hello", "session": studied["session"]})
        welcome = receive_json(socket, waiting_for="the welcome")
        assert (welcome["waiting"], welcome["average_s"], welcome["queue_refresh_s"]) == (1, None, 30)
        answer_next(socket)
        waiting, average_s = waiting_screen(socket)
        assert waiting == 0 and average_s is not None and average_s >= 0
    with client.websocket_connect("/api/volunteers/socket") as socket:
        socket.send_json({"type": "hello", "session": anyone["session"]})
        # every question: the household one and the other run's
        assert receive_json(socket, waiting_for="the welcome")["waiting"] == 2
        assert waiting_screen(socket) == (2, average_s)


def test_a_study_s_volunteer_is_told_at_once_when_its_run_finishes(database_url: str) -> None:
    """The run's last episode ends in the worker, after the last answer: the desk is woken to tell the volunteer, not
    left to its longest nap (30 s)."""
    with serving(database_url, run_concurrency=1) as client:
        run = client.post("/api/runs", json={**HOUSEHOLD_RUN, "answerer": "volunteer"})  # room 3: one question
        assert run.status_code == 202, run.text
        volunteer = join_by(client, invite(client, runs=[run.json()["id"]], completion_url=COMPLETION))
        with connected(client, volunteer) as socket:
            answer_next(socket, "It is in the fridge.")
            answered_at = time.monotonic()
            assert socket.receive_json() == {"type": "finished", "reason": "ended", "completion_url": COMPLETION}
            assert time.monotonic() - answered_at < 10
        assert client.get(f"/api/runs/{run.json()['id']}").json()["status"] == "done"


def test_a_participant_pool_s_ids_are_kept_for_researchers_with_the_time_on_task_and_never_reach_an_evaluator(
    client: TestClient,
) -> None:
    invitation = invite(client)
    version = client.get("/api/volunteers/consent").json()["version"]
    unknown = {
        "consent": True,
        "consent_version": version,
        "invite": invitation["code"],
        "external_ids": {"EMAIL": "a"},
    }
    assert client.post("/api/volunteers", json=unknown, headers=NOBODY).status_code == 422
    volunteer = join_by(client, invitation, **PROLIFIC, external_id="panel-42")
    evaluator = evaluator_headers(client)
    episode = client.post(
        "/api/episodes", json={"env": "alfworld", "seed": 5, "answerer": "volunteer"}, headers=evaluator
    ).json()["id"]
    with connected(client, volunteer) as socket:
        pending = client.post(
            f"/api/episodes/{episode}/steps",
            params={"wait": 0},
            json={"text": "ask: where is the mug?"},
            headers=evaluator,
        )
        time.sleep(0.5)  # held a while: the time on task counts it
        answer_next(socket)
    seen_by_evaluator = [
        client.get(f"/api/episodes/{episode}", headers=evaluator),
        client.get(f"/api/questions/{pending.json()['question_id']}", headers=evaluator),
        client.get("/api/episodes", headers=evaluator),
    ]
    for response in seen_by_evaluator:
        assert response.status_code == 200, response.text
        for secret in (*PROLIFIC.values(), "panel-42"):
            assert secret not in response.text
    for researchers_only in ("/api/review/volunteers", "/api/review/export?table=volunteers"):
        assert client.get(researchers_only, headers=evaluator).status_code in (401, 403)

    [stats] = client.get("/api/review/volunteers").json()
    assert stats["external_ids"] == {**PROLIFIC, "external_id": "panel-42"}
    assert stats["invitation_id"] == invitation["id"]
    joined, first, last = (datetime.fromisoformat(stats[k]) for k in ("joined_at", "first_answer_at", "last_answer_at"))
    assert joined <= first == last
    assert 0.3 <= stats["active_seconds"] < 30
    [exported] = [json.loads(line) for line in client.get("/api/review/export?table=volunteers").text.splitlines()]
    assert exported["anonymous_id"] == volunteer["anonymous_id"] and "session_hash" not in exported
    assert exported["external_ids"] == stats["external_ids"]
    assert exported["active_seconds"] == pytest.approx(stats["active_seconds"], abs=0.01)
    assert datetime.fromisoformat(exported["last_answer_at"]) == last
    header, line = client.get("/api/review/export?table=volunteers&format=csv").text.splitlines()
    assert "external_ids" in header and "active_seconds" in header and PROLIFIC["PROLIFIC_PID"] in line


@pytest.mark.postgres
@pytest.mark.slow  # two server processes of its own
def test_revoked_through_one_process_the_study_ends_for_its_volunteer_on_another(postgres_url: str) -> None:
    """Two server processes on one PostgreSQL: the volunteer's page on the second is told their study is over, and the
    question they held goes to a volunteer of the first."""
    empty_postgres(postgres_url)  # a question another test left pending would be offered first
    with running_server(postgres_url) as here, running_server(postgres_url) as there:
        api = httpx.Client(base_url=here, headers=RESEARCHER_HEADERS, timeout=30)
        invitation = api.post("/api/invitations", json={"completion_url": COMPLETION}).json()
        version = api.get("/api/volunteers/consent").json()["version"]
        joining = {"consent": True, "consent_version": version, "invite": invitation["code"]}
        session = httpx.post(f"{there}/api/volunteers", json=joining).json()["session"]
        with greeted(there, session) as socket:
            episode = api.post("/api/episodes", json={"env": "alfworld", "seed": 9, "answerer": "volunteer"}).json()
            asked = api.post(f"/api/episodes/{episode['id']}/steps", params={"wait": 0}, json={"text": "ask: where?"})
            assert json.loads(socket.recv(timeout=15))["question_id"] == asked.json()["question_id"]
            assert api.delete(f"/api/invitations/{invitation['id']}").status_code == 200
            told = json.loads(socket.recv(timeout=15))
            assert told == {"type": "finished", "reason": "ended", "completion_url": COMPLETION}
        with greeted(here, volunteer_session(here)) as other:
            offered = json.loads(other.recv(timeout=15))
            assert (offered["type"], offered["question_id"]) == ("question", asked.json()["question_id"])
