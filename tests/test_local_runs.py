"""A local ``askloop eval`` is a run like any other: listed, read by ``askloop report`` and the review's Runs page."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient

from askloop.backend.core.config import Settings
from askloop.backend.main import create_app
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.cli import cli


def test_a_local_eval_is_a_run_that_report_and_the_runs_api_read(tmp_path, monkeypatch, capsys) -> None:
    code, out, _ = cli(tmp_path, monkeypatch, capsys, "eval", "--agent", "expert-asker", "--episodes", "3", "--quiet")
    assert code == 0, out
    episodes = re.search(r"stored as episodes (\S+), (\S+), (\S+) \(", out)
    run_id = re.search(r"run ([0-9a-f]{16}) \(askloop report \1\)", out)
    assert episodes and run_id, out

    code, report, _ = cli(tmp_path, monkeypatch, capsys, "report", run_id[1])
    assert code == 0 and f"| {run_id[1]} | expert-asker | model | alfworld/standard/train | 3 | 3/3 |" in report

    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'cli.db'}"))
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        listed = client.get("/api/review/runs").json()["items"]  # the review's Runs page
        assert [(run["id"], run["status"]) for run in listed] == [(run_id[1], "done")]
        run = client.get(f"/api/runs/{run_id[1]}").json()
        assert run["status"] == "done" and run["progress"]["done"] == run["progress"]["total"] == 3, run
        played = client.get("/api/review/episodes").json()["items"]
        assert sorted(row["id"] for row in played) == sorted(episodes.groups())
    app.state.engine.dispose()


def test_a_local_eval_stopped_by_its_endpoint_is_a_failed_run_saying_why(tmp_path, monkeypatch, capsys) -> None:
    endpoint = ["--agent-option", "base_url=http://127.0.0.1:9/v1", "--agent-option", "model=none"]
    options = [*endpoint, "--agent-option", "max_retries=0", "--agent-option", "timeout=2"]
    code, out, err = cli(
        tmp_path, monkeypatch, capsys, "eval", "--agent", "aba", "--episodes", "2", "--quiet", *options
    )
    assert code == 1 and "the endpoint failed in episode" in err, (out, err)

    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'cli.db'}"))
    with TestClient(app, headers=RESEARCHER_HEADERS) as client:
        (line,) = client.get("/api/review/runs").json()["items"]
        run = client.get(f"/api/runs/{line['id']}").json()
        assert run["status"] == "failed" and "the endpoint failed" in run["error"], run
        assert run["progress"]["done"] + run["progress"]["failed"] == run["progress"]["total"] == 2, run
    app.state.engine.dispose()
