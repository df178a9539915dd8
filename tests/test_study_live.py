"""The study, live, over the API: a run with people as a snapshot (its progress, episodes being played, questions
waiting, the study's volunteers and their figures), and the stream that pushes a new snapshot when a volunteer answers.

The run is made as a worker makes one (``tests/support/study.py``); its questions are asked over REST and answered by
volunteers on the real volunteers' socket."""

from __future__ import annotations

import json
import statistics
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from websockets.sync.client import connect

from askloop.backend.services.study import RECHECK_S
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN, evaluator_headers
from tests.support.database import rows
from tests.support.postgres import empty_postgres
from tests.support.served_volunteers import ask_without_waiting, volunteer_session
from tests.support.serving import running_server, serving_in_a_thread
from tests.support.study import study_run
from tests.support.volunteers import ask, connected, join, serving


def test_a_study_s_snapshot_shows_its_episodes_questions_and_volunteers(database_url: str) -> None:
    run_id, (first, second) = study_run(database_url, [3, 5], seed=2)
    with serving(database_url, run_concurrency=0) as client:
        invitation = client.post("/api/invitations", json={}).json()
        ada = join_by(client, invitation["code"], "Ada <b>")
        bob, absent = join(client), join(client)  # the absent one never connects nor answers: not of the study
        with connected(client, ada) as socket:
            for reply in ("In the cabinet 1.", "On the <i>countertop</i> 2."):
                assert ask(client, first, "ask: Where is the pot?").status_code == 202
                offered = socket.receive_json()
                socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": reply})
                assert socket.receive_json()["late"] is False
            assert ask(client, second, "ask: <script>where</script> is the mug?").status_code == 202
            holding = socket.receive_json()
            assert holding["episode_id"] == second
            with connected(client, bob):
                time.sleep(0.3)  # a moment of waiting for the question
                study = client.get(f"/api/review/runs/{run_id}/study")
                assert study.status_code == 200, study.text
                snapshot = study.json()

    assert (snapshot["run_id"], snapshot["status"]) == (run_id, "running")
    assert snapshot["progress"] | {"total": 2, "running": 2, "done": 0} == snapshot["progress"]
    assert [(e["id"], e["room"], e["seed"], e["turns"], e["waiting"]) for e in snapshot["episodes"]] == [
        (first, 3, 2, 2, False),
        (second, 5, 2, 0, True),
    ]
    (waiting,) = snapshot["questions"]
    assert (waiting["id"], waiting["episode_id"], waiting["kind"], waiting["held_by"]) == (
        holding["question_id"],
        second,
        "question",
        ada["anonymous_id"],
    )
    assert waiting["text"] == "ask: <script>where</script> is the mug?" and 0.3 <= waiting["waited_s"] < 30
    seconds = [taken for (taken,) in rows(database_url, "SELECT seconds_to_answer FROM answers ORDER BY id")]
    people = {v["id"]: v for v in snapshot["volunteers"]}
    assert list(people) == [ada["anonymous_id"], bob["anonymous_id"]] and absent["anonymous_id"] not in people
    assert people[ada["anonymous_id"]] == {
        "id": ada["anonymous_id"],
        "display_name": "Ada <b>",
        "state": "holding",
        "paused": False,
        "holding": holding["question_id"],
        "invitation_id": invitation["id"],
        "answered": 2,
        "median_seconds_to_answer": statistics.median(seconds),
        "gold_accuracy": None,
    }
    assert (people[bob["anonymous_id"]]["state"], people[bob["anonymous_id"]]["answered"]) == ("idle", 0)
    assert people[bob["anonymous_id"]]["median_seconds_to_answer"] is None
    assert snapshot["invitations"] == [{"id": invitation["id"], "uses": 1, "max_uses": None}]


def test_after_they_leave_the_study_s_volunteers_are_offline_and_only_those_who_answered_stay(
    database_url: str,
) -> None:
    run_id, (episode,) = study_run(database_url, [7])
    with serving(database_url, run_concurrency=0) as client:
        ada, bob = join(client), join(client)
        with connected(client, ada) as socket, connected(client, bob):
            assert ask(client, episode, "ask: Where is the apple?").status_code == 202
            offered = socket.receive_json()
            socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": "In the fridge."})
            assert socket.receive_json()["late"] is False
        snapshot = client.get(f"/api/review/runs/{run_id}/study").json()
    assert [(v["id"], v["state"], v["answered"]) for v in snapshot["volunteers"]] == [
        (ada["anonymous_id"], "offline", 1)
    ]
    assert snapshot["questions"] == [] and snapshot["episodes"][0]["turns"] == 1


def test_only_the_researcher_reads_a_study_and_a_missing_run_is_a_404(client: TestClient) -> None:
    evaluator = evaluator_headers(client)
    for path in ("study", "study/events"):
        missing = client.get(f"/api/review/runs/0123456789abcdef/{path}")
        assert missing.status_code == 404 and "does not exist" in missing.json()["detail"], path
        refused = client.get(f"/api/review/runs/0123456789abcdef/{path}", headers=evaluator)
        assert refused.status_code == 403 and refused.json()["detail"]
        assert client.get(f"/api/review/runs/0123456789abcdef/{path}", headers={"Authorization": ""}).status_code == 401
    bad = client.get("/api/review/runs/not a run!/study")
    assert bad.status_code == 422 and bad.json()["errors"]


def test_the_stream_pushes_a_new_snapshot_when_a_volunteer_answers(tmp_path: Any) -> None:
    database_url = f"sqlite:///{tmp_path / 'study.db'}"
    with serving_in_a_thread(database_url, run_concurrency=0) as base:
        run_id, (episode,) = study_run(database_url, [4])
        session = volunteer_session(base)
        with snapshots(base, run_id) as received:
            first = received.get()
            assert first["volunteers"] == [] and first["episodes"][0]["turns"] == 0
            with connect(base.replace("http", "ws") + "/api/volunteers/socket") as socket:
                socket.send(json.dumps({"type": "hello", "session": session}))
                welcome = json.loads(socket.recv(timeout=15))
                online = received.get()
                assert [(v["id"], v["state"]) for v in online["volunteers"]] == [(welcome["anonymous_id"], "idle")]
                ask_without_waiting(base, episode, "ask: Where is the pot?")
                offered = json.loads(socket.recv(timeout=15))
                holding = received.until(lambda s: s["volunteers"][0]["state"] == "holding")
                assert holding["questions"][0]["held_by"] == welcome["anonymous_id"]
                socket.send(json.dumps({"type": "answer", "question_id": offered["question_id"], "text": "Here."}))
                assert json.loads(socket.recv(timeout=15))["late"] is False
                started = time.monotonic()
                answered = received.until(lambda s: s["volunteers"][0]["answered"] == 1)
                assert time.monotonic() - started < 3, "pushed when it changed, not at the next recheck"
                assert answered["questions"] == [] and answered["episodes"][0]["turns"] == 1


@pytest.mark.postgres
@pytest.mark.slow
def test_a_stream_on_one_process_hears_of_a_volunteer_on_another(postgres_url: str) -> None:
    """On PostgreSQL with two server processes: the volunteer connects to and answers through the other process than
    the one that streams, and each change reaches the stream by the notifier, well before its recheck."""
    empty_postgres(postgres_url)
    run_id, (episode,) = study_run(postgres_url, [2])
    settings = {"ASKLOOP_RUN_CONCURRENCY": "0"}
    with (
        running_server(postgres_url, settings=settings) as streams,
        running_server(postgres_url, settings=settings) as other,
    ):
        session = volunteer_session(other)
        with snapshots(streams, run_id) as received:
            assert received.get()["volunteers"] == []
            with connect(other.replace("http", "ws") + "/api/volunteers/socket") as socket:
                socket.send(json.dumps({"type": "hello", "session": session}))
                assert json.loads(socket.recv(timeout=15))["type"] == "welcome"
                started = time.monotonic()
                received.until(lambda s: [v["state"] for v in s["volunteers"]] == ["idle"])
                assert time.monotonic() - started < 3, "told by the other process, not read at the recheck"
                ask_without_waiting(streams, episode, "ask: Where is the soap?")
                offered = json.loads(socket.recv(timeout=15))
                socket.send(json.dumps({"type": "answer", "question_id": offered["question_id"], "text": "Sink."}))
                assert json.loads(socket.recv(timeout=15))["late"] is False
                started = time.monotonic()
                answered = received.until(lambda s: s["volunteers"][0]["answered"] == 1)
                assert time.monotonic() - started < 3, "told by the other process, not read at the recheck"
                assert answered["questions"] == [] and answered["episodes"][0]["turns"] == 1


@pytest.mark.slow
def test_a_quiet_stream_sends_heartbeats_and_no_snapshot_again_when_nothing_changed(tmp_path: Any) -> None:
    database_url = f"sqlite:///{tmp_path / 'study.db'}"
    with serving_in_a_thread(database_url, run_concurrency=0, study_heartbeat_s=0.4) as base:
        run_id, _ = study_run(database_url, [4])
        with snapshots(base, run_id) as received:
            received.get()
            time.sleep(RECHECK_S + 1)  # read again at least once meanwhile: the same study
            assert received.pending() == 0 and received.heartbeats >= 8


@pytest.mark.slow
def test_a_stream_ends_when_the_review_session_it_was_opened_with_does(tmp_path: Any) -> None:
    database_url = f"sqlite:///{tmp_path / 'study.db'}"
    with serving_in_a_thread(database_url, run_concurrency=0) as base, httpx.Client(base_url=base, timeout=30) as page:
        run_id, _ = study_run(database_url, [4])
        assert page.post("/api/review/session", json={"token": RESEARCHER_TOKEN}).status_code == 200
        events = f"/api/review/runs/{run_id}/study/events"
        with page.stream("GET", events) as stream:
            lines = stream.iter_lines()
            first = next(line for line in lines if line.startswith("data: "))
            assert json.loads(first.removeprefix("data: "))["run_id"] == run_id
            assert page.delete("/api/review/session").status_code == 204
            signed_out = time.monotonic()
            assert not [line for line in lines if line.startswith("data: ")]  # until the server ends it
            assert time.monotonic() - signed_out < RECHECK_S + 3
        assert page.get(events).status_code == 401


class Received:
    """The snapshots a stream pushed, in order, taken by the test as they come, and how many heartbeats came."""

    def __init__(self) -> None:
        self._items: list[dict[str, Any]] = []
        self._arrived = threading.Condition()
        self.heartbeats = 0

    def pending(self) -> int:
        with self._arrived:
            return len(self._items)

    def put(self, snapshot: dict[str, Any]) -> None:
        with self._arrived:
            self._items.append(snapshot)
            self._arrived.notify_all()

    def get(self, timeout: float = 15) -> dict[str, Any]:
        with self._arrived:
            assert self._arrived.wait_for(lambda: self._items, timeout), "no snapshot came"
            return self._items.pop(0)

    def until(self, wanted: Any, timeout: float = 15) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while not wanted(snapshot := self.get(max(deadline - time.monotonic(), 0.01))):
            pass
        return snapshot


def join_by(client: TestClient, code: str, name: str) -> dict[str, Any]:
    """A volunteer who joins by the invitation ``code``, as its link's page does (no researcher's token)."""
    version = client.get("/api/volunteers/consent").json()["version"]
    body = {"consent": True, "consent_version": version, "display_name": name, "invite": code}
    joined = client.post("/api/volunteers", json=body, headers={"Authorization": ""})
    assert joined.status_code == 201, joined.text
    return dict(joined.json())


@contextmanager
def snapshots(base: str, run_id: str) -> Iterator[Received]:
    """The study's event stream, read in a thread: each ``snapshot`` event's data as it arrives."""
    received = Received()
    url = f"{base}/api/review/runs/{run_id}/study/events"
    with (
        httpx.Client(headers=RESEARCHER_HEADERS, timeout=httpx.Timeout(30, read=60)) as client,
        client.stream("GET", url) as response,
    ):
        assert response.status_code == 200 and response.headers["content-type"].startswith("text/event-stream")

        def read() -> None:
            event = None
            try:
                for line in response.iter_lines():
                    if line == ": heartbeat":
                        received.heartbeats += 1
                    elif line.startswith("event: "):
                        event = line.removeprefix("event: ")
                    elif line.startswith("data: ") and event == "snapshot":
                        received.put(json.loads(line.removeprefix("data: ")))
            except (httpx.HTTPError, RuntimeError):
                pass  # closed when the test is done with it

        reading = threading.Thread(target=read, daemon=True)
        reading.start()
        yield received
    reading.join(10)
