"""The paper's results by answerer: the same agent on the same rooms answered by the human model, the LLM human model
(the loopback OpenAI-protocol server) and a volunteer (over the volunteers' socket) gives a row per answerer, in
``GET /api/runs/{id}/results``, the review's comparison and ``askloop report``; and from the volunteers' answers the
human model's accuracy on the questions they were asked, by the automatic score overridden by the researcher's mark.

Runs do not take volunteers yet (``POST /api/runs`` refuses them), so the volunteers' episodes are played one by one
over REST and stored as a finished study run holds them: a run whose items are those episodes (``study_run``). The
rooms are played as the Ambiguous variant, where the expert asks where the object is and then which one is wanted.
"""

from __future__ import annotations

import queue
import secrets
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from askloop import sim
from askloop.agents import episode_config, make_agent, rollout
from askloop.backend.cli import main
from askloop.backend.core.config import get_settings
from askloop.backend.models import Run, RunItem
from askloop.backend.services.result_answerers import JudgedAnswer, answerer_label, answerer_rank, human_model_row
from askloop.backend.services.volunteer_review import AnswerRow, model_right_by_mark_or_score
from askloop.sim.core import classify
from tests.support.auth import RESEARCHER_TOKEN, evaluator_headers
from tests.support.llm import FAST
from tests.support.openai_stub import scripted_openai
from tests.support.rest_episode import RestEpisode, row_id
from tests.support.runs import wait_for
from tests.support.serving import serving_in_a_thread
from tests.support.volunteers import connected, join, listened, serving

ROOMS = [3, 7]
"""Room 3 asks where the bread is, then which bread; room 7 where the watch is, then which watch (after "Any." the
expert takes the watches in turn, and the first it reaches is a wanted one)."""
WORLD = {"env": "alfworld", "split": "id", "max_steps": 15, "variant": "ambiguous"}
AGENT = "expert-asker"
TIMEOUT_S = 3
"""``volunteer_then_model``'s: the volunteer answers well within it, and nobody's question waits it out."""
WAIT_S = 60
"""How long a question or a played episode is waited for before the test fails saying which."""
Reply = Callable[[dict[str, Any]], str]


def reference(offered: dict[str, Any]) -> str:
    """The human model's answer to the offered question, from the facts the volunteer is shown."""
    _, body = classify(offered["question"])
    return sim.spec("alfworld").default_answerer()(body, offered["briefing"])


def a_wrong_place_first(offered: dict[str, Any]) -> str:
    """The human model's answer after a place it does not name: the score disagrees, and the agent (which keeps the
    last place it hears of) still finds the object."""
    found = reference(offered)
    first = found.split(" is in ")[0]
    return f"{first} is in cabinet 9. {found}" if " is in " in found else found


def played_run(client: TestClient, headers: dict[str, str] | None = None, **body: Any) -> str:
    """A run of the agent on ``ROOMS``, played to its end by the server's worker (started with ``headers``' token)."""
    created = client.post(
        "/api/runs", json={**WORLD, "agent": {"name": AGENT}, "rooms": ROOMS, **body}, headers=headers
    )
    assert created.status_code == 202, created.text
    run = wait_for(client, created.json()["id"])
    assert run["status"] == "done", run
    return str(run["id"])


def received(messages: queue.Queue[Any], what: str) -> dict[str, Any]:
    """The volunteer's next message (of ``listened(socket)``); fails after ``WAIT_S`` seconds naming ``what`` was
    awaited, never hangs."""
    try:
        return messages.get(timeout=WAIT_S)
    except queue.Empty:
        pytest.fail(f"no {what} on the volunteer's socket in {WAIT_S} s")


def answered_episode(
    client: TestClient,
    socket: Any,
    messages: queue.Queue[Any],
    room: int,
    answerer: str,
    replies: list[Reply],
    **body: Any,
) -> str:
    """The agent played in ``room`` over REST while the volunteer on ``socket`` (sent ``messages``) answers its
    questions, in order."""
    episode: dict[str, Any] = {}

    def play() -> None:
        agent = make_agent(AGENT, **episode_config(AGENT, **WORLD))
        rest = RestEpisode(
            client, {**WORLD, "seed": room, "answerer": answerer, "agent": AGENT, **body}, agent, wait=20
        )
        episode.update(id=rest.id, won=rollout(agent, rest).won)

    playing = threading.Thread(target=play, daemon=True)
    playing.start()
    for number, reply in enumerate(replies, start=1):
        offered = received(messages, f"question {number} of room {room}")
        assert offered["type"] == "question", offered
        socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": reply(offered)})
        acknowledged = received(messages, f"acknowledgement of room {room}'s answer {number}")
        assert acknowledged.get("type") == "answered" and acknowledged["late"] is False, acknowledged
    playing.join(timeout=WAIT_S)
    assert not playing.is_alive(), f"room {room}'s episode did not end in {WAIT_S} s"
    assert episode["won"], episode
    return str(episode["id"])


def unanswered_episode(client: TestClient, room: int) -> str:
    """``volunteer_then_model`` with nobody connected: the human model answers each question after the timeout."""
    agent = make_agent(AGENT, **episode_config(AGENT, **WORLD))
    body = {**WORLD, "seed": room, "answerer": "volunteer_then_model", "answer_timeout_s": TIMEOUT_S, "agent": AGENT}
    rest = RestEpisode(client, body, agent, wait=20)
    assert rollout(agent, rest).won
    return rest.id


def study_run(client: TestClient, episodes: list[str], **episode: Any) -> str:
    """A finished run whose items are these episodes (rooms ``ROOMS``, agent seed 0), as a study stores them."""
    run_id = secrets.token_hex(8)
    with client.app.state.session_factory() as session:  # type: ignore[attr-defined]
        session.add(
            Run(
                id=run_id,
                status="done",
                agent_name=AGENT,
                agent_config={"name": AGENT},
                agent_options={},
                episode={**WORLD, **episode},
                rooms=ROOMS,
                seeds=[0],
                code_version="test",
            )
        )
        session.flush()
        for number, (room, episode_id) in enumerate(zip(ROOMS, episodes, strict=True)):
            row = row_id(client.app, episode_id)
            session.add(RunItem(run_id=run_id, number=number, room=room, seed=0, status="done", episode_id=row))
        session.commit()
    return run_id


def answers(client: TestClient, episode_id: str) -> list[dict[str, Any]]:
    return client.get("/api/review/answers", params={"episode": episode_id}).json()


def report(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], database_url: str, *argv: str) -> str:
    """``askloop report *argv``, on this database unless ``argv`` names a server."""
    monkeypatch.setenv("ASKLOOP_DATABASE_URL", database_url)
    get_settings.cache_clear()
    with pytest.raises(SystemExit) as exit_code:
        main(["report", *argv])
    get_settings.cache_clear()
    out, err = capsys.readouterr()
    assert exit_code.value.code in (0, None), err
    return out


def test_the_same_rooms_answered_by_each_answerer_give_a_row_each_and_the_human_model_s_accuracy(
    database_url: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    with scripted_openai() as human, serving(database_url) as client:
        human.script(*["I don't know."] * 4)  # the LLM human model knows nothing: the agent finds nothing
        by_model = played_run(client)
        llm = {"base_url": human.base_url, "model": "human-model", **FAST}
        by_llm = played_run(client, answerer="llm_model", answerer_llm=llm)
        volunteer = join(client)
        with connected(client, volunteer) as socket:
            messages = listened(socket)
            asked = [
                answered_episode(client, socket, messages, 3, "volunteer", [reference, reference]),
                answered_episode(
                    client, socket, messages, 7, "volunteer", [a_wrong_place_first, lambda offered: "Any."]
                ),
            ]
            first_then_model = answered_episode(
                client, socket, messages, 3, "volunteer_then_model", [reference, reference], answer_timeout_s=TIMEOUT_S
            )
        by_people = study_run(client, asked, answerer="volunteer")
        then_model = [first_then_model, unanswered_episode(client, 7)]
        by_people_then_model = study_run(
            client, then_model, answerer="volunteer_then_model", answer_timeout_s=TIMEOUT_S
        )

        # Each run's results name its answerer; the volunteers' give the human model's accuracy, by the scores.
        model_tables = client.get(f"/api/runs/{by_model}/results").json()["tables"]
        assert [(row["answerer"], row["all"]["mean"]) for row in model_tables["success"]] == [("model", 100.0)]
        assert model_tables["human_model"] == []
        llm_tables = client.get(f"/api/runs/{by_llm}/results").json()["tables"]
        assert [(row["answerer"], row["all"]["mean"]) for row in llm_tables["success"]] == [
            ("llm_model / human-model", 0.0)
        ]
        assert [row["by_actor"] for row in llm_tables["questions"]] == [{"llm_model": 2}]
        people = client.get(f"/api/runs/{by_people}/results").json()["tables"]
        assert [row["by_actor"] for row in people["questions"]] == [{"volunteer": 4}]
        (accuracy,) = people["human_model"]
        # Room 3: the volunteer agrees with the human model twice (right); room 7: disagrees on the place (wrong), and
        # "Any." names no watch to compare with the wanted ones: not checkable.
        assert accuracy["accuracy"] == {"mean": 50.0, "std": 50.0, "n": 2}
        assert [(room["right"], room["counted"]) for room in accuracy["rooms"]] == [(2, 2), (0, 1)]
        assert [room["episode_id"] for room in accuracy["rooms"]] == asked
        assert (accuracy["counted"], accuracy["by_mark"], accuracy["by_score"], accuracy["left_out"]) == (3, 0, 3, 1)
        then = client.get(f"/api/runs/{by_people_then_model}/results").json()["tables"]
        (questions,) = then["questions"]
        assert questions["answerer"] == "volunteer_then_model / 3 s"
        assert questions["by_actor"] == {
            "volunteer": 2,
            "model": 2,
        }  # room 7's two, by the human model after the timeout

        # The researcher marks room 3's first answer wrong: the human model, which agreed with it, was wrong there.
        mine, _ = answers(client, asked[0])
        assert mine["auto"] == "agrees"
        marked = client.post(f"/api/review/answers/{mine['id']}/judgement", json={"verdict": "wrong", "note": ""})
        assert marked.status_code == 200, marked.text
        (accuracy,) = client.get(f"/api/runs/{by_people}/results").json()["tables"]["human_model"]
        assert accuracy["accuracy"] == {"mean": 25.0, "std": 25.0, "n": 2}
        assert (accuracy["counted"], accuracy["by_mark"], accuracy["by_score"]) == (3, 1, 2)

        # The review's comparison of the four runs: one set of tables, a row per answerer, the human model first.
        runs = [by_people_then_model, by_people, by_llm, by_model]
        compared = client.get("/api/review/comparison", params=[("runs", run) for run in runs])
        assert compared.status_code == 200, compared.text
        body = compared.json()
        assert [row[0] for row in body["summary"]["rows"]] == runs
        assert [row[2] for row in body["summary"]["rows"]] == [
            "volunteer_then_model / 3 s",
            "volunteer",
            "llm_model / human-model",
            "model",
        ]
        success = body["tables"][0]
        assert success["header"][:4] == ["agent", "answerer", "variant", "split"]
        assert [(row[1], row[-2], row[-1]) for row in success["rows"]] == [
            ("model", "100.0 ± 0.0", "2"),
            ("llm_model / human-model", "0.0 ± 0.0", "2"),
            ("volunteer", "100.0 ± 0.0", "2"),
            ("volunteer_then_model / 3 s", "100.0 ± 0.0", "2"),
        ]
        human_model = body["tables"][-1]
        assert human_model["title"].startswith("The human model's accuracy (%) on the questions volunteers were asked")
        # Room 3 twice (one of two marked wrong; both agreed in volunteer_then_model), room 7 (disagreed): 50, 0, 100.
        assert human_model["rows"] == [["alfworld", "50.0 ± 40.8", "3", "5", "1", "4", "1", "50 0 100"]]
        evaluator = evaluator_headers(client)
        evaluators = [played_run(client, evaluator), played_run(client, evaluator, max_steps=14)]
        for bad in ([by_model], [by_model, by_model], [by_model, "0123456789abcdef"]):
            refused = client.get("/api/review/comparison", params=[("runs", run) for run in bad])
            assert refused.status_code in (404, 422) and refused.json()["detail"], bad

    # askloop report pools the runs' episodes: the same rows, and the human model's accuracy with mean ± std.
    printed = report(monkeypatch, capsys, database_url, by_model, by_llm, by_people)
    assert "| expert-asker | model | ambiguous | id | 100.0 ± 0.0 | 100.0 ± 0.0 | 100.0 ± 0.0 | 2 |" in printed
    assert (
        "| expert-asker | llm_model / human-model | ambiguous | id | 0.0 ± 0.0 | 0.0 ± 0.0 | 0.0 ± 0.0 | 2 |" in printed
    )
    assert "| expert-asker | volunteer | ambiguous | id | 100.0 ± 0.0 | 100.0 ± 0.0 | 100.0 ± 0.0 | 2 |" in printed
    assert "| alfworld | 25.0 ± 25.0 | 2 | 3 | 1 | 2 | 1 | 50 0 |" in printed
    with serving_in_a_thread(database_url) as base:  # the same, from the server with the researcher's token
        server = ["--server", base, "--token", RESEARCHER_TOKEN]
        assert report(monkeypatch, capsys, database_url, by_model, by_llm, by_people, *server) == printed
        key = evaluator["Authorization"].removeprefix("Bearer ")
        apart = report(monkeypatch, capsys, database_url, *evaluators, "--server", base, "--token", key)
    # an evaluator's key reads its own runs, not the review's comparison: each run's tables apart
    assert [line for line in apart.splitlines() if line.startswith("## run")] == [f"## run {r}" for r in evaluators]


@pytest.mark.parametrize(
    ("verdict", "auto", "model_answered", "right"),
    [
        (None, "agrees", True, True),  # no mark: the automatic score
        (None, "disagrees", True, False),
        (None, "not checkable", False, None),
        ("correct", "agrees", True, True),  # the mark overrides the score
        ("correct", "disagrees", True, False),
        ("correct", "not checkable", False, False),  # the person was right, the human model could not answer
        ("correct", "not checkable", True, None),
        ("wrong", "agrees", True, False),
        ("wrong", "disagrees", True, None),
        ("unclear", "agrees", True, None),
    ],
)
def test_the_human_model_is_judged_by_the_mark_else_by_the_score(
    verdict: str | None, auto: str, model_answered: bool, right: bool | None
) -> None:
    stored = {field: None for field in AnswerRow.__dataclass_fields__} | {"verdict": verdict}
    row = AnswerRow(**stored | {"auto": auto, "model_answered": model_answered})
    assert model_right_by_mark_or_score(row) is right


def test_an_answerer_is_named_with_what_sets_it_apart() -> None:
    assert answerer_label("model", {}) == "model"
    assert answerer_label("llm_model", {"answerer_llm": {"model": "gpt-4o"}}) == "llm_model / gpt-4o"
    assert answerer_label("volunteer_then_model", {"answer_timeout_s": 60}) == "volunteer_then_model / 60 s"
    labels = ["volunteer", "volunteer_then_model / 5 s", "llm_model / b", "model", "llm_model / a"]
    assert sorted(labels, key=answerer_rank) == [
        "model",
        "llm_model / a",
        "llm_model / b",
        "volunteer",
        "volunteer_then_model / 5 s",
    ]
    answers = [JudgedAnswer(True, marked=False), JudgedAnswer(None, marked=False), JudgedAnswer(False, marked=True)]
    row = human_model_row("arm", [("a", answers), ("b", [JudgedAnswer(None, marked=True)])])
    assert row is not None and [(room.episode_id, room.right, room.counted) for room in row.rooms] == [("a", 1, 2)]
    assert (row.accuracy.mean, row.counted, row.by_mark, row.by_score, row.left_out) == (50.0, 2, 1, 1, 2)
    assert human_model_row("arm", [("b", [JudgedAnswer(None, marked=False)])]) is None


def test_a_report_with_no_finished_episode_says_so_and_writes_nothing(
    database_url: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    with serving(database_url) as client:
        running = [client.post("/api/episodes", json={**WORLD, "seed": room}).json()["id"] for room in ROOMS]
        run_id = study_run(client, running)
    out = tmp_path / "report"
    monkeypatch.setenv("ASKLOOP_DATABASE_URL", database_url)
    get_settings.cache_clear()
    with pytest.raises(SystemExit) as exit_code:
        main(["report", run_id, "--csv", str(out / "tables.csv"), "--png", str(out)])
    get_settings.cache_clear()
    printed, err = capsys.readouterr()
    assert exit_code.value.code in (0, None), err
    assert run_id in printed and "## run" not in printed  # the run's summary row, and no table
    assert f"no episode of run {run_id} is finished yet: no tables" in err
    assert "nothing written (--csv, --png)" in err and not out.exists()
