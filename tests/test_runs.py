"""Evaluation runs over REST, played by workers (the server's own, and ``askloop worker`` processes) against a
loopback OpenAI-style server that replies what a scripted agent would say in the same seeded room."""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from askloop.agents import make_agent
from askloop.agents.prompt_agents import transcript
from askloop.agents.prompt_examples import AGENT_FORMAT, load_examples, packaged_name
from askloop.backend.cli.remote import TOKEN_HINT
from askloop.backend.core.config import Settings
from askloop.backend.main import create_app
from askloop.backend.services import runs
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.run_worker import MAX_ATTEMPTS, RunWorker
from askloop.backend.store import runs as run_store
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.cli import cli, on_server
from tests.support.llm import FAST, secrets
from tests.support.openai_stub import ScriptedOpenAI, scripted_openai
from tests.support.runs import expected_play, start_worker, stop_worker, wait_for
from tests.support.serving import serving_in_a_thread


@pytest.fixture
def server() -> Iterator[ScriptedOpenAI]:
    with scripted_openai() as state:
        yield state


def stored_turns(client: TestClient, episode_id: int) -> list[list[str]]:
    return [[t["text"], t["reply"]] for t in client.get(f"/api/episodes/{episode_id}").json()["turns"]]


RUNS = [
    ("aba", {"env": "alfworld", "split": "id"}, [3, 5], [0, 1]),
    ("react", {"env": "alfworld", "variant": "ambiguous", "split": "id"}, [15], [0]),  # a room the search wins in 50
    ("aba", {"env": "alfworld", "variant": "multiround", "split": "id", "max_steps": 40}, [4], [0]),
    ("react", {"env": "arm", "task": "task3"}, [4], [0]),
]


def test_runs_of_aba_and_react_finish_over_rest_store_every_turn_and_never_show_the_model_the_facts(
    client: TestClient, server: ScriptedOpenAI
) -> None:
    expected: dict[tuple[str, str, str, int, int], tuple[str, list[str], list[str]]] = {}
    created = []
    for agent, body, rooms, seeds in RUNS:
        for room in rooms:
            first, turns, privileged = expected_play(agent, body, room)
            for seed in seeds:
                server.follow_episode(first, turns, seed=seed)
                expected[(agent, body["env"], body.get("variant", "standard"), room, seed)] = (first, turns, privileged)
        agent_spec = {"name": agent, "base_url": server.base_url, "model": "stub-model", **FAST}
        reply = client.post("/api/runs", json={**body, "agent": agent_spec, "rooms": rooms, "seeds": seeds})
        assert reply.status_code == 202, reply.text
        assert reply.json()["episodes"] == len(rooms) * len(seeds) and reply.json()["status"] == "queued"
        created.append((agent, body, rooms, seeds, reply.json()["id"]))

    for agent, body, rooms, seeds, run_id in created:
        run = wait_for(client, run_id)
        assert run["status"] == "done", run
        total = len(rooms) * len(seeds)
        assert run["progress"] == {
            "total": total,
            "queued": 0,
            "running": 0,
            "done": total,
            "failed": 0,
            "cancelled": 0,
        }
        assert run["agent"]["name"] == agent and run["agent"]["endpoint"]["base_url"] == server.base_url
        assert run["agent"]["examples_sha256"] == run["examples_sha256"] and len(run["examples_sha256"]) == 64
        assert run["code_version"].startswith("askloop 0.1.0") and run["seeds"] == seeds and run["rooms"] == rooms
        results = run["results"]
        assert results == client.get(f"/api/runs/{run_id}/results").json()
        assert results["episodes"] == total and results["failed"] == 0
        if body.get("variant") != "multiround":
            assert results["successes"] == total and results["success_rate_mean"] == 1.0
        else:
            assert results["mean_reward"] >= 2
        assert [entry["seed"] for entry in results["per_seed"]] == seeds
        tables = results["tables"]
        if body["env"] == "arm":  # task3's default setting, named by its parameters
            assert [row["setting"] for row in tables["arm"]] == ["task3 x=4, y=3"]
        else:
            (rooms,) = tables["rooms"]
            assert (rooms["split"], rooms["dialect"], rooms["episodes"]) == ("id", "paper", total)
        if body.get("variant") == "multiround":  # the expert asks before each task it does
            budget = tables["multiround"][-1]
            assert budget["turns"] == 40 and budget["successes"] == total
            assert budget["questions_successful"]["mean"] == results["questions_per_episode"] >= 2
        # An attempt that failed (say, SQLite busy under load) is closed as abandoned and its item played again.
        listed = client.get("/api/episodes", params={"run": run_id, "limit": 100}).json()["items"]
        attempts = {e["id"]: e["outcome"] for e in listed}
        retried = {i for i, outcome in attempts.items() if outcome == "abandoned"}
        assert sorted(attempts.keys() - retried) == sorted(results["episode_ids"])
        reviewed = client.get("/api/review/episodes", params={"run": run_id, "limit": 100}).json()
        assert {e["id"] for e in reviewed["items"]} == attempts.keys()  # the review's filter too
        for episode_id in results["episode_ids"]:
            episode = client.get(f"/api/episodes/{episode_id}").json()
            assert episode["run_id"] == run_id and episode["agent"] == agent
            first, turns, _ = expected[(agent, body["env"], body.get("variant", "standard"), episode["seed"], 0)]
            assert episode["observation"] == first
            assert [t for t, _ in stored_turns(client, episode_id)] == turns  # every turn, as the model said it

    # What the model was sent: the K examples and the episode so far, never the privileged facts.
    assert len(server.requests) == sum(len(turns) for _, turns, _ in expected.values())
    assert {r["body"]["seed"] for r in server.requests} == {0, 1}  # each of a run's seeds is the agent's seed
    prompts = [r["body"]["messages"][1]["content"] for r in server.requests]
    for (agent, env, variant, _, seed), (first, turns, (seen, *privileged)) in expected.items():
        examples = load_examples(None, default=packaged_name(agent, env, variant), expected_format=AGENT_FORMAT)
        drawing = make_agent(agent, base_url=server.base_url, model="m", env=env, variant=variant, seed=seed)
        drawing.reset(first)  # the examples its seed draws for this episode's task type
        shots = [
            transcript(e["first_observation"], e["steps"])
            for e in map(examples.data["examples"].__getitem__, drawing.drawn)
        ]
        task = f"Here is the task.\n{first}\n>"
        mine = [prompt for prompt in prompts if task in prompt and all(shot in prompt for shot in shots)]
        assert len(mine) >= len(turns)
        assert all(shot in prompt for prompt in mine for shot in shots)  # the K examples, whole
        assert {prompt.count("\n> ") - sum(shot.count("\n> ") for shot in shots) for prompt in mine} >= set(
            range(len(turns))
        )  # and the episode so far, one turn longer each time
        sent = "\n".join(prompt.partition("Here is the task.")[2] for prompt in mine)
        for facts in privileged:
            for secret in secrets(facts):
                assert secret not in sent or secret in seen, secret


def stored_runs(database_url: str) -> int:
    engine = create_engine(database_url)
    with engine.connect() as connection:
        count = connection.execute(text("SELECT count(*) FROM runs")).scalar_one()
    engine.dispose()
    return int(count)


def test_a_run_is_refused_the_rooms_its_agents_examples_were_played_in(
    client: TestClient, server: ScriptedOpenAI, database_url: str
) -> None:
    aba = {"name": "aba", "base_url": server.base_url, "model": "m"}
    refused = client.post("/api/runs", json={"env": "alfworld", "agent": aba, "episodes": 12})
    assert refused.status_code == 422
    assert refused.json()["detail"] == (
        "rooms 6, 11: the agent's in-context examples were played there, so its prompt would hold the solution; "
        "play other rooms, or another split"
    )
    react = {"name": "react", "base_url": server.base_url, "model": "m"}
    refused = client.post("/api/runs", json={"env": "arm", "task": "task1", "agent": react, "rooms": [2, 3]})
    assert refused.status_code == 422 and refused.json()["detail"].startswith("room 3: ")
    assert refused.json()["detail"].endswith("play other rooms")  # the arm has no splits
    assert stored_runs(database_url) == 0


def test_a_bad_run_is_refused_with_what_is_wrong_and_nothing_is_stored(
    client: TestClient, server: ScriptedOpenAI, database_url: str
) -> None:
    good = {"env": "alfworld", "agent": {"name": "aba", "base_url": server.base_url, "model": "m"}, "episodes": 2}
    cases = [
        ({**good, "agent": {"name": "gpt-9"}}, "unknown agent 'gpt-9'"),
        ({**good, "agent": {"name": "arm-expert"}}, "agent 'arm-expert' plays only arm, not alfworld"),
        ({**good, "agent": {**good["agent"], "k": 19}}, "k=19 but the file has 18"),
        (
            {**good, "agent": {**good["agent"], "colour": "red"}},
            "takes no option colour; its options are env, variant,",
        ),
        ({**good, "agent": {**good["agent"], "api_key_env": "ASKLOOP_NO_SUCH_KEY"}}, "'ASKLOOP_NO_SUCH_KEY'"),
        ({**good, "agent": {**good["agent"], "examples": "/etc/passwd"}}, "reads no file a caller names"),
        ({**good, "agent": {**good["agent"], "variant": "ambiguous"}}, "takes variant from the run"),
        ({**good, "agent": {**good["agent"], "seed": 3}}, "set seeds beside agent"),
        ({**good, "rooms": [1, 2]}, "either episodes"),
        ({**good, "seed": 4}, "not seed"),
        ({**good, "max_active": 2}, "max_active applies only to a run with people"),
        ({**good, "answerer": "volunteer", "answer_timeout_s": 5}, "answer_timeout_s applies only to"),
        ({**good, "env": "open", "tasks": ["pack up"]}, "leave out episodes"),
        ({"env": "open", "agent": good["agent"], "tasks": []}, "tasks"),
        ({**good, "variant": "spooky"}, "variant"),
        ({**good, "episodes": 0}, "episodes"),
        ({**good, "env": "arm", "params": {"x": 99}}, "x"),
        ({**good, "agent": {**good["agent"], "temperature": float("nan")}}, "NaN or infinite"),
        ({**good, "agent": {**good["agent"], "temperature": "hot"}}, "temperature: Input should be a valid number"),
        ({**good, "agent": {**good["agent"], "stop": [1]}}, "stop.0: Input should be a valid string"),
        ({**good, "agent": {**good["agent"], "max_tokens": float("inf")}}, "NaN or infinite"),
    ]
    as_json = {"content-type": "application/json"}
    for body, message in cases:  # sent as Python writes JSON: NaN and Infinity as bare words
        reply = client.post("/api/runs", content=json.dumps(body), headers=as_json)
        assert 400 <= reply.status_code < 500 and message in reply.json()["detail"], (body, reply.text)
    nan = json.dumps({"env": "alfworld", "agent_config": {"recall": float("nan")}})
    infinite = client.post("/api/episodes", content=nan, headers=as_json)
    assert infinite.status_code == 422 and "NaN or infinite" in infinite.json()["detail"]
    assert client.post("/api/runs", json=good, headers={"Authorization": "Bearer nope"}).status_code == 401
    assert client.get("/api/runs/0123456789abcdef").status_code == 404
    assert client.get("/api/episodes").json()["total"] == 0
    assert stored_runs(database_url) == 0


def test_errors_timeouts_and_garbage_from_the_endpoint_do_not_stop_a_run_and_nothing_is_lost(
    client: TestClient, server: ScriptedOpenAI, database_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    key = "sk-run-test-5eb1c0ffee-not-a-real-key"
    monkeypatch.setenv("ASKLOOP_TEST_RUN_KEY", key)  # set where the episodes are played: this process
    body = {"env": "alfworld", "split": "id"}
    first, turns, _ = expected_play("aba", body, 3)
    server.script_episode(
        first,
        {"status": 500},
        turns[0],
        {"status": 429},
        turns[1],
        {"delay": 1.5, "text": "too late"},
        turns[2],
        {"raw": "<html>502 Bad Gateway</html>"},
        turns[3],
        "@@## %% garbled",
        *turns[4:],
    )
    agent = {"name": "aba", "base_url": server.base_url, "model": "m", "api_key_env": "ASKLOOP_TEST_RUN_KEY", **FAST}
    run_id = client.post("/api/runs", json={**body, "agent": agent, "rooms": [3]}).json()["id"]
    run = wait_for(client, run_id)
    assert all(r["headers"]["authorization"] == f"Bearer {key}" for r in server.requests)
    assert run["agent"]["endpoint"]["api_key_env"] == "ASKLOOP_TEST_RUN_KEY"
    stored = counts(database_url, "SELECT * FROM runs") + counts(database_url, "SELECT * FROM run_items")
    assert key not in repr(stored) + json.dumps(run)  # the key's name is stored, never its value
    assert run["status"] == "done" and run["results"]["successes"] == 1
    (episode_id,) = run["results"]["episode_ids"]
    turns_stored = stored_turns(client, episode_id)
    assert [t for t, _ in turns_stored] == [*turns[:4], "@@## %% garbled", *turns[4:]]
    assert turns_stored[4][1] == "Nothing happens."  # the garbled reply was the model's turn
    calls = [client.get(f"/api/episodes/{episode_id}/turns/{index}/llm").json() for index in range(len(turns_stored))]
    assert [c["retries"] for c in calls[:5]] == [1, 1, 1, 1, 0]  # each turn's call is stored, with its retries
    assert all(c["calls"][0]["prompt"][1]["content"].endswith(">") for c in calls)
    assert len(server.requests) == len(turns) + 5


def test_a_run_can_be_cancelled_and_its_episodes_stop(client: TestClient, server: ScriptedOpenAI) -> None:
    body = {"env": "alfworld", "split": "id", "max_steps": 30}
    for room in range(4):
        first, _, _ = expected_play("react", body, room)
        server.follow_episode(first, ["look"] * 30, delay=0.1)
    agent = {"name": "react", "base_url": server.base_url, "model": "m", **FAST}
    run_id = client.post("/api/runs", json={**body, "agent": agent, "episodes": 4}).json()["id"]
    wait_for(client, run_id, ("running",))
    while not server.requests:
        time.sleep(0.02)
    cancelled = client.post(f"/api/runs/{run_id}/cancel")
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert cancelled.json()["progress"]["cancelled"] == 4
    assert client.post(f"/api/runs/{run_id}/cancel").status_code == 409
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        episodes = client.get("/api/episodes").json()["items"]
        if episodes and all(e["status"] == "finished" for e in episodes):
            break
        time.sleep(0.05)
    assert episodes and {e["outcome"] for e in episodes} == {"cancelled"}
    asked = len(server.requests)
    time.sleep(0.5)
    assert len(server.requests) == asked  # nothing is played after the cancel
    assert all(len(stored_turns(client, e["id"])) < 30 for e in episodes)


# -- worker processes -------------------------------------------------------------------------


def counts(database_url: str, query: str) -> list[Any]:
    engine = create_engine(database_url)
    try:
        with engine.connect() as connection:
            return list(connection.execute(text(query)))
    finally:
        engine.dispose()


def slow_run(client: TestClient, server: ScriptedOpenAI, rooms: int, delay: float) -> str:
    body = {"env": "alfworld", "split": "id"}
    for room in range(rooms):
        first, turns, _ = expected_play("aba", body, room)
        server.follow_episode(first, turns, delay=delay)
    agent = {"name": "aba", "base_url": server.base_url, "model": "m", **FAST}
    reply = client.post("/api/runs", json={**body, "agent": agent, "episodes": rooms})
    assert reply.status_code == 202, reply.text
    return reply.json()["id"]


@pytest.fixture
def no_worker_client(database_url: str) -> Iterator[TestClient]:
    """The API without its own worker: the runs are played by ``askloop worker`` processes."""
    app = create_app(Settings(database_url=database_url, run_concurrency=0))
    with TestClient(app, headers=RESEARCHER_HEADERS) as test_client:
        yield test_client
    app.state.engine.dispose()


def test_a_cancelled_item_claimed_anew_while_its_worker_stops_the_old_play_stays_claimed(
    no_worker_client: TestClient, server: ScriptedOpenAI, database_url: str
) -> None:
    """The window a CI run once hit: the worker closes the cancelled episode, the run is resumed at once, and the same
    worker claims the item anew before the old play has finished stopping; the old play does not give the new claim
    back (it was played twice, and one of the run's episodes not won)."""
    run_id = slow_run(no_worker_client, server, 1, delay=0.0)
    sessions = no_worker_client.app.state.session_factory  # type: ignore[attr-defined]
    reclaimed: list[Any] = []

    class ResumedWhileStopping(RunWorker):
        def _close(self, episode_row_id: int | None, outcome: str) -> None:
            super()._close(episode_row_id, outcome)
            with sessions() as session:
                runs.resume(session, run_id)
                reclaimed.extend(run_store.claim(session, self.name, 1, 30.0))

    worker = ResumedWhileStopping(sessions, EpisodeService(), concurrency=1, lease_s=30.0)
    with sessions() as session:
        (item,) = run_store.claim(session, worker.name, 1, 30.0)
    assert no_worker_client.post(f"/api/runs/{run_id}/cancel").json()["status"] == "cancelled"
    worker._stop(item, None, None)
    assert [claimed.id for claimed in reclaimed] == [item.id]
    held = counts(database_url, f"SELECT status, worker, lease_until IS NOT NULL FROM run_items WHERE id = {item.id}")
    assert [tuple(row) for row in held] == [("claimed", worker.name, True)]


def test_a_failed_play_whose_lease_lapsed_gives_nothing_back_once_its_worker_claimed_the_item_again(
    no_worker_client: TestClient, server: ScriptedOpenAI, database_url: str
) -> None:
    """A worker that could not renew its lease in time claims the item anew while the older play of it is still
    running; that play failing later gives back nothing of the newer claim."""
    slow_run(no_worker_client, server, 1, delay=0.0)
    sessions = no_worker_client.app.state.session_factory  # type: ignore[attr-defined]
    worker = RunWorker(sessions, EpisodeService(), concurrency=1, lease_s=30.0)
    with sessions() as session:
        (older,) = run_store.claim(session, worker.name, 1, 0.001)
    time.sleep(0.01)
    with sessions() as session:
        (newer,) = run_store.claim(session, worker.name, 1, 30.0)
    assert (newer.id, newer.attempts) == (older.id, older.attempts + 1)
    worker._stop(older, None, "RuntimeError: the endpoint went away")
    held = counts(database_url, f"SELECT status, attempts, error FROM run_items WHERE id = {newer.id}")
    assert [tuple(row) for row in held] == [("claimed", newer.attempts, None)]
    with sessions() as session:
        assert not run_store.finish_item(session, older, worker.name, "done")
        assert run_store.finish_item(session, newer, worker.name, "done")


@pytest.mark.slow
def test_a_killed_worker_s_run_resumes_carrying_its_unfinished_episodes_on_and_playing_none_again(
    no_worker_client: TestClient, server: ScriptedOpenAI, database_url: str
) -> None:
    rooms = 6
    run_id = slow_run(no_worker_client, server, rooms, delay=0.05)
    worker = start_worker(database_url, concurrency=2, lease_s=1.0)
    try:
        while True:  # midway: two episodes finished, others being played
            progress = no_worker_client.get(f"/api/runs/{run_id}").json()["progress"]
            if progress["done"] >= 2 and progress["running"]:
                break
            assert worker.poll() is None, worker.stdout.read() if worker.stdout else ""
            time.sleep(0.02)
    finally:
        worker.send_signal(signal.SIGKILL)
        worker.wait()
    before = no_worker_client.get(f"/api/runs/{run_id}").json()
    finished = {
        tuple(row)
        for row in counts(
            database_url, f"SELECT id, episode_id FROM run_items WHERE run_id = '{run_id}' AND status = 'done'"
        )
    }
    assert before["status"] == "running" and before["progress"]["done"] == len(finished) >= 2
    assert before["progress"]["done"] < rooms and before["progress"]["running"] >= 1

    time.sleep(1.2)  # the killed worker's leases lapse; another worker (here, in this process) takes its items up
    sessions = no_worker_client.app.state.session_factory  # type: ignore[attr-defined]
    RunWorker(sessions, EpisodeService(), concurrency=2, lease_s=1.0).serve(until_idle=True)
    run = no_worker_client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "done" and run["results"]["successes"] == rooms
    items = {
        tuple(row) for row in counts(database_url, f"SELECT id, episode_id FROM run_items WHERE run_id = '{run_id}'")
    }
    assert finished <= items  # the episodes finished before the kill are still the items' own
    outcomes = [row[0] for row in counts(database_url, f"SELECT outcome FROM episodes WHERE run_id = '{run_id}'")]
    assert outcomes == ["won"] * rooms  # what the killed worker left unfinished was carried on, not played again
    turns = counts(
        database_url, f"SELECT count(*) FROM turns t JOIN episodes e ON e.id = t.episode_id AND e.run_id = '{run_id}'"
    )
    # each stored turn's model call was made once (the replayed ones were not made again), and at most one more per
    # episode in play at the kill (a call whose turn was never stored)
    assert turns[0][0] <= len(server.requests) <= turns[0][0] + 2


@pytest.mark.postgres
def test_two_worker_processes_share_a_run_on_postgresql_and_play_no_episode_twice(
    postgres_url: str, server: ScriptedOpenAI
) -> None:
    worker = start_worker(postgres_url, concurrency=2)
    try:
        assert worker.stdout is not None and "playing up to 2 episodes at once" in worker.stdout.readline()
        app = create_app(Settings(database_url=postgres_url, run_concurrency=2))  # this process is the other worker
        with TestClient(app, headers=RESEARCHER_HEADERS) as client:
            rooms = 8
            run_id = slow_run(client, server, rooms, delay=0.05)
            run = wait_for(client, run_id)
        app.state.engine.dispose()
    finally:
        stop_worker(worker)
    assert run["status"] == "done" and run["results"]["successes"] == rooms
    ((episodes, distinct_items, workers_used),) = counts(
        postgres_url,
        f"SELECT (SELECT count(*) FROM episodes WHERE run_id = '{run_id}'), count(DISTINCT episode_id),"
        f" count(DISTINCT worker) FROM run_items WHERE run_id = '{run_id}'",
    )
    assert episodes == distinct_items == rooms  # one episode per item: none played twice
    assert workers_used == 2
    (attempts,) = counts(postgres_url, f"SELECT max(attempts) FROM run_items WHERE run_id = '{run_id}'")[0]
    assert attempts == 1


# -- the CLI ------------------------------------------------------------------------------------


def test_askloop_eval_runs_on_a_server_and_report_prints_its_table(tmp_path, monkeypatch, capsys) -> None:
    database = f"sqlite:///{tmp_path / 'cli.db'}"  # the database cli() points the local commands at
    with serving_in_a_thread(database) as base:
        code, out, err = cli(
            tmp_path,
            monkeypatch,
            capsys,
            "eval",
            *on_server(base),
            "--agent",
            "expert-asker",
            "--episodes",
            "3",
            "--seed",
            "5",
        )
        assert code == 0, err
        summary, where = out.splitlines()
        assert summary.startswith("expert-asker on alfworld: success 100.0% (3/3)")
        run_id = where.split()[1]
        assert where == f"run {run_id} done (GET /api/runs/{run_id})"
        assert f"run {run_id}" in err  # the progress bar
        monkeypatch.delenv("ASKLOOP_TOKEN", raising=False)
        code, out, err = cli(tmp_path, monkeypatch, capsys, "eval", "--server", base, "--agent", "aba")
        assert (code, err) == (
            2,
            "askloop eval: the server refused the run: this needs a token: Authorization: Bearer <an evaluator API key "
            f"or the researcher token> ({TOKEN_HINT})\n",
        )
        code, out, err = cli(tmp_path, monkeypatch, capsys, "report", run_id, "--server", base, "--token", "wrong")
        assert (code, err) == (
            2,
            f"askloop report: run {run_id}: this token is not recognised: it is neither the researcher token nor an "
            f"evaluator API key (askloop keys list shows the keys there are) ({TOKEN_HINT})\n",
        )
        assert "--token or ASKLOOP_TOKEN" in TOKEN_HINT
        monkeypatch.setenv("ASKLOOP_TOKEN", RESEARCHER_TOKEN)
        charts = tmp_path / "charts"
        code, out, err = cli(
            tmp_path,
            monkeypatch,
            capsys,
            "report",
            run_id,
            "--server",
            base,
            "--csv",
            str(tmp_path / "t.csv"),
            "--png",
            str(charts),
        )
        assert code == 0, err
    header, _, row, *tables = out.splitlines()
    assert header.startswith("| run | agent | answerer | world | episodes | success |")
    assert row.startswith(f"| {run_id} | expert-asker | model | alfworld/standard/train | 3 | 3/3 | 100.0 ± 0.0% |")
    assert tables == [
        "",
        f"## run {run_id}",
        "",
        "3 episodes",
        "",
        "## Success rate (%) by task type, mean ± std across seeds (Table 1)",
        "",
        "| agent | answerer | variant | split | pick_clean_then_place_in_recep | pick_cool_then_place_in_recep | all "
        "| episodes |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
        "| expert-asker | model | standard | train | 100.0 ± 0.0 | 100.0 ± 0.0 | 100.0 ± 0.0 | 3 |",
        "",
        "## Episode length and actions, mean ± std across episodes (Table 2)",
        "",
        "| agent | answerer | variant | length [succ] | length [all] | actions [succ] | questions [succ] | successes |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
        "| expert-asker | model | standard | 9.3 ± 0.5 | 9.3 ± 0.5 | 6.3 ± 0.5 | 1.0 ± 0.0 | 3/3 |",
        "",
        "## Rooms: episodes per task type, by split and dialect",
        "",
        "| agent | answerer | variant | split | dialect | pick_clean_then_place_in_recep | pick_cool_then_place_in_recep "
        "| episodes | seeds |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        "| expert-asker | model | standard | train | paper | 1 | 2 | 3 | 1 |",
        "",
        "## Questions and who answered them (volunteer_then_model: the human model after the timeout)",
        "",
        "| agent | answerer | world | variant | episodes | questions | by the human model |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        "| expert-asker | model | alfworld | standard | 3 | 3 | 3 |",
        "",
    ]  # the run's own section: seed 5's three rooms (cool, clean, cool), all won
    csv_lines = (tmp_path / "t.csv").read_text().splitlines()
    assert csv_lines[0] == "table,agent,answerer,variant,split,group,turns,metric,mean,std,n" and len(csv_lines) > 1
    assert (charts / "success.png").read_bytes().startswith(b"\x89PNG")
    code, local, err = cli(tmp_path, monkeypatch, capsys, "report", run_id)  # the same run, from the database
    assert code == 0, err
    assert local == out


def test_an_episode_whose_endpoint_fails_after_its_run_was_cancelled_is_cancelled(client: TestClient) -> None:
    with scripted_openai() as server:
        server.script(*([{"delay": 0.3, "status": 500}] * 50))
        agent = {"name": "react", "base_url": server.base_url, "model": "m", "timeout": 2.0, "backoff": 0.2}
        body = {"env": "alfworld", "agent": {**agent, "max_retries": 3}, "episodes": 1}
        run_id = client.post("/api/runs", json=body).json()["id"]
        deadline = time.monotonic() + 15
        while not server.requests:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert client.post(f"/api/runs/{run_id}/cancel").json()["status"] == "cancelled"
        episodes = client.get("/api/episodes").json()["items"]
        while not episodes or any(e["status"] != "finished" for e in episodes):
            assert time.monotonic() < deadline
            time.sleep(0.1)
            episodes = client.get("/api/episodes").json()["items"]
    assert [(e["status"], e["outcome"]) for e in episodes] == [("finished", "cancelled")]


# -- resuming a failed or cancelled run ---------------------------------------------------------


def test_a_failed_run_resumes_with_askloop_eval_playing_its_failed_episode_again_and_keeping_the_done_one(
    tmp_path, monkeypatch, capsys, server: ScriptedOpenAI
) -> None:
    body = {"env": "alfworld", "split": "id"}
    (done_first, done_turns, _), (down_first, down_turns, _) = (expected_play("aba", body, room) for room in (3, 5))
    server.script_episode(done_first, *done_turns)
    down = (FAST["max_retries"] + 1) * MAX_ATTEMPTS  # the endpoint down for longer than every attempt's retries
    server.script_episode(down_first, *[{"status": 503}] * down, *down_turns)
    database = f"sqlite:///{tmp_path / 'cli.db'}"
    agent = {"name": "aba", "base_url": server.base_url, "model": "m", **FAST}
    with serving_in_a_thread(database) as base, httpx.Client(base_url=base, headers=RESEARCHER_HEADERS) as client:
        run_id = client.post("/api/runs", json={**body, "agent": agent, "rooms": [3, 5]}).json()["id"]
        failed = wait_for(client, run_id)
        assert (failed["status"], failed["progress"]["done"], failed["progress"]["failed"]) == ("failed", 1, 1)
        (kept,) = failed["results"]["episode_ids"]
        asked = len(server.requests)
        code, out, err = cli(tmp_path, monkeypatch, capsys, "eval", *on_server(base), "--resume", run_id)
        assert code == 0, err
        summary, where = out.splitlines()
        assert (
            summary.startswith("aba on alfworld: success 100.0% (2/2)")
            and where == f"run {run_id} done (GET /api/runs/{run_id})"
        )
        run = client.get(f"/api/runs/{run_id}").json()
        assert run["error"] is None and run["ended_at"] is not None and run["progress"]["failed"] == 0
        assert kept in run["results"]["episode_ids"] and len(run["results"]["episode_ids"]) == 2
        assert len(server.requests) - asked == len(down_turns)  # only the failed room was played again
        outcomes = sorted(e["outcome"] or "" for e in client.get("/api/episodes").json()["items"])
        assert outcomes.count("abandoned") == MAX_ATTEMPTS and len(outcomes) == MAX_ATTEMPTS + 2
        again = client.post(f"/api/runs/{run_id}/resume")
        assert again.status_code == 409 and "is done: there is nothing to resume" in again.json()["detail"]
        code, _, err = cli(tmp_path, monkeypatch, capsys, "eval", *on_server(base), "--resume", run_id)
        assert code == 2 and "did not resume the run" in err and "not paused, failed or cancelled" in err


def test_a_cancelled_run_resumes_playing_its_cancelled_episodes_anew(
    client: TestClient, server: ScriptedOpenAI
) -> None:
    body = {"env": "alfworld", "split": "id"}
    (quick_first, quick_turns, _), (slow_first, slow_turns, _) = (expected_play("aba", body, room) for room in (3, 5))
    server.script_episode(quick_first, *quick_turns)
    server.follow_episode(slow_first, slow_turns, delay=0.2)
    agent = {"name": "aba", "base_url": server.base_url, "model": "m", **FAST}
    run_id = client.post("/api/runs", json={**body, "agent": agent, "rooms": [3, 5]}).json()["id"]
    wait_for(client, run_id, ("done", "failed", "cancelled"), timeout=0.0)
    while client.get(f"/api/runs/{run_id}").json()["progress"]["done"] < 1:
        time.sleep(0.05)
    assert client.post(f"/api/runs/{run_id}/cancel").json()["status"] == "cancelled"
    resumed = client.post(f"/api/runs/{run_id}/resume")
    while resumed.status_code == 409 and "still stopping" in resumed.json()["detail"]:  # its worker stops the episode
        time.sleep(0.1)
        resumed = client.post(f"/api/runs/{run_id}/resume")
    assert resumed.status_code == 200 and resumed.json()["status"] in ("running", "done"), resumed.text
    assert resumed.json()["progress"]["cancelled"] == 0 and resumed.json()["ended_at"] is None
    run = wait_for(client, run_id)
    assert run["status"] == "done" and run["results"]["successes"] == 2, [
        (e["outcome"], [(t["action"], t["observation"][:80]) for t in stored_turns(client, e["id"])][-3:])
        for e in client.get("/api/episodes").json()["items"]
    ]
    by_outcome = sorted(
        (e["outcome"], len(stored_turns(client, e["id"]))) for e in client.get("/api/episodes").json()["items"]
    )
    assert [outcome for outcome, _ in by_outcome] == ["cancelled", "won", "won"]  # the cancelled one stays as it ended
    assert by_outcome[0][1] < len(slow_turns)
