"""The review's runs in a real browser: the list, two runs picked and their tables side by side (and together), a
chart drawn; three runs in three columns.

One run is a scripted agent's; the other an LLM agent's, played against the loopback OpenAI-style server,
whose model is named with hostile text, which the page must show as text."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.llm import FAST
from tests.support.openai_stub import scripted_openai
from tests.support.runs import expected_play, wait_for
from tests.support.serving import serving_in_a_thread

pytestmark = pytest.mark.browser

HOSTILE_MODEL = '<img src=x onerror="window.pwned = 1">\u202e'
WORLD = {"env": "alfworld", "split": "id"}
SHOTS = ARTIFACTS / "review-pages"


def test_a_researcher_compares_two_runs_side_by_side_with_their_charts(tmp_path: Path) -> None:
    with (
        scripted_openai() as model,
        serving_in_a_thread(f"sqlite:///{tmp_path / 'runs.db'}") as base,
        httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=30) as api,
    ):
        first, turns, _ = expected_play("aba", WORLD, 3)
        model.follow_episode(first, turns, seed=0)
        llm = {"name": "aba", "base_url": model.base_url, "model": HOSTILE_MODEL, **FAST}
        scripted, hostile = (
            api.post("/api/runs", json={**WORLD, "agent": agent, "rooms": rooms}).json()["id"]
            for agent, rooms in (({"name": "expert-asker"}, [3, 5]), (llm, [3]))
        )
        for run_id in (scripted, hostile):
            assert wait_for(api, run_id)["status"] == "done"

        with chromium_browser() as browser:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.goto(f"{base}/review#/runs")
            page.get_by_label("Researcher token").fill(RESEARCHER_TOKEN)
            page.get_by_role("button", name="Sign in").click()
            rows = page.locator("#run-table tbody tr")
            rows.nth(1).wait_for()
            assert rows.count() == 2
            assert f"aba / {HOSTILE_MODEL}" in rows.first.inner_text()  # newest first, the model's name as text
            assert "2/2 done" in rows.nth(1).inner_text() and "expert-asker" in rows.nth(1).inner_text()

            compare = page.get_by_role("button", name="Compare the runs picked")
            page.get_by_label(f"Pick run {scripted}").check()
            assert compare.is_disabled()
            page.get_by_label(f"Pick run {hostile}").check()
            compare.click()

            page.wait_for_selector("#run-columns.two img")
            assert page.locator("#run-summary tbody tr").count() == 2
            assert page.locator("#run-summary tbody tr").first.locator("td").first.inner_text() == scripted
            left, right = (
                page.locator(f'#run-columns .run-cell[data-run="{run_id}"] table.results')
                for run_id in (scripted, hostile)
            )
            assert left.count() == right.count() == 4  # Table 1, Table 2, the rooms and the questions of each run
            for rooms in (left.nth(2), right.nth(2)):  # the same rooms, side by side: split, dialect, episodes
                assert rooms.locator("thead th").all_inner_texts()[1:5] == ["answerer", "variant", "split", "dialect"]
                assert rooms.locator("tbody td").all_inner_texts()[1:5] == ["model", "standard", "id", "paper"]
            together = page.locator("#run-together table.results")
            assert together.count() == 4  # the same tables over both runs' episodes: a row per agent and answerer
            assert [row.split("\t")[:2] for row in together.first.locator("tbody tr").all_inner_texts()] == [
                [f"aba / {HOSTILE_MODEL}", "model"],
                ["expert-asker", "model"],
            ]
            assert "expert-asker" in left.first.inner_text()
            assert f"aba / {HOSTILE_MODEL}" in right.first.inner_text()
            left_box, right_box = (table.first.locator("xpath=..").bounding_box() for table in (left, right))
            assert left_box and right_box and left_box["x"] + left_box["width"] <= right_box["x"]
            assert abs(left_box["y"] - right_box["y"]) < 1, "the same table of each run on the same row"
            page.wait_for_function(
                "[...document.querySelectorAll('#run-columns img')].every((i) => i.complete && i.naturalWidth > 0)"
            )
            assert page.locator("#run-columns img").count() == 2  # each run's success chart, and no other image
            assert page.locator("main img, main script").count() == 2 and page.evaluate("window.pwned") is None
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "review-runs-side-by-side.png"), full_page=True)
            SHOTS.mkdir(parents=True, exist_ok=True)
            page.set_viewport_size({"width": 1280, "height": 800})
            page.screenshot(path=str(SHOTS / "runs-compared-desktop.png"), full_page=True)
            page.set_viewport_size({"width": 390, "height": 844})  # a phone: one run under the other
            assert page.evaluate("document.documentElement.scrollWidth") <= 390
            left_box, right_box = (table.first.locator("xpath=..").bounding_box() for table in (left, right))
            assert left_box and right_box and left_box["y"] + left_box["height"] <= right_box["y"]
            # Each table fits its box, or its box says it scrolls sideways.
            page.wait_for_function(
                "[...document.querySelectorAll('#run .scroll')].every((box) => box.scrollWidth <= box.clientWidth + 1"
                " || box.classList.contains('overflows'))"
            )
            cue = "getComputedStyle(document.querySelector('#run .scroll.overflows'), '::before').content"
            assert page.locator("#run .scroll.overflows").count() > 0 and "Scroll sideways" in page.evaluate(cue)
            SHOTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(SHOTS / "runs-compared-phone.png"), full_page=True)

            page.goto(f"{base}/review#/runs/{scripted}")
            page.wait_for_selector("#run-columns:not(.two) img")
            assert page.locator("#run-columns .run-cell").count() == 1 + 4 + 1  # facts, four tables, one chart
            assert page.locator("#run-together").inner_text() == ""  # one run: nothing to put together

            # Three runs: three columns side by side, and the three agents' rows in the tables together.
            explorer = api.post("/api/runs", json={**WORLD, "agent": {"name": "explorer"}, "rooms": [3]}).json()["id"]
            assert wait_for(api, explorer)["status"] == "done"
            page.set_viewport_size({"width": 1400, "height": 900})
            page.goto(f"{base}/review#/runs/{scripted}/{hostile}/{explorer}")
            page.wait_for_selector("#run-columns.three img")
            boxes = [
                page.locator(f'#run-columns .run-cell[data-run="{run_id}"]').first.bounding_box()
                for run_id in (scripted, hostile, explorer)
            ]
            assert all(boxes) and boxes[0]["x"] < boxes[1]["x"] < boxes[2]["x"]
            agents = page.locator("#run-together table.results").first.locator("tbody tr td:first-child")
            assert agents.all_inner_texts() == [f"aba / {HOSTILE_MODEL}", "expert-asker", "explorer"]
            assert page.evaluate("window.pwned") is None
