"""Quotas hold under requests at once: many requests from one key in parallel, over real HTTP to a real server, on
SQLite and PostgreSQL; exactly as many pass as the quota allows, and each of the others is a 429 naming it."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx

from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import serving_in_a_thread
from tests.test_quotas import ARM, HOUSEHOLD, RUN, over

ONE_ITEM_RUN = {**RUN, "episodes": 1}
AT_ONCE = 12
"""Requests sent together for each quota."""
CASES: dict[str, tuple[int, str, dict[str, Any]]] = {  # quota: (its limit, the path, the body)
    "live_episodes": (3, "/api/episodes", HOUSEHOLD),
    "live_arm_episodes": (2, "/api/episodes", ARM),
    "episodes_per_minute": (3, "/api/episodes", HOUSEHOLD),
    "runs_at_once": (2, "/api/runs", ONE_ITEM_RUN),
    "queued_run_items": (3, "/api/runs", ONE_ITEM_RUN),
}


def sent_at_once(base: str, path: str, body: dict[str, Any], headers: dict[str, str]) -> list[httpx.Response]:
    """``AT_ONCE`` requests, each on its own connection, let go together."""
    ready = threading.Barrier(AT_ONCE)

    def send(_: int) -> httpx.Response:
        with httpx.Client(base_url=base, headers=headers, timeout=120) as client:
            client.get("/api/health")  # connected before the barrier, so that the requests arrive together
            ready.wait()
            return client.post(path, json=body)

    with ThreadPoolExecutor(AT_ONCE) as pool:
        return list(pool.map(send, range(AT_ONCE)))


def test_requests_at_once_from_one_key_pass_each_quota_no_further(database_url: str) -> None:
    with (
        serving_in_a_thread(database_url, run_concurrency=0) as base,  # runs stay queued
        httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=60) as researcher,
    ):
        passed: dict[str, int] = {}
        for quota, (limit, path, body) in CASES.items():
            made = researcher.post("/api/keys", json={"name": quota, "quotas": {quota: limit}})
            headers = {"Authorization": f"Bearer {made.json()['key']}"}
            replies = sent_at_once(base, path, body, headers)
            passed[quota] = sum(reply.status_code in (201, 202) for reply in replies)
            for reply in replies:
                if reply.status_code not in (201, 202):
                    over(reply, quota)
            if path == "/api/episodes":
                listed = httpx.get(f"{base}/api/episodes", headers=headers).json()["items"]
                assert len(listed) == passed[quota], (quota, "nothing more was made")
    assert passed == {quota: limit for quota, (limit, _, _) in CASES.items()}
