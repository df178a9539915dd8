"""The review API on SQLite and PostgreSQL: sign-in, every filter of the episodes table, sorting and pages, one episode."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select, update

from askloop.agents import make_agent, rollout
from askloop.backend.core.auth import SESSION_COOKIE
from askloop.backend.models import Episode, Turn
from tests.auth import RESEARCHER_TOKEN
from tests.rest_episode import RestEpisode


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
    assert by_agent == [stored["ambiguous"], stored["ood"], stored["standard"]]  # a, a (ties by id, as the order), b
    first = client.get("/api/review/episodes", params={"limit": 3}).json()
    second = client.get("/api/review/episodes", params={"limit": 3, "offset": 3}).json()
    assert (len(first["items"]), first["more"], len(second["items"]), second["more"]) == (3, True, 1, False)
    assert [i["id"] for i in first["items"] + second["items"]] == _ids(client)
    line = next(i for i in first["items"] if i["id"] == stored["standard"])
    assert (line["variant"], line["split"], line["turns"], line["questions"]) == ("standard", "train", 1, 1)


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
    behind_tls = anonymous.post(
        "/api/review/session", json={"token": RESEARCHER_TOKEN}, headers={"X-Forwarded-Proto": "https"}
    )
    assert "Secure" in behind_tls.headers["set-cookie"]
    page = anonymous.get("/review")
    assert page.status_code == 200 and "script-src 'self'" in page.headers["content-security-policy"]


def test_a_finished_arm_episode_replays_from_the_turn_asked(client: TestClient, stored: dict[str, Any]) -> None:
    assert client.post(f"/api/review/episodes/{stored['arm']}/replay", json={"turn": 0}).status_code == 409  # live
    assert client.post(f"/api/review/episodes/{stored['ood']}/replay", json={"turn": 0}).status_code == 404
    assert client.post(f"/api/review/episodes/{stored['arm']}/replay", json={"turn": "0"}).status_code == 422
    arm = RestEpisode(client, {"env": "arm", "task": "task2", "params": {"y": 2}, "seed": 3})
    assert rollout(make_agent("arm-expert"), arm).won  # an ask, then two moves
    left = {}
    for turn in (2, 0, 1):
        assert client.post(f"/api/review/episodes/{arm.id}/replay", json={"turn": turn}).json() == {"turn": turn}
        viewer = client.get(f"/api/live3d/{arm.id}").json()["viewer"]
        assert (viewer["mode"], viewer["jumped_to_turn"]) == ("replay", turn)
        left[turn] = viewer["remaining_s"]
    assert left[0] > left[2] + 1 and left[1] > left[2] + 1  # from the ask or the first move: both moves to play
