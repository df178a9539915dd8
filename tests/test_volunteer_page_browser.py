"""The volunteer's page as a stranger uses it, in Chromium on a phone and a desktop, against one ``askloop serve`` with a
short lease: the countdown, the facts with the asked object marked, the tab's title, a draft kept across a lapsed
lease, why a question went away, the answers listed, and the open world's preview and confirmation.

Each state of the page is saved as a phone and a desktop screenshot in ``SHOTS`` for people to look at."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from askloop.backend.core.migrate import upgrade_database
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.open_world import PACK_UP, png
from tests.support.serving import running_server
from tests.support.volunteer_page import DESKTOP, PHONE, QUESTION_SHOWN, WAITING_SHOWN, join

pytestmark = pytest.mark.browser

LEASE_S = 12
SHOTS = Path(os.environ.get("ASKLOOP_SHOTS", ARTIFACTS)) / "volunteer"
"""Where the screenshots go: ``test-artifacts/volunteer`` unless ``ASKLOOP_SHOTS`` names another folder."""
STEP_SHOWN = "#step:not([hidden])"


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    url = f"sqlite:///{tmp_path_factory.mktemp('volunteer-page') / 'page.db'}"
    upgrade_database(url)
    settings = {
        "ASKLOOP_VOLUNTEER_RECONNECT_S": "0.5",
        "ASKLOOP_VOLUNTEER_LEASE_S": str(LEASE_S),
        "ASKLOOP_VOLUNTEER_QUEUE_REFRESH_S": "0.5",
    }
    with running_server(url, settings=settings) as served:
        yield served


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with chromium_browser() as launched:
        yield launched


def snap(page: Any, state: str) -> None:
    """Save the page as it is, on a phone and on a desktop."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    before = page.viewport_size
    for name, viewport in (("phone", PHONE), ("desktop", DESKTOP)):
        page.set_viewport_size(viewport)
        page.screenshot(path=str(SHOTS / f"{state}-{name}.png"), full_page=True)
    page.set_viewport_size(before)


def api(method: str, url: str, **kwargs: Any) -> httpx.Response:
    return httpx.request(method, url, headers=RESEARCHER_HEADERS, timeout=30, **kwargs)


def episode(base: str, **options: Any) -> dict[str, Any]:
    created = api(
        "POST", f"{base}/api/episodes", json={"env": "alfworld", "seed": 11, "answerer": "volunteer", **options}
    )
    assert created.status_code == 201, created.text
    return created.json()


def ask(base: str, episode_id: int, text: str) -> int:
    pending = api("POST", f"{base}/api/episodes/{episode_id}/steps", params={"wait": 0}, json={"text": text})
    assert pending.status_code == 202, pending.text
    return int(pending.json()["question_id"])


def answer(page: Any, text: str) -> None:
    page.get_by_label("Your answer").fill(text)
    page.get_by_role("button", name="Send answer").click()
    page.wait_for_selector(WAITING_SHOWN)


def in_view(page: Any, selector: str) -> bool:
    box = page.locator(selector).bounding_box()
    return box is not None and box["y"] >= 0 and box["y"] + min(box["height"], 40) <= page.viewport_size["height"]


def test_a_question_counts_down_marks_what_it_asks_and_arrives_in_view_on_a_phone(base: str, browser: Any) -> None:
    page = join(browser, base, name="Ann")
    quiet_title = page.title()
    assert page.is_visible("#answered") and "waiting in the study" in page.inner_text("#queue")
    snap(page, "waiting")
    played = episode(base)
    ask(base, played["id"], "ask: what is in this room?")
    page.wait_for_selector(QUESTION_SHOWN)
    assert page.title() != quiet_title and "question for you" in page.title()
    assert re.fullmatch(r"Time left to answer: \d+ s\.", page.inner_text("#lease"))
    facts = page.locator("#briefing .fact").all_inner_texts()
    assert len(facts) > 3 and all(" is in " in fact for fact in facts)  # one fact a line
    places = page.locator("#briefing .place-name").all_inner_texts()
    assert places and len(places) < len(facts)  # grouped by place
    wanted = facts[0].split(" ")[0]  # an object type of this room
    answer(page, "A few things.")
    assert page.title() == quiet_title and page.inner_text("#answered") == "1"

    page.evaluate("window.scrollTo(0, document.body.scrollHeight)")  # scrolled away, as after typing
    ask(base, played["id"], f"ask: where is the {wanted}?")
    page.wait_for_selector(QUESTION_SHOWN)
    assert in_view(page, "#asked") and in_view(page, "#briefing")
    marked = page.locator("#briefing .asked-about").all_inner_texts()
    assert marked and all(line.startswith(f"{wanted} ") for line in marked)
    assert page.locator("#briefing mark").first.inner_text().startswith(wanted)
    assert sorted(marked) == sorted(f for f in facts if f.startswith(f"{wanted} "))
    snap(page, "question")
    page.wait_for_selector("#lease.warning", timeout=LEASE_S * 1000)  # its last 10 seconds
    assert page.inner_text("#lease").startswith("Only ")
    answer(page, "In the first place listed.")
    history = page.locator("#history-list li").all_inner_texts()
    assert len(history) == 2 and f"where is the {wanted}?" in history[0] and "took " in history[0]
    assert page.inner_text("#answered") == "2" and page.is_visible("#history")
    snap(page, "answered")
    page.context.close()


def test_the_waiting_screen_says_how_many_questions_wait_as_that_changes(base: str, browser: Any) -> None:
    holder = join(browser, base, viewport=DESKTOP)
    ask(base, episode(base)["id"], "ask: where is the key?")
    holder.wait_for_selector(QUESTION_SHOWN)
    watcher = join(browser, base, viewport=DESKTOP)
    waiting = int(watcher.inner_text("#queue").split()[0])
    assert waiting >= 1  # the question the other volunteer holds
    answer(holder, "On the desk.")
    watcher.wait_for_function(f"parseInt(document.getElementById('queue').textContent) === {waiting - 1}")
    assert watcher.is_visible(WAITING_SHOWN)
    holder.context.close()
    watcher.context.close()


def test_a_draft_comes_back_with_its_question_and_a_skip_says_what_happens(base: str, browser: Any) -> None:
    page = join(browser, base, viewport=DESKTOP)
    played = episode(base)
    ask(base, played["id"], "ask: where is the key?")
    page.wait_for_selector(QUESTION_SHOWN)
    page.get_by_label("Your answer").fill("I think it is on the")
    page.wait_for_function(  # the lease lapsed, and the question came back to its only volunteer
        "document.getElementById('came-back').textContent.includes('what you had typed')", timeout=(LEASE_S + 10) * 1000
    )
    assert page.input_value("#answer") == "I think it is on the"
    assert "ran out" in page.text_content("#note")
    snap(page, "came-back")
    page.get_by_role("button", name="Skip").click()
    page.wait_for_function(  # nobody else is free: it comes back, and the page says why
        "document.getElementById('came-back').textContent.includes('no other volunteer was free')"
    )
    assert "goes to another volunteer who is free" in page.text_content("#note")
    answer(page, "On the shelf.")
    page.context.close()


def test_a_question_the_model_answers_after_the_timeout_says_so(base: str, browser: Any) -> None:
    page = join(browser, base)
    played = episode(base, answerer="volunteer_then_model", answer_timeout_s=2)
    ask(base, played["id"], "ask: where is the apple?")
    page.wait_for_selector(QUESTION_SHOWN)
    page.wait_for_selector(WAITING_SHOWN, timeout=15_000)
    assert "answered by the study's model" in page.inner_text("#note")
    snap(page, "withdrawn")
    page.context.close()


def test_a_question_arriving_while_the_volunteer_looks_elsewhere_shows_a_notification(base: str, browser: Any) -> None:
    page = join(browser, base, viewport=DESKTOP)
    page.context.grant_permissions(["notifications"])  # what the volunteer's browser asks them, allowed
    page.get_by_role("button", name="Notify me when a question arrives").click()
    page.wait_for_selector("#notify", state="hidden")
    page.evaluate(  # record the notifications the page makes, as they are made
        """() => { const Real = window.Notification; window.shown = [];
        window.Notification = class extends Real { constructor(title, options) { super(title, options);
        window.shown.push([title, options.body]); } }; }"""
    )
    # headless Chromium keeps every page focused and visible: the volunteer's eyes are elsewhere, as the page sees it
    page.evaluate("document.hasFocus = () => false")
    played = episode(base)
    ask(base, played["id"], "ask: where is the soap?")
    page.wait_for_selector(QUESTION_SHOWN)
    assert page.evaluate("window.shown") == [["An agent asks you", "where is the soap?"]]
    answer(page, "By the sink.")
    page.context.close()


def test_the_open_world_previews_the_photo_shows_the_first_look_and_confirms_the_end(base: str, browser: Any) -> None:
    page = join(browser, base)
    created = api("POST", f"{base}/api/episodes", params={"wait": 0}, json={"env": "open", "task": PACK_UP})
    assert created.status_code == 202, created.text
    episode_id = created.json()["episode_id"]
    page.wait_for_selector(STEP_SHOWN)
    page.get_by_label("What you see now").fill("A laptop and a backpack.")
    page.get_by_label("Photo (optional: JPEG or PNG, up to 5 MB)").set_input_files(
        files=[{"name": "desk.png", "mimeType": "image/png", "buffer": png()}]
    )
    page.wait_for_function("document.getElementById('photo-image').naturalWidth > 0")
    assert page.is_visible("#photo-preview")
    snap(page, "open-world-look")
    page.get_by_role("button", name="Done", exact=True).click()
    page.wait_for_selector(WAITING_SHOWN)
    assert "stays yours while this page is open" in page.inner_text("#holding-time")

    api("POST", f"{base}/api/episodes/{episode_id}/steps", params={"wait": 0}, json={"text": "close the laptop"})
    page.wait_for_selector(STEP_SHOWN)
    assert page.locator("#step-dialogue li").first.inner_text() == "(start)\nA laptop and a backpack."
    assert not page.is_visible("#photo-preview")
    snap(page, "open-world-step")
    page.get_by_role("button", name="End the task…").click()
    assert page.is_visible("#end-confirm")
    snap(page, "open-world-confirm")
    page.get_by_role("button", name="Cancel: keep going").click()
    assert not page.is_visible("#end-confirm") and page.is_visible(STEP_SHOWN)
    assert api("GET", f"{base}/api/episodes/{episode_id}").json()["status"] == "running"
    page.get_by_role("button", name="End the task…").click()
    page.get_by_role("button", name="Task not done").click()
    page.wait_for_function("document.getElementById('note').textContent.includes('task not done')")
    assert api("GET", f"{base}/api/episodes/{episode_id}").json()["outcome"] == "lost"
    page.context.close()
