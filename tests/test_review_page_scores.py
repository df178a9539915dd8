"""The review pages on a phone and a desktop: each answer's score, the human model's answer and the mark (kept across a
reload), the facts of every question whoever answered it, labelled times, the tables as cards on a phone, and the
arm's replay played, paused, moved by its turn slider and stopped at the end.

One server holds an episode a volunteer answered, one the human model answered and a finished arm episode; each
viewport visits them in turn and leaves its screenshots in ``test-artifacts/review-pages/``.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from askloop.agents import make_agent, rollout
from askloop.backend.core.migrate import upgrade_database
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.rest_episode import RestEpisode
from tests.support.served_volunteers import volunteer_answers
from tests.support.serving import running_server

pytestmark = pytest.mark.browser

SHOTS = ARTIFACTS / "review-pages"
VIEWPORTS = {"phone": {"width": 390, "height": 844}, "desktop": {"width": 1280, "height": 800}}
FITS = "document.documentElement.scrollWidth <= window.innerWidth"
# Each cell's text on one line, or broken only after a space or a hyphen: no word is cut.
WORDS_WHOLE = """(selector) => [...document.querySelectorAll(selector)].every((cell) => {
  const range = document.createRange();
  range.selectNodeContents(cell);
  const lines = new Set([...range.getClientRects()].map((rect) => Math.round(rect.top)));
  return lines.size <= cell.textContent.trim().split(/[\\s-]+/).length;
})"""


def _stored(base: str, api: httpx.Client) -> dict[str, Any]:
    answered = api.post("/api/episodes", json={"env": "alfworld", "seed": 5, "answerer": "volunteer"}).json()["id"]
    volunteer_answers(base, answered, "In the cabinet 2.", display_name="Ann")
    modelled = api.post("/api/episodes", json={"env": "alfworld", "seed": 4}).json()["id"]
    assert api.post(f"/api/episodes/{modelled}/steps", json={"text": "ask: where is the mug?"}).status_code == 200
    arm = RestEpisode(api, {"env": "arm", "task": "task2", "params": {"y": 2}, "seed": 3, "agent": "arm-expert"})
    assert rollout(make_agent("arm-expert"), arm).won  # an ask, then two moves
    return {"answered": answered, "modelled": modelled, "arm": arm.id}


def test_the_review_pages_show_scores_marks_facts_and_replay_controls_on_a_phone_and_a_desktop(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'review.db'}"
    upgrade_database(url)
    SHOTS.mkdir(parents=True, exist_ok=True)
    with running_server(url) as base, httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=60) as api:
        ids = _stored(base, api)
        [answer] = api.get("/api/review/answers", params={"episode": ids["answered"]}).json()
        with chromium_browser() as browser:
            for name, viewport in VIEWPORTS.items():
                page = browser.new_context(viewport=viewport, bypass_csp=True).new_page()  # for waiting scripts
                page.set_default_timeout(60_000)
                page.goto(f"{base}/review")
                page.get_by_label("Researcher token").fill(RESEARCHER_TOKEN)
                page.get_by_role("button", name="Sign in").click()
                page.wait_for_selector("#episode-table tbody tr")
                _episodes_table(page, name)
                _answered_episode(page, base, ids["answered"], answer, name)
                _modelled_episode(page, base, ids["modelled"], name)
                _volunteers_table(page, base, name)
                _replay(page, base, api, ids["arm"], name)
                page.context.close()


def _episodes_table(page: Any, name: str) -> None:
    table = page.locator("#episode-table")
    assert page.evaluate(WORDS_WHOLE, "#episode-table td"), "a word of the episodes table is cut"
    if name == "phone":  # a card per episode, each of its twelve fields named and in view
        assert not table.locator("thead").is_visible() or table.locator("thead").bounding_box()["height"] <= 1
        card = table.locator("tbody tr").first
        cells = card.locator("td")
        assert cells.count() == 12
        labels = [cells.nth(i).get_attribute("data-label") for i in range(12)]
        assert labels[:3] == ["Episode", "Created (UTC)", "World"] and labels[-1] == "Task"
        assert all(box["x"] >= 0 and box["x"] + box["width"] <= 390 for box in map(_box, cells.all()))
        assert page.evaluate(FITS)
    page.screenshot(path=str(SHOTS / f"episodes-{name}.png"), full_page=True)


def _box(locator: Any) -> dict[str, float]:
    box = locator.bounding_box()
    assert box is not None
    return box


def _open_episode(page: Any, base: str, episode: str) -> None:
    """The episode's page, once it is this episode's (the page before it is the same document)."""
    page.goto(f"{base}/review#/episodes/{episode}")
    page.wait_for_function(
        "(id) => document.getElementById('episode-title').textContent === `Episode ${id}`", arg=episode
    )


def _answered_episode(page: Any, base: str, episode: str, answer: dict[str, Any], name: str) -> None:
    _open_episode(page, base, episode)
    question = page.locator("#dialogue > li.ask").first
    question.wait_for()
    label = question.locator(".turn.answer .label").inner_text()
    assert re.search(r"asked → answer delivered: \d+\.\d s", label), label
    shown = question.locator(".answers li").first
    assert re.search(rf"held it {answer['seconds_to_answer']:.1f} s", shown.locator(".how").inner_text())
    assert answer["auto"] in shown.locator(".score").inner_text()
    assert shown.locator(".reference").inner_text() == f"The human model's answer: {answer['reference']}"
    assert question.locator(".facts li").count() > 1 and " is in " in question.locator(".facts").inner_text()
    mark = shown.locator("form.mark")
    verdict = "wrong" if name == "phone" else "unclear"  # the phone marks first; the desktop finds its mark
    if name == "desktop":
        assert mark.locator("select").input_value() == "wrong"
        assert mark.locator("input").input_value() == "it was in the <fridge>"
    else:
        assert mark.locator("select").input_value() == "" and mark.locator(".marked").inner_text() == "Not marked yet."
    mark.locator("select").select_option(verdict)
    mark.locator("input").fill("it was in the <fridge>")
    mark.get_by_role("button", name="Mark").click()
    page.wait_for_function(
        "(verdict) => document.querySelector('form.mark .marked').textContent.startsWith(`Marked ${verdict} by`)",
        arg=verdict,
    )
    page.reload()
    mark.locator("select").wait_for()
    page.wait_for_function("(verdict) => document.querySelector('form.mark select').value === verdict", arg=verdict)
    said = mark.locator(".marked").inner_text()
    assert re.fullmatch(
        rf"Marked {verdict} by researcher on \d{{4}}-\d\d-\d\d \d\d:\d\d:\d\d UTC: it was in the <fridge>", said
    )
    assert page.evaluate(FITS)
    page.screenshot(path=str(SHOTS / f"episode-answered-{name}.png"), full_page=True)


def _modelled_episode(page: Any, base: str, episode: str, name: str) -> None:
    _open_episode(page, base, episode)
    facts = page.locator("#dialogue > li.ask .facts")
    facts.wait_for()
    assert "No privileged facts" not in facts.inner_text()
    assert facts.locator("li").count() > 1 and facts.locator("li").first.inner_text().count(" is in ") == 1
    assert "answer from model" in page.locator("#dialogue > li.ask .turn.answer .label").inner_text()
    page.screenshot(path=str(SHOTS / f"episode-model-answered-{name}.png"), full_page=True)


def _volunteers_table(page: Any, base: str, name: str) -> None:
    page.goto(f"{base}/review#/volunteers")
    page.wait_for_selector("#volunteer-table tbody tr")
    if name == "phone":  # fifteen columns: a card, every field in view, its buttons too
        cells = page.locator("#volunteer-table tbody tr").first.locator("td")
        assert cells.count() == 15
        assert all(box["x"] + box["width"] <= 390 for box in map(_box, cells.all()))
        assert page.get_by_role("button", name="Pause").is_visible()
        assert page.evaluate(FITS)
    page.screenshot(path=str(SHOTS / f"volunteers-{name}.png"), full_page=True)


def _replay(page: Any, base: str, api: httpx.Client, episode: str, name: str) -> None:
    """The replay's turn shown follows the server's; pause holds it, the slider moves it, and it stops at the end."""
    _open_episode(page, base, episode)
    shown = page.locator("#replay-turn-shown")
    page.wait_for_function("/^turn \\d of 3/.test(document.getElementById('replay-turn-shown').textContent)")
    button = page.locator("#replay-play")
    state = f"/api/review/episodes/{episode}/replay"
    # Paused through the API: on a loaded machine the replay may have played to its end already, and a click on
    # the button could come as it ends (a replay at its end, not paused, plays on from the turn it is moved to).
    assert api.post(state, json={"playing": False}).json()["playing"] is False
    page.wait_for_function("document.getElementById('replay-play').textContent === 'Play'")
    page.locator("#replay-turn").fill("2")
    page.wait_for_function("document.getElementById('replay-turn-shown').textContent === 'turn 2 of 3'")
    assert _eventually(lambda: api.get(state).json()["turn"] == 1)
    time.sleep(1.5)  # paused: the turn stays, the page asking each second
    assert shown.inner_text() == "turn 2 of 3" and api.get(state).json()["playing"] is False
    button.click()
    page.wait_for_function(
        "document.getElementById('replay-turn-shown').textContent === 'turn 3 of 3: the end'", timeout=90_000
    )
    assert button.inner_text() == "Play" and api.get(state).json()["ended"] is True
    page.screenshot(path=str(SHOTS / f"episode-arm-replay-{name}.png"), full_page=True)


def _eventually(check: Any, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while not check():
        if time.monotonic() > end:
            return False
        time.sleep(0.2)
    return True
