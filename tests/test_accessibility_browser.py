"""Every page, in each of its states, on a phone and a desktop: axe-core finds no serious or critical violation of WCAG
2.1 AA; and the main flows work with the keyboard alone, the focused element always visibly outlined.

One server and one browser serve the whole module; each test closes the people it opened, so that the next test's
volunteer is the only one a question can go to.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from askloop.agents import make_agent, rollout
from tests.support.accessibility import described, focus_is_outlined, serious_violations
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.people import human_reply
from tests.support.rest_episode import RestEpisode
from tests.support.runs import wait_for
from tests.support.served_volunteers import greeted, receive, volunteer_session
from tests.support.serving import serving_in_a_thread
from tests.support.study import study_run
from tests.support.volunteer_page import QUESTION_SHOWN, WAITING_SHOWN, join_by

pytestmark = pytest.mark.browser

PHONE = {"width": 390, "height": 844}
DESKTOP = {"width": 1280, "height": 800}
WRONG = "Somewhere else."
HOUSEHOLD_EPISODE = {"env": "alfworld", "seed": 5}
"""The room whose mug the volunteers are asked about."""


class Site:
    """The module's server and browser, and the researcher's API."""

    def __init__(self, base: str, database_url: str, browser: Any) -> None:
        self.base, self.database_url, self.browser = base, database_url, browser
        self.api = httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=60)

    def page(self) -> Any:
        """A new person's page (their own context), on a phone."""
        return self.browser.new_context(viewport=PHONE, bypass_csp=True).new_page()

    def invitation(self, **fields: Any) -> dict[str, Any]:
        made = self.api.post("/api/invitations", json=fields)
        assert made.status_code == 201, made.text
        return made.json()

    def ask(self, episode: dict[str, Any], question: str) -> None:
        """The episode's agent asks ``question`` and does not wait for its answer."""
        asked = self.api.post(f"/api/episodes/{episode['id']}/steps", params={"wait": 0}, json={"text": question})
        assert asked.status_code == 202, asked.text

    def waiting_volunteer(self, invitation: dict[str, Any] | None = None) -> Any:
        """A new volunteer's page, joined by ``invitation`` (a new one by default), waiting for a question."""
        page = join_by(self.browser, self.base, (invitation or self.invitation())["link"])
        page.wait_for_selector(WAITING_SHOWN)
        return page

    def question_shown(self, page: Any, settings: dict[str, Any], question: str) -> None:
        """A new episode of ``settings``, answered by volunteers, asks ``question``; the volunteer's ``page`` shows it."""
        episode = self.api.post("/api/episodes", json={**settings, "answerer": "volunteer"}).json()
        self.ask(episode, question)
        page.wait_for_selector(QUESTION_SHOWN)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Site]:
    database_url = f"sqlite:///{tmp_path_factory.mktemp('accessibility') / 'askloop.db'}"
    with serving_in_a_thread(database_url, volunteer_reconnect_s=0.5) as base, chromium_browser() as browser:
        yield Site(base, database_url, browser)


@pytest.fixture(autouse=True)
def closing_pages(site: Site) -> Iterator[None]:
    """The people a test opened leave when it ends, passed or failed: the next test's volunteer is alone."""
    yield
    for context in site.browser.contexts:
        context.close()


def assert_accessible(page: Any, name: str) -> None:
    """No serious or critical violation on the page as it is, on a phone and on a desktop (a screenshot of each in
    test-artifacts/accessibility/)."""
    shots = ARTIFACTS / "accessibility"
    shots.mkdir(parents=True, exist_ok=True)
    found = []
    for label, viewport in (("phone", PHONE), ("desktop", DESKTOP)):
        page.set_viewport_size(viewport)
        if violations := serious_violations(page):
            found.append(f"{name} on a {label}:\n{described(violations)}")
        page.screenshot(path=str(shots / f"{name}-{label}.png"), full_page=True)
    page.set_viewport_size(PHONE)
    assert not found, "\n".join(found)


def tab_to(page: Any, selector: str, presses: int = 80) -> None:
    """Press Tab until the element ``selector`` has the focus (if it has not already), each element passed through
    visibly outlined (but the page itself, which the focus passes on leaving its last element)."""
    for _ in range(presses):
        if page.evaluate("(selector) => document.activeElement.matches(selector)", selector):
            return
        page.keyboard.press("Tab")
        if page.evaluate("document.activeElement !== document.body"):
            assert focus_is_outlined(page), page.evaluate("document.activeElement.outerHTML.slice(0, 200)")
    pytest.fail(f"{presses} presses of Tab did not reach {selector}")


def answer_shown_question(page: Any, text: str = WRONG) -> None:
    page.get_by_label("Your answer").fill(text)
    page.get_by_role("button", name="Send answer").click()


# -- the play page ---------------------------------------------------------------------------------------------------


def test_the_play_page_without_a_token_with_one_and_in_an_episode_of_each_world(site: Site) -> None:
    page = site.page()
    page.goto(f"{site.base}/")
    page.wait_for_selector("#token:not([hidden])")
    assert_accessible(page, "play-no-token")
    page.goto(f"{site.base}/?token={RESEARCHER_TOKEN}")
    page.wait_for_selector("#token", state="hidden")
    assert_accessible(page, "play-start")
    page.get_by_role("button", name="Start episode").click()
    page.wait_for_selector("#commands button")
    assert_accessible(page, "play-household")
    page.goto(f"{site.base}/")
    page.get_by_label("World").select_option("arm")
    page.get_by_role("button", name="Start episode").click()
    page.wait_for_selector("#table:not([hidden]) #sketch rect")
    assert_accessible(page, "play-arm")


# -- the volunteer's page --------------------------------------------------------------------------------------------


def test_the_volunteer_page_without_an_invitation(site: Site) -> None:
    page = site.page()
    page.goto(f"{site.base}/volunteer")
    page.wait_for_function("document.getElementById('status').textContent.includes('invitation link')")
    assert_accessible(page, "volunteer-no-invitation")


def test_the_volunteer_page_waiting_then_holding_a_household_question(site: Site) -> None:
    page = site.waiting_volunteer()
    assert_accessible(page, "volunteer-waiting")
    site.question_shown(page, HOUSEHOLD_EPISODE, "ask: Where is the mug?")
    assert_accessible(page, "volunteer-question-household")
    answer_shown_question(page)
    page.wait_for_function("document.getElementById('answered').textContent === '1'")
    assert_accessible(page, "volunteer-answered")


def test_the_volunteer_page_holding_an_arm_question(site: Site) -> None:
    page = site.waiting_volunteer()
    site.question_shown(page, {"env": "arm", "task": "task1"}, "ask: Which red block should I move?")
    page.wait_for_selector("#view:not([hidden])")
    assert_accessible(page, "volunteer-question-arm")
    answer_shown_question(page)
    page.wait_for_selector(WAITING_SHOWN)


def test_the_volunteer_page_in_practice_then_screened_out(site: Site) -> None:
    invitation = site.invitation(
        practice={"questions": 1, "pass": 1.0}, screened_out_url="https://app.prolific.com/submissions/complete?cc=S"
    )
    page = join_by(site.browser, site.base, invitation["link"])
    page.wait_for_selector("#practice:not([hidden])")
    page.wait_for_selector(QUESTION_SHOWN)
    assert_accessible(page, "volunteer-practice")
    answer_shown_question(page)
    page.wait_for_selector("#screened-out:not([hidden])")
    assert_accessible(page, "volunteer-screened-out")


def test_the_volunteer_page_once_the_study_is_finished(site: Site) -> None:
    invitation = site.invitation(completion_url="https://app.prolific.com/submissions/complete?cc=C1")
    page = site.waiting_volunteer(invitation)
    assert site.api.delete(f"/api/invitations/{invitation['id']}").status_code == 200
    page.wait_for_selector("#finished:not([hidden])")
    assert_accessible(page, "volunteer-finished")


def test_the_volunteer_page_carrying_out_an_open_world_episode(site: Site) -> None:
    page = site.waiting_volunteer()
    task = {"env": "open", "task": "I'm leaving my office. Can you help me pack up?"}
    created = site.api.post("/api/episodes", params={"wait": 0}, json=task)
    assert created.status_code == 202, created.text
    page.wait_for_selector("#step:not([hidden])")
    assert_accessible(page, "volunteer-open-look")
    page.get_by_label("What you see now").fill("A laptop and a backpack.")
    page.get_by_role("button", name="Done", exact=True).click()
    page.wait_for_selector("#holding:not([hidden])")
    assert_accessible(page, "volunteer-open-holding")
    site.ask({"id": created.json()["episode_id"]}, "put the laptop in the backpack")
    page.wait_for_function("document.getElementById('action').textContent.includes('laptop')")
    assert_accessible(page, "volunteer-open-step")
    page.get_by_role("button", name="End the task…").click()
    assert_accessible(page, "volunteer-open-confirm")
    page.get_by_role("button", name="Task done").click()
    page.wait_for_function("document.getElementById('note').textContent.includes('task done')")


# -- the review pages ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stored(site: Site) -> dict[str, Any]:
    """What the review shows: an episode a volunteer answered, an arm episode played to its end, two finished runs and
    a study's run with a volunteer of its own."""
    episode = site.api.post(
        "/api/episodes", json={**HOUSEHOLD_EPISODE, "answerer": "volunteer", "agent": "asker"}
    ).json()
    with greeted(site.base, volunteer_session(site.base)) as socket:
        site.ask(episode, "ask: Where is the mug?")
        offered = receive(socket)
        reply = {"type": "answer", "question_id": offered["question_id"], "text": human_reply(offered)}
        socket.send(json.dumps(reply))
        assert receive(socket)["type"] == "answered"
    runs = [
        site.api.post(
            "/api/runs", json={"env": "alfworld", "split": "id", "agent": {"name": name}, "rooms": [3]}
        ).json()
        for name in ("expert-asker", "explorer")
    ]
    for run in runs:
        assert wait_for(site.api, run["id"])["status"] == "done"
    arm = RestEpisode(site.api, {"env": "arm", "task": "task2", "seed": 3, "agent": "arm-expert"})
    assert rollout(make_agent("arm-expert"), arm).won
    study, _ = study_run(site.database_url, [6])
    code = site.invitation(runs=[study])["code"]
    version = site.api.get("/api/volunteers/consent").json()["version"]
    joined = {"consent": True, "consent_version": version, "display_name": "Ada", "invite": code}
    study_volunteer = httpx.post(f"{site.base}/api/volunteers", json=joined).json()["session"]
    return {
        "episode": episode["id"],
        "arm": arm.id,
        "runs": [run["id"] for run in runs],
        "study": study,
        "study_volunteer": study_volunteer,
    }


def signed_in(site: Site) -> Any:
    page = site.page()
    page.goto(f"{site.base}/review")
    page.get_by_label("Researcher token").fill(RESEARCHER_TOKEN)
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_selector("#episode-table tbody tr")
    return page


def test_the_review_signed_out_and_its_episodes(site: Site, stored: dict[str, Any]) -> None:
    page = site.page()
    page.goto(f"{site.base}/review")
    page.wait_for_selector("#sign-in:not([hidden])")
    assert_accessible(page, "review-sign-in")
    page.context.close()
    page = signed_in(site)
    assert_accessible(page, "review-episodes")
    page.goto(f"{site.base}/review#/episodes/{stored['episode']}")
    page.wait_for_selector("#dialogue > li.ask form.mark")
    assert_accessible(page, "review-episode")
    page.goto(f"{site.base}/review#/episodes/{stored['arm']}")
    page.wait_for_selector("#replay:not([hidden])")
    page.wait_for_selector("#dialogue > li.act")
    assert_accessible(page, "review-episode-arm")


def test_the_review_s_volunteers_runs_a_run_the_comparison_and_the_live_study(
    site: Site, stored: dict[str, Any]
) -> None:
    page = signed_in(site)
    page.goto(f"{site.base}/review#/volunteers")
    page.wait_for_selector("#volunteer-table tbody tr")
    assert_accessible(page, "review-volunteers")
    page.goto(f"{site.base}/review#/runs")
    page.wait_for_selector("#run-table tbody tr")
    assert_accessible(page, "review-runs")
    first, second = stored["runs"]
    page.goto(f"{site.base}/review#/runs/{first}")
    page.wait_for_selector("#run-columns img")
    assert_accessible(page, "review-run")
    page.goto(f"{site.base}/review#/runs/{first}/{second}")
    page.wait_for_selector("#run-columns.two img")
    assert_accessible(page, "review-runs-compared")
    with greeted(site.base, stored["study_volunteer"]):  # online: the study's page lists them
        page.goto(f"{site.base}/review#/study/{stored['study']}")
        page.wait_for_selector("#study-episodes tbody tr")
        page.wait_for_selector("#study-volunteers tbody tr")
        page.wait_for_selector("#study-invitations tbody tr")
        assert_accessible(page, "review-study")


# -- the keyboard alone ----------------------------------------------------------------------------------------------


def test_a_volunteer_joins_and_answers_a_question_with_the_keyboard_alone(site: Site) -> None:
    page = site.page()
    page.goto(f"{site.base}{site.invitation()['link']}")
    page.wait_for_function("document.getElementById('consent-text').textContent.length > 0")
    tab_to(page, "#agree")
    page.keyboard.press("Space")
    tab_to(page, "#start")
    page.keyboard.press("Enter")
    page.wait_for_selector(WAITING_SHOWN)
    site.question_shown(page, HOUSEHOLD_EPISODE, "ask: Where is the mug?")
    assert page.evaluate("document.activeElement.id") == "answer" and focus_is_outlined(page)
    page.keyboard.type("In the cabinet 2.")
    page.keyboard.press("Enter")
    page.wait_for_function("document.getElementById('answered').textContent === '1'")


def test_a_researcher_signs_in_opens_an_episode_and_marks_an_answer_with_the_keyboard_alone(
    site: Site, stored: dict[str, Any]
) -> None:
    page = site.page()
    page.set_viewport_size(DESKTOP)
    page.goto(f"{site.base}/review")
    page.wait_for_selector("#sign-in:not([hidden])")
    tab_to(page, "#sign-in-form input[name=token]")
    page.keyboard.type(RESEARCHER_TOKEN)
    page.keyboard.press("Enter")
    page.wait_for_selector("#episode-table tbody tr")
    tab_to(page, f"#episode-table a[href$='/{stored['episode']}']")
    page.keyboard.press("Enter")
    page.wait_for_selector("#dialogue > li.ask form.mark")
    tab_to(page, "#dialogue form.mark select")
    page.keyboard.press("ArrowDown")  # the next mark
    tab_to(page, "#dialogue form.mark button")
    page.keyboard.press("Enter")
    page.wait_for_function("document.querySelector('.marked').textContent.startsWith('Marked')")
