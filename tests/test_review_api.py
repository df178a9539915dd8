"""The review API on SQLite and PostgreSQL: sign-in, every filter of the episodes table, sorting and pages, one episode."""

from __future__ import annotations

import base64
import sqlite3
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select, update
from sqlalchemy.orm import Session

from askloop.agents import make_agent, rollout
from askloop.backend.core.auth import SESSION_COOKIE
from askloop.backend.core.db import make_engine
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.models import Episode, Turn
from tests.support.auth import RESEARCHER_TOKEN
from tests.support.rest_episode import RestEpisode


def _episode(client: TestClient, turns: list[str], **body: Any) -> Any:
    created = client.post("/api/episodes", json={"env": "alfworld", "seed": 3, **body})
    assert created.status_code == 201, created.text
    for turn in turns:
        assert client.post(f"/api/episodes/{created.json()['id']}/steps", json={"text": turn}).status_code == 200
    return created.json()["id"]


def _ids(client: TestClient, **query: Any) -> list[Any]:
    page = client.get("/api/review/episodes", params=query)
    assert page.status_code == 200, page.text
    return [item["id"] for item in page.json()["items"]]


@pytest.fixture
def stored(client: TestClient, database_url: str) -> dict[str, Any]:
    """Four episodes that differ in each filtered field; one dated in 2025, one with a volunteer's turn."""
    ids = {
        "ambiguous": _episode(client, ["think: 100% sure_ of the MUG"], variant="ambiguous", split="id", agent="a"),
        "standard": _episode(client, ["ask: Where is the mug?"], agent="b"),
        "arm": _episode(client, [], env="arm", task="task2", agent="arm-expert"),
        "ood": _episode(client, ["think: nothing here"], split="ood", agent="a", answerer="volunteer"),
    }
    engine = create_engine(database_url)
    with engine.begin() as connection:
        old = datetime(2025, 3, 1, 12, tzinfo=UTC)
        connection.execute(update(Episode).where(Episode.public_id == ids["ood"]).values(created_at=old))
        connection.execute(
            update(Episode).where(Episode.public_id == ids["ambiguous"]).values(outcome="won", status="finished")
        )
        standard = select(Episode.id).where(Episode.public_id == ids["standard"]).scalar_subquery()
        connection.execute(update(Turn).where(Turn.episode_id == standard).values(volunteer="v-1234"))
    engine.dispose()
    return ids


def test_each_filter_selects_exactly_its_episodes(client: TestClient, stored: dict[str, Any]) -> None:
    everything = _ids(client)
    assert sorted(everything) == sorted(stored.values())
    assert everything[-1] == stored["ood"]  # newest first: the one dated in 2025 last
    cases = {
        "env": ("arm", ["arm"]),
        "variant": ("ambiguous", ["ambiguous"]),
        "split": ("ood", ["ood"]),
        "agent": ("a", ["ambiguous", "ood"]),
        "answerer": ("volunteer", ["ood"]),
        "outcome": ("won", ["ambiguous"]),
        "volunteer": ("v-1234", ["standard"]),
        "date_to": ("2025-03-01", ["ood"]),
        "date_from": ("2025-03-02", ["ambiguous", "standard", "arm"]),
        "text": ("mug", ["ambiguous", "standard"]),  # any case, in what the agent said or the reply
    }
    for name, (value, names) in cases.items():
        assert sorted(_ids(client, **{name: value})) == sorted(stored[n] for n in names), name
    assert _ids(client, variant="task2") == [stored["arm"]]  # the arm's task
    assert _ids(client, outcome="running", agent="a") == [stored["ood"]]
    assert _ids(client, text="100% sure_") == [stored["ambiguous"]]  # LIKE's wildcards are plain characters
    assert _ids(client, text="0%_s") == []
    assert _ids(client, env="alfworld", split="train", agent="b") == [stored["standard"]]


def test_sorting_and_pages(client: TestClient, stored: dict[str, Any]) -> None:
    by_agent = _ids(client, sort="agent", order="asc", env="alfworld")
    assert by_agent == [stored["ood"], stored["ambiguous"], stored["standard"]]  # a, a (ties by time created), b
    first = client.get("/api/review/episodes", params={"limit": 3}).json()
    second = client.get("/api/review/episodes", params={"limit": 3, "cursor": first["next"]}).json()
    assert (first["previous"], len(first["items"]), len(second["items"]), second["next"]) == (None, 3, 1, None)
    assert [i["id"] for i in first["items"] + second["items"]] == _ids(client)
    back = client.get("/api/review/episodes", params={"limit": 3, "cursor": second["previous"]}).json()
    assert back["items"] == first["items"] and back["previous"] is None and back["next"] == first["next"]
    line = next(i for i in first["items"] if i["id"] == stored["standard"])
    assert (line["variant"], line["split"], line["turns"], line["questions"]) == ("standard", "train", 1, 1)


def _walk(client: TestClient, query: dict[str, Any], cursor: str | None, way: str) -> list[list[str]]:
    """The pages from ``cursor`` on, following each page's ``way`` (``next`` or ``previous``), as lists of ids."""
    pages = []
    while True:
        page = client.get(
            "/api/review/episodes", params={**query, "limit": 3, **({"cursor": cursor} if cursor else {})}
        )
        assert page.status_code == 200, page.text
        pages.append([item["id"] for item in page.json()["items"]])
        if (cursor := page.json()[way]) is None:
            return pages


@pytest.mark.parametrize("sort", ["created", "reward", "agent", "outcome", "world"])
def test_keyset_pages_visit_every_matching_episode_once_in_order_despite_ties(
    client: TestClient, database_url: str, sort: str
) -> None:
    """Eleven episodes made at the same moment, five ways of sorting each with long ties and NULLs: the pages
    forward, then back from the last, give each matching one once, in the order of one page holding them all."""
    engine = create_engine(database_url)
    with Session(engine) as session, session.begin():
        moment = datetime(2026, 5, 1, tzinfo=UTC)
        for n in range(11):
            session.add(
                Episode(
                    env="arm" if n % 4 == 0 else "alfworld",
                    seed=n,
                    task="put a mug on the desk.",
                    observation="A room.",
                    answerer="model",
                    agent=None if n % 3 == 0 else f"agent-{n % 2}",
                    outcome=None if n % 5 == 0 else ("won" if n % 2 else "lost"),
                    total_reward=float(n % 2),
                    created_at=moment if n < 8 else datetime(2026, 5, 2, tzinfo=UTC),
                )
            )
    engine.dispose()
    for order in ("asc", "desc"):
        for filters in ({}, {"env": "alfworld"}):
            query = {"sort": sort, "order": order, **filters}
            whole = _ids(client, **query)
            assert len(whole) == (11 if not filters else 8)
            forward = _walk(client, query, None, "next")
            assert [id for page in forward for id in page] == whole, (order, filters)
            last = client.get("/api/review/episodes", params={**query, "limit": 3}).json()
            for _ in forward[1:]:
                last = client.get("/api/review/episodes", params={**query, "limit": 3, "cursor": last["next"]}).json()
            backward = _walk(client, query, last["previous"], "previous")
            assert [*backward[::-1], forward[-1]] == forward, (order, filters)


def _token(text: str) -> str:
    return base64.urlsafe_b64encode(text.encode()).decode().rstrip("=")


MOMENT = '"2026-05-01T00:00:00+00:00"'


@pytest.mark.parametrize(
    ("sort", "cursor"),
    [
        ("created", "not a cursor"),
        ("created", _token("null")),
        ("created", _token(f'["reward",true,false,[1.0,{MOMENT},1]]')),  # another order than the one asked
        ("created", _token('["created",true,false,["2026-05-01T00:00:00",1]]')),  # a time without its zone
        ("created", _token(f'["created",true,false,[{MOMENT},"1"]]')),  # an id that is not a number
        ("created", _token(f'["created",true,false,[{MOMENT},1{"0" * 30}]]')),  # nor one a database holds
        ("agent", _token(f'["agent",true,false,["a\\u0000",{MOMENT},1]]')),  # a NUL in a name
        ("reward", _token(f'["reward",true,false,[NaN,{MOMENT},1]]')),
    ],
)
def test_a_cursor_the_table_did_not_give_is_refused(client: TestClient, sort: str, cursor: str) -> None:
    refused = client.get("/api/review/episodes", params={"sort": sort, "cursor": cursor})
    assert refused.status_code == 422 and "cursor" in refused.json()["detail"]


@pytest.mark.parametrize(
    "query",
    [{"text": "ab"}, {"env": "moon"}, {"sort": "seed"}, {"limit": 0}, {"date_from": "yesterday"}, {"unknown": 1}],
)
def test_bad_filters_are_refused_saying_what_is_wrong(client: TestClient, query: dict[str, Any]) -> None:
    refused = client.get("/api/review/episodes", params=query)
    assert refused.status_code == 422 and next(iter(query)) in refused.json()["detail"]


def test_one_episode_shows_seed_settings_and_every_turn(client: TestClient, stored: dict[str, Any]) -> None:
    episode = client.get(f"/api/review/episodes/{stored['standard']}").json()
    assert episode["seed"] == 3 and episode["config"]["variant"] == "standard"
    (turn,) = episode["turns"]
    assert (turn["kind"], turn["volunteer"], turn["question"]) == ("ask", "v-1234", None)
    assert client.get("/api/review/episodes/999999").status_code == 404


def test_a_question_the_human_model_answered_shows_the_facts_it_read(client: TestClient) -> None:
    episode = _episode(client, ["ask: where is the mug?", "look"])
    asked, looked = client.get(f"/api/review/episodes/{episode}").json()["turns"]
    assert (asked["actor"], asked["question"]) == ("model", None)
    assert " is in " in asked["facts"] and looked["facts"] is None


def test_sign_in_attempts_are_limited_per_address(client: TestClient) -> None:
    limit = client.app.state.settings.sign_in_attempts_per_minute  # type: ignore[attr-defined]
    guesser, other = TestClient(client.app, client=("192.0.2.1", 5000)), TestClient(client.app, client=("192.0.2.2", 1))
    for _ in range(limit):
        assert guesser.post("/api/review/session", json={"token": "a guess"}).status_code == 401
    refused = guesser.post("/api/review/session", json={"token": RESEARCHER_TOKEN})
    assert refused.status_code == 429 and f"at most {limit} a minute" in refused.json()["detail"]
    assert 1 <= int(refused.headers["retry-after"]) <= 60 and SESSION_COOKIE not in refused.cookies
    assert other.post("/api/review/session", json={"token": RESEARCHER_TOKEN}).status_code == 200


def test_signing_in_gives_an_httponly_strict_expiring_cookie_secure_behind_tls(client: TestClient) -> None:
    anonymous = TestClient(client.app)
    assert anonymous.get("/api/review/episodes").status_code == 401
    assert anonymous.post("/api/review/session", json={"token": "wrong"}).status_code == 401
    signed = anonymous.post("/api/review/session", json={"token": RESEARCHER_TOKEN})
    cookie = signed.headers["set-cookie"]
    assert cookie.startswith(f"{SESSION_COOKIE}=") and "HttpOnly" in cookie and "SameSite=strict" in cookie
    assert "Max-Age=" in cookie and "Secure" not in cookie
    assert anonymous.get("/api/review/episodes").status_code == 200  # the cookie alone lets the researcher in
    assert anonymous.delete("/api/review/session").status_code == 204
    assert anonymous.get("/api/review/episodes").status_code == 401
    kept = TestClient(client.app, cookies={SESSION_COOKIE: signed.cookies[SESSION_COOKIE]})  # one who kept the cookie
    assert kept.get("/api/review/episodes").status_code == 401  # signing out ended the session on the server
    behind_tls = anonymous.post(
        "/api/review/session", json={"token": RESEARCHER_TOKEN}, headers={"X-Forwarded-Proto": "https"}
    )
    assert "Secure" in behind_tls.headers["set-cookie"]
    page = anonymous.get("/review")
    assert page.status_code == 200 and "script-src 'self'" in page.headers["content-security-policy"]


def _replay_left(client: TestClient, episode: Any) -> float:
    return float(client.get(f"/api/live3d/{episode}").json()["viewer"]["remaining_s"])


def test_a_finished_arm_episode_replays_from_the_turn_asked_pauses_and_stops_at_the_end(
    client: TestClient, stored: dict[str, Any]
) -> None:
    assert client.post(f"/api/review/episodes/{stored['arm']}/replay", json={"turn": 0}).status_code == 409  # live
    assert client.post(f"/api/review/episodes/{stored['ood']}/replay", json={"turn": 0}).status_code == 404
    assert client.post(f"/api/review/episodes/{stored['arm']}/replay", json={"turn": "0"}).status_code == 422
    arm = RestEpisode(client, {"env": "arm", "task": "task2", "params": {"y": 2}, "seed": 3})
    assert rollout(make_agent("arm-expert"), arm).won  # an ask, then two moves
    replay = f"/api/review/episodes/{arm.id}/replay"
    beyond = client.post(replay, json={"turn": 3})
    assert beyond.status_code == 422 and "has 3 turns, from 0 to 2" in beyond.json()["detail"]
    left = {}
    for turn in (2, 0, 1):
        moved = client.post(replay, json={"turn": turn}).json()
        assert (moved["turn"], moved["turns"], moved["ended"]) == (turn, 3, False)
        viewer = client.get(f"/api/live3d/{arm.id}").json()["viewer"]
        assert (viewer["mode"], viewer["jumped_to_turn"]) == ("replay", turn)
        left[turn] = viewer["remaining_s"]
    assert left[0] > left[2] + 1 and left[1] > left[2] + 1  # from the ask or the first move: both moves to play

    paused = client.post(replay, json={"playing": False}).json()
    assert (paused["turn"], paused["playing"]) == (1, False)
    held = _replay_left(client, arm.id)
    time.sleep(0.5)
    assert _replay_left(client, arm.id) == held and client.get(replay).json() == paused  # paused, it stays
    assert client.post(replay, json={"turn": 2}).json() == {**paused, "turn": 2}  # a jump keeps it paused
    assert client.post(replay, json={"playing": True}).json()["playing"] is True
    end = time.monotonic() + 60
    while not (state := client.get(replay).json())["ended"] and time.monotonic() < end:
        time.sleep(0.2)
    assert state == {"turn": 2, "turns": 3, "playing": False, "ended": True}
    time.sleep(0.5)
    assert client.get(replay).json() == state and _replay_left(client, arm.id) == 0  # it stopped at the end
    again = client.post(replay, json={"playing": True}).json()
    assert (again["playing"], again["ended"]) == (True, False) and _replay_left(client, arm.id) > left[2] + 1


def test_sqlite_gathers_the_planner_s_statistics_as_it_closes_a_connection(tmp_path: Path) -> None:
    """Without them SQLite cannot tell a filter's index from the sort's (a run's few episodes from half of them)."""
    url = f"sqlite:///{tmp_path / 'statistics.db'}"
    upgrade_database(url)
    engine = make_engine(url)
    with Session(engine) as session, session.begin():
        for n in range(20):
            session.add(Episode(env="alfworld", seed=n, task="t", observation="o", answerer="model", agent=f"a{n % 2}"))
    with Session(engine) as session:
        session.execute(select(Episode.id).where(Episode.agent == "a1").order_by(Episode.total_reward)).all()
    engine.dispose()
    with sqlite3.connect(tmp_path / "statistics.db") as connection:
        gathered = dict(connection.execute("SELECT idx, stat FROM sqlite_stat1 WHERE tbl = 'episodes'").fetchall())
    assert gathered["ix_episodes_agent_created_at"].startswith("20 10")  # 20 rows, 10 for each agent


NEEDS_A_TOKEN = "this needs a token: Authorization: Bearer <an evaluator API key or the researcher token>"


@pytest.mark.parametrize(
    "path, params, cookie, status, detail",
    [
        ("/api/review/episodes", {"date_to": "9999-12-31"}, None, 200, None),  # the calendar's last day: every episode
        (
            "/api/review/episodes",
            {"cursor": _token('["created",true,false,["0001-01-01T00:00:00+14:00",1]]')},  # before year 1 in UTC
            None,
            422,
            "cursor: the cursor's created_at is not one this table gave",
        ),
        (
            "/api/review/answers",
            {"volunteer": "v-\x00"},
            None,
            422,
            "query.volunteer: String should match pattern '^[A-Za-z0-9_-]+$'",
        ),
        ("/api/review/session", {}, "9" * 5000 + ".abc", 401, NEEDS_A_TOKEN),
        ("/api/review/session", {}, "\u00b2.abc", 401, NEEDS_A_TOKEN),
    ],
)
def test_odd_input_at_the_edges_is_a_clear_answer_not_an_error(
    client: TestClient, path: str, params: dict[str, str], cookie: str | None, status: int, detail: str | None
) -> None:
    episode = _episode(client, [])
    headers = {}
    if cookie is not None:  # as a browser might send it, in Latin-1 bytes
        client.headers.pop("authorization", None)
        headers["cookie"] = f"{SESSION_COOKIE}={cookie}".encode("latin-1")
    answered = client.get(path, params=params, headers=headers)
    assert answered.status_code == status, answered.text
    if detail is None:
        assert [item["id"] for item in answered.json()["items"]] == [episode]
    else:
        assert answered.json()["detail"] == detail
