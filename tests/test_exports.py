"""Exports of what the episode filters select: JSONL and CSV as stored, the ABA-FT records, and ``askloop export``."""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from askloop.agents.dataset import collect, write_dataset
from askloop.backend.cli import main
from askloop.backend.models import Answer, Episode, Offer, Question, Turn
from tests.support.serving import ROOT
from tests.support.volunteers import ask, connected, join, start


def export(client: TestClient, **params: Any) -> str:
    response = client.get("/api/review/export", params=params)
    assert response.status_code == 200, response.text
    return response.text


def jsonl(text: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in text.splitlines()]


def stored(database_url: str, model: type, column: Any, value: Any) -> list[dict[str, Any]]:
    """The rows of ``model`` where ``column == value``, as an export writes them (timestamps in ISO 8601)."""
    engine = create_engine(database_url)
    with Session(engine) as session:
        names = [c.name for c in model.__table__.columns if c.name != "motion"]
        rows = session.scalars(select(model).where(column == value).order_by(model.id)).all()
        found = [{name: _exported(getattr(row, name)) for name in names} for row in rows]
    engine.dispose()
    return found


def _exported(value: Any) -> Any:
    return value.isoformat() if hasattr(value, "isoformat") else value


def cell(value: Any) -> str:
    """A JSON value as the CSV export writes it."""
    return "" if value is None else json.dumps(value) if isinstance(value, dict | list) else str(value)


def row_of(database_url: str, episode_id: str) -> int:
    """The row id behind an episode's public id: what the exported tables' ``episode_id`` holds."""
    (episode,) = stored(database_url, Episode, Episode.public_id, episode_id)
    return int(episode["id"])


def play(client: TestClient, episode_id: str, *turns: str) -> None:
    for text in turns:
        assert client.post(f"/api/episodes/{episode_id}/steps", json={"text": text}).status_code == 200


def test_exports_hold_exactly_the_rows_the_filters_select(client: TestClient, database_url: str) -> None:
    standard = client.post("/api/episodes", json={"env": "alfworld", "seed": 1}).json()["id"]
    play(client, standard, "think: 100% sure", "ask: where is the mug?", "look")
    ambiguous = client.post("/api/episodes", json={"env": "alfworld", "seed": 2, "variant": "ambiguous"}).json()["id"]
    play(client, ambiguous, 'think: a "quoted", comma\'d thought', "ask: where is the apple?", "inventory")
    volunteer = join(client, "Di")
    asked = start(client)["id"]
    with connected(client, volunteer) as socket:
        assert ask(client, asked).status_code == 202
        offered = socket.receive_json()
        socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": "In the drawer, 2nd one"})
        assert socket.receive_json()["late"] is False

    turns = jsonl(export(client, table="turns", variant="ambiguous"))
    assert turns == stored(database_url, Turn, Turn.episode_id, row_of(database_url, ambiguous))
    assert turns[0]["text"] == 'think: a "quoted", comma\'d thought' and "motion" not in turns[0]
    table = list(csv.reader(io.StringIO(export(client, table="turns", variant="ambiguous", format="csv"))))
    assert table[0] == list(turns[0]) and table[1:] == [[cell(v) for v in t.values()] for t in turns]
    [episode] = jsonl(export(client, table="episodes", text="100%"))
    assert episode == stored(database_url, Episode, Episode.public_id, standard)[0]
    assert export(client, table="episodes", text="1_0%") == ""  # the wildcards in the text are taken as text
    episodes = list(csv.DictReader(io.StringIO(export(client, table="episodes", format="csv", env="alfworld"))))
    assert [e["public_id"] for e in episodes] == [standard, ambiguous, asked]
    assert json.loads(episodes[1]["config"])["variant"] == "ambiguous"

    by_volunteer = {"answerer": "volunteer", "volunteer": volunteer["anonymous_id"]}
    assert jsonl(export(client, table="questions", **by_volunteer)) == stored(
        database_url, Question, Question.episode_id, row_of(database_url, asked)
    )
    [answer] = jsonl(export(client, table="answers", **by_volunteer))
    [answer_row] = stored(database_url, Answer, Answer.question_id, offered["question_id"])
    [question_row] = stored(database_url, Question, Question.id, offered["question_id"])
    [reviewed] = client.get("/api/review/answers", params={"volunteer": volunteer["anonymous_id"]}).json()
    assert {name: answer.pop(name) for name in ("auto", "reference")} == {  # the score the review pages show
        "auto": reviewed["auto"],
        "reference": reviewed["reference"],
    }
    assert answer == {
        **answer_row,
        "volunteer": volunteer["anonymous_id"],
        "episode": asked,
        "env": "alfworld",
        "question": question_row["text"],
        "facts": question_row["briefing"],
        "mark": None,
        "mark_note": None,
        "marked_by": None,
        "marked_at": None,
    }
    [offer] = jsonl(export(client, table="offers", **by_volunteer))
    assert (offer["ended"], offer["volunteer"]) == ("answered", volunteer["anonymous_id"])
    assert offer == {
        **stored(database_url, Offer, Offer.question_id, offered["question_id"])[0],
        "volunteer": offer["volunteer"],
    }
    assert export(client, table="answers", answerer="model") == ""
    assert export(client, table="offers", format="csv", outcome="won") == (
        "id,question_id,volunteer_id,offered_at,lease_until,left_at,ended,ended_at,volunteer\r\n"
    )

    response = client.get("/api/review/export", params={"table": "turns", "format": "csv"})
    assert response.headers["content-type"] == "text/csv; charset=utf-8"
    assert response.headers["content-disposition"] == 'attachment; filename="askloop-turns.csv"'
    for bad in (
        {"table": "judgements"},  # not exported
        {"table": "turns", "format": "xml"},
        {"table": "turns", "date_from": "yesterday"},
    ):
        assert client.get("/api/review/export", params=bad).status_code == 422
    refused = client.get("/api/review/export", params={"table": "aba-ft", "format": "csv"})
    assert refused.status_code == 422 and "jsonl" in refused.json()["detail"]
    assert client.get("/api/review/export", params={"table": "turns", "colour": "red"}).status_code == 422
    unauthorised = client.get("/api/review/export", params={"table": "turns"}, headers={"Authorization": "Bearer x"})
    assert unauthorised.status_code == 401

    # askloop export writes what the API sends for the same filter.
    env = {**os.environ, "ASKLOOP_DATABASE_URL": database_url}
    command = [sys.executable, "-m", "askloop.backend", "export", "--table", "turns", "--format", "csv"]
    written = subprocess.run([*command, "--variant", "ambiguous"], env=env, cwd=ROOT, capture_output=True, check=True)
    assert written.stdout.decode() == export(client, table="turns", format="csv", variant="ambiguous")


def test_askloop_export_refuses_a_bad_filter_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["export", "--table", "turns", "--outcome", "maybe"])
    assert exited.value.code == 2
    assert capsys.readouterr().err == (
        "askloop export: outcome: Input should be 'won', 'lost', 'truncated' or 'running'\n"
    )
    with pytest.raises(SystemExit) as exited:
        main(["export", "--table", "nothing"])
    assert exited.value.code == 2 and "--table: invalid choice: 'nothing'" in capsys.readouterr().err


def test_the_aba_ft_export_is_what_askloop_dataset_writes_for_the_same_dialogue(
    client: TestClient, tmp_path: Path
) -> None:
    """A volunteer answers the expert's questions as the human model did: the records are the dataset's."""
    seed = 3
    [trajectory] = collect(episodes=1, seed=seed, noise=0.0, variant="ambiguous")
    assert sum(t.text.startswith("ask:") for t in trajectory.turns) >= 2
    write_dataset(iter([trajectory]), tmp_path)
    volunteer = join(client)
    episode = start(client, seed=seed, variant="ambiguous", max_steps=60)
    assert episode["observation"] == trajectory.observation
    with connected(client, volunteer) as socket:
        for turn in trajectory.turns:
            if not turn.text.startswith("ask:"):
                stepped = client.post(f"/api/episodes/{episode['id']}/steps", json={"text": turn.text}).json()
                assert stepped["observation"] == turn.observation
                continue
            assert ask(client, episode["id"], turn.text).status_code == 202
            offered = socket.receive_json()
            socket.send_json({"type": "answer", "question_id": offered["question_id"], "text": turn.observation})
            assert socket.receive_json()["late"] is False
    model_only = client.post("/api/episodes", json={"env": "alfworld", "seed": seed, "variant": "ambiguous"}).json()
    play(client, model_only["id"], *[t.text for t in trajectory.turns[:3]])

    records = jsonl(export(client, table="aba-ft"))
    assert {r.pop("episode") for r in records} == {episode["id"]}  # only the human-answered one
    by_dataset: dict[str, list[dict[str, Any]]] = {"d_qa": [], "d_pi": []}
    for record in records:
        by_dataset[record.pop("dataset")].append(record)
    for dataset, exported in by_dataset.items():
        assert exported and exported == jsonl((tmp_path / f"{dataset}.jsonl").read_text())
    assert export(client, table="aba-ft", variant="standard") == ""


def test_a_carriage_return_in_a_field_stays_in_its_row(client: TestClient) -> None:
    for agent in ("cr\ragent", "plain"):
        assert client.post("/api/episodes", json={"env": "alfworld", "seed": 1, "agent": agent}).status_code == 201
    rows = list(csv.reader(io.StringIO(export(client, table="episodes", format="csv"), newline="")))
    assert len(rows) == 3 and len({len(row) for row in rows}) == 1
    assert sorted(row[rows[0].index("agent")] for row in rows[1:]) == ["cr\ragent", "plain"]


def test_a_text_that_a_spreadsheet_would_run_is_text_in_the_csv_and_as_typed_in_jsonl(client: TestClient) -> None:
    """Agents and volunteers write the texts: in a CSV a text that starts like a formula has an apostrophe before it."""
    episode_id = client.post("/api/episodes", json={"env": "alfworld", "seed": 1, "agent": "@agent"}).json()["id"]
    texts = ["=HYPERLINK(1)", "+1", "-1", "@SUM(1)", "think: =1 is fine inside"]
    play(client, episode_id, *texts)
    turns = list(csv.DictReader(io.StringIO(export(client, table="turns", format="csv"))))
    assert [turn["text"] for turn in turns] == ["'=HYPERLINK(1)", "'+1", "'-1", "'@SUM(1)", "think: =1 is fine inside"]
    assert [turn["text"] for turn in jsonl(export(client, table="turns"))] == texts
    [episode] = csv.DictReader(io.StringIO(export(client, table="episodes", format="csv")))
    assert episode["agent"] == "'@agent" and float(episode["total_reward"]) == 0.0
