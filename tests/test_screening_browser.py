"""Screening in a real browser against the real server. A volunteer who fails an invitation's practice round: the
practice questions are labelled as such, and failing them thanks the volunteer, shows the invitation's screened-out
link, and brings them no agent's question. Gold questions: told apart from real ones nowhere on the page, and what the
page keeps of one never shown with a real one."""

from __future__ import annotations

import time
from typing import Any

import httpx
import pytest

from askloop.backend.core.migrate import upgrade_database
from askloop.backend.services.screening import draws_gold
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.database import rows
from tests.support.served_volunteers import ask_without_waiting, volunteer_episode
from tests.support.serving import running_server
from tests.support.volunteer_page import FAST, QUESTION_SHOWN, WAITING_SHOWN, join_by, offers

pytestmark = pytest.mark.browser
SCREENED_OUT_SHOWN = "#screened-out:not([hidden])"
SCREENED_OUT_URL = "https://app.prolific.com/submissions/complete?cc=SCREENED"


@pytest.fixture
def database(tmp_path) -> str:
    url = f"sqlite:///{tmp_path / 'screening.db'}"
    upgrade_database(url)
    return url


def invitation(base: str, **fields: Any) -> dict[str, Any]:
    body = {"practice": {"questions": 2, "pass": 1.0}, **fields}
    response = httpx.post(f"{base}/api/invitations", json=body, headers=RESEARCHER_HEADERS)
    assert response.status_code == 201, response.text
    return response.json()


def fail_the_practice_round(page: Any) -> None:
    """Answer each practice question the page shows with an answer that names no right place."""
    for number in (1, 2):
        page.wait_for_function(
            f"document.getElementById('practice').textContent.startsWith('Practice question {number} of 2')"
        )
        page.wait_for_selector(QUESTION_SHOWN)
        assert page.inner_text("#briefing") and page.inner_text("#task")
        page.get_by_label("Your answer").fill("<b>Somewhere</b> else.")
        page.get_by_role("button", name="Send answer").click()
    page.wait_for_selector(SCREENED_OUT_SHOWN)


def test_a_volunteer_who_fails_the_practice_round_is_thanked_and_given_no_question(database: str) -> None:
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        page = join_by(browser, base, invitation(base)["link"])
        fail_the_practice_round(page)
        assert "Thank you" in page.inner_text("#screened-out") and "0 of 2" in page.inner_text("#screened-out-text")
        assert page.is_hidden("#screened-out-link")  # this invitation has no screened-out link
        episode = volunteer_episode(base, env="alfworld", seed=3)
        ask_without_waiting(base, episode["id"], "ask: Where is the pot?")
        page.reload()  # back later: still thanked, and nothing offered
        page.wait_for_selector(SCREENED_OUT_SHOWN)
        time.sleep(1.0)
        assert page.is_hidden("#question") and offers(database) == []
        assert page.query_selector("#question b") is None


def test_a_volunteer_who_fails_the_practice_round_sees_the_screened_out_link(database: str) -> None:
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        page = join_by(browser, base, invitation(base, screened_out_url=SCREENED_OUT_URL)["link"])
        fail_the_practice_round(page)
        link = page.get_by_role("link", name="Return to the study")
        assert link.is_visible() and link.get_attribute("href") == SCREENED_OUT_URL
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "volunteer-screened-out.png"), full_page=True)


def test_a_careless_volunteer_s_gold_accuracy_and_automatic_pause_show_on_the_review_page(database: str) -> None:
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        made = httpx.post(
            f"{base}/api/invitations", json={"gold_rate": 1.0, "pause_below": 0.5}, headers=RESEARCHER_HEADERS
        ).json()
        page = join_by(browser, base, made["link"])
        for number in range(1, 6):  # every question is a gold one: all answered wrong
            page.wait_for_selector(QUESTION_SHOWN)
            assert page.is_hidden("#practice")  # nothing tells a gold question from a real one
            page.get_by_label("Your answer").fill("<b>Somewhere</b> else.")
            page.get_by_role("button", name="Send answer").click()
            page.wait_for_function(f"document.getElementById('answered').textContent === '{number}'")
        page.wait_for_selector("#waiting:not([hidden])")
        review = browser.new_context(viewport={"width": 1200, "height": 760}, bypass_csp=True).new_page()
        review.goto(f"{base}/review")
        review.get_by_label("Researcher token").fill(RESEARCHER_HEADERS["Authorization"].removeprefix("Bearer "))
        review.get_by_role("button", name="Sign in").click()
        review.wait_for_selector("#episode-table")
        review.goto(f"{base}/review#/volunteers")
        review.wait_for_selector("#volunteer-table tbody tr")
        gold = review.locator("#volunteer-table td.gold").inner_text()
        assert "0% of 5" in gold and "gold accuracy 0/5 (0%) is below the invitation's 50%" in gold
        assert review.get_by_role("button", name="Resume").is_visible()
        review.screenshot(path=str(ARTIFACTS / "review-volunteer-paused-by-gold.png"), full_page=True)


def test_a_real_question_with_the_id_of_a_skipped_gold_one_is_not_said_to_come_back(database: str) -> None:
    """Gold and real questions are numbered apart (both start at 1): what the page keeps of one (a skip, a draft)
    is not shown with the other."""
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        first_volunteer, rate = 1, 0.5

        def gold_then_real(made: dict[str, Any]) -> bool:
            return [draws_gold(made["id"], first_volunteer, n, rate) for n in (0, 1)] == [True, False]

        made = invitation(base, practice=None, gold_rate=rate)
        while not gold_then_real(made):  # the first draw gives a gold question, the second does not
            made = invitation(base, practice=None, gold_rate=rate)
        page = join_by(browser, base, made["link"])
        page.wait_for_selector(QUESTION_SHOWN)
        page.get_by_label("Your answer").fill("a draft")
        page.get_by_role("button", name="Skip").click()
        page.wait_for_selector(WAITING_SHOWN)
        episode = volunteer_episode(base, env="alfworld", seed=3)
        ask_without_waiting(base, episode["id"], "ask: Where is the pot?")
        page.wait_for_selector(QUESTION_SHOWN)
        assert page.inner_text("#asked") == "Where is the pot?"
        assert rows(database, "SELECT id FROM volunteers") == [(first_volunteer,)]
        assert rows(database, "SELECT id FROM screening_items") == rows(database, "SELECT id FROM questions") == [(1,)]
        assert page.is_hidden("#came-back") and page.input_value("#answer") == ""
