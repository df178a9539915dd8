"""Volunteers in a real browser answer the questions an evaluator asks over REST, against the real server."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import pytest

from askloop.backend.core.migrate import upgrade_database
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.serving import free_port, running_server
from tests.support.volunteer_page import FAST, QUESTION_SHOWN, WAITING_SHOWN, join, offers

pytestmark = pytest.mark.browser


@pytest.fixture
def database(tmp_path) -> str:
    url = f"sqlite:///{tmp_path / 'volunteers.db'}"
    upgrade_database(url)
    return url


def start_episode(base: str, **options: Any) -> dict[str, Any]:
    body = {"env": "alfworld", "seed": 11, "answerer": "volunteer", **options}
    response = httpx.post(f"{base}/api/episodes", json=body, headers=RESEARCHER_HEADERS)
    assert response.status_code == 201, response.text
    return response.json()


def ask(base: str, episode_id: int, question: str, wait: float) -> httpx.Response:
    return httpx.post(
        f"{base}/api/episodes/{episode_id}/steps",
        params={"wait": wait},
        json={"text": question},
        timeout=wait + 10,
        headers=RESEARCHER_HEADERS,
    )


@contextmanager
def asking_in_background(base: str, episode_id: int, question: str, wait: float) -> Iterator[dict[str, httpx.Response]]:
    """The evaluator's blocking step, made in a thread while the test drives the browser."""
    got: dict[str, httpx.Response] = {}
    thread = threading.Thread(target=lambda: got.update(response=ask(base, episode_id, question, wait)))
    thread.start()
    try:
        yield got
    finally:
        thread.join(timeout=wait + 15)


def test_an_evaluator_asks_over_rest_and_a_volunteer_answers_in_the_browser(database) -> None:
    hostile = "ask: where is the <img src=x onerror=\"document.title='pwned'\"><b>mug</b>?"
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        uninvited = browser.new_page(bypass_csp=True)  # without an invitation link: told so, and cannot join
        uninvited.goto(base + "/volunteer")
        uninvited.wait_for_function(  # the page says so once it has loaded the consent text
            "document.getElementById('status').textContent.includes('invitation link')"
        )
        uninvited.get_by_label("I agree to take part").check()
        uninvited.get_by_role("button", name="Start").click()
        uninvited.wait_for_function(
            "document.getElementById('status').textContent.includes('joining needs an invitation')"
        )
        assert uninvited.is_visible("#join") and uninvited.is_hidden("#waiting")
        uninvited.close()
        page = join(browser, base, name="Ann")
        assert page.inner_text("#answered") == "0"
        episode = start_episode(base)
        with asking_in_background(base, episode["id"], hostile, wait=30) as got:
            page.wait_for_selector(QUESTION_SHOWN)
            assert page.inner_text("#asked") == hostile.removeprefix("ask: ")
            assert page.inner_text("#task") == episode["task"]
            briefing = page.inner_text("#briefing")
            assert (
                " is in " in briefing and briefing not in episode["observation"]
            )  # the room's placement, hidden from the agent
            assert page.query_selector("#question img") is None and page.query_selector("#question b") is None
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "volunteer-question.png"), full_page=True)
            page.get_by_label("Your answer").fill("It is in <i>cabinet 2</i>.")
            page.get_by_label("Your answer").press("Enter")
            page.wait_for_selector(WAITING_SHOWN)
        response = got["response"]
        assert response.status_code == 200, response.text
        result = response.json()
        assert (result["observation"], result["actor"], result["kind"], result["index"]) == (
            "It is in <i>cabinet 2</i>.",
            "volunteer",
            "ask",
            0,
        )
        page.wait_for_function("document.getElementById('answered').textContent === '1'")
        assert page.title() != "pwned"
        page.screenshot(path=str(ARTIFACTS / "volunteer-page.png"), full_page=True)
        stored = httpx.get(f"{base}/api/episodes/{episode['id']}", headers=RESEARCHER_HEADERS).json()
    [turn] = stored["turns"]
    assert (turn["actor"], turn["reply"]) == ("volunteer", "It is in <i>cabinet 2</i>.")
    assert turn["volunteer"].startswith("v-") and "Ann" not in turn["volunteer"]


def test_two_volunteers_one_question_exactly_one_answers(database) -> None:
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        pages = [join(browser, base), join(browser, base)]
        episode = start_episode(base)
        pending = ask(base, episode["id"], "ask: where is the key?", wait=0)
        assert pending.status_code == 202 and pending.json()["pending"] is True
        question_id = pending.json()["question_id"]
        holder = _wait_for_holder(pages)
        other = pages[1 - holder]
        pages[holder].get_by_label("Your answer").fill("On the shelf.")
        pages[holder].get_by_role("button", name="Send answer").click()
        answered = httpx.get(
            f"{base}/api/questions/{question_id}", params={"wait": 10}, timeout=20, headers=RESEARCHER_HEADERS
        )
        assert answered.status_code == 200 and answered.json()["observation"] == "On the shelf."
        assert other.is_visible(WAITING_SHOWN) and other.inner_text("#answered") == "0"
        pages[holder].wait_for_function("document.getElementById('answered').textContent === '1'")
    assert [ended for _, ended in offers(database)] == ["answered"]


def _wait_for_holder(pages: list[Any]) -> int:
    """The index of the one page the question was offered to (and no other shows it)."""
    for _ in range(100):
        shown = [i for i, page in enumerate(pages) if page.is_visible(QUESTION_SHOWN)]
        if shown:
            assert len(shown) == 1, "the question reached two volunteers at once"
            return shown[0]
        pages[0].wait_for_timeout(100)
    raise AssertionError("no volunteer was offered the question")


def test_a_volunteer_who_closes_the_tab_mid_question_passes_it_to_another(database) -> None:
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        pages = [join(browser, base), join(browser, base)]
        episode = start_episode(base)
        with asking_in_background(base, episode["id"], "ask: where is the apple?", wait=30) as got:
            holder = _wait_for_holder(pages)
            pages[holder].context.close()
            other = pages[1 - holder]
            other.wait_for_selector(QUESTION_SHOWN, timeout=10_000)
            other.get_by_label("Your answer").fill("In the fridge.")
            other.get_by_label("Your answer").press("Enter")
        assert got["response"].status_code == 200 and got["response"].json()["observation"] == "In the fridge."
    assert [ended for _, ended in offers(database)] == ["disconnected", "answered"]


def test_a_skipped_question_goes_to_another_volunteer_not_back(database) -> None:
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        pages = [join(browser, base), join(browser, base)]
        episode = start_episode(base)
        question_id = ask(base, episode["id"], "ask: where is the pen?", wait=0).json()["question_id"]
        holder = _wait_for_holder(pages)
        pages[holder].get_by_role("button", name="Skip").click()
        pages[holder].wait_for_selector(WAITING_SHOWN)
        other = pages[1 - holder]
        other.wait_for_selector(QUESTION_SHOWN, timeout=10_000)
        other.get_by_role("button", name="I don't know").click()
        answered = httpx.get(
            f"{base}/api/questions/{question_id}", params={"wait": 10}, timeout=20, headers=RESEARCHER_HEADERS
        ).json()
        assert (answered["observation"], answered["actor"]) == ("I don't know.", "volunteer")
        assert pages[holder].is_visible(WAITING_SHOWN)
    volunteers = offers(database)
    assert [ended for _, ended in volunteers] == ["skipped", "answered"]
    assert volunteers[0][0] != volunteers[1][0]


def test_the_human_model_answers_when_no_volunteer_does_in_time(database) -> None:
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        page = join(browser, base)
        episode = start_episode(base, answerer="volunteer_then_model", answer_timeout_s=4)
        with asking_in_background(base, episode["id"], "ask: where is the mug?", wait=30) as got:
            page.wait_for_selector(QUESTION_SHOWN)
            page.wait_for_selector(WAITING_SHOWN, timeout=10_000)  # withdrawn when the model answered
        result = got["response"].json()
        assert got["response"].status_code == 200 and result["actor"] == "model"
        replay = httpx.post(
            f"{base}/api/episodes", json={"env": "alfworld", "seed": 11}, headers=RESEARCHER_HEADERS
        ).json()
        model = httpx.post(
            f"{base}/api/episodes/{replay['id']}/steps",
            json={"text": "ask: where is the mug?"},
            headers=RESEARCHER_HEADERS,
        ).json()
        assert result["observation"] == model["observation"]
        assert "too late" not in page.inner_text("#note")
    assert [ended for _, ended in offers(database)] == ["expired"]


def test_a_question_pending_across_a_restart_comes_back_to_its_volunteer(database) -> None:
    port = free_port()
    with chromium_browser() as browser:
        with running_server(database, port=port, settings=FAST) as base:
            page = join(browser, base)
            episode = start_episode(base)
            question_id = ask(base, episode["id"], "ask: where is the book?", wait=0).json()["question_id"]
            page.wait_for_selector(QUESTION_SHOWN)
        page.wait_for_function("document.getElementById('status').textContent.includes('reconnecting')")
        page.evaluate("document.getElementById('asked').textContent = ''")  # the page keeps it shown meanwhile
        with running_server(database, port=port, settings={"ASKLOOP_VOLUNTEER_RECONNECT_S": "30"}) as base:
            page.wait_for_function(  # offered again after the welcome: filling the field before would be cleared
                "document.getElementById('asked').textContent.includes('book')", timeout=15_000
            )
            assert page.inner_text("#status").startswith("Connected")
            page.get_by_label("Your answer").fill("On the desk.")
            page.get_by_label("Your answer").press("Enter")
            answered = httpx.get(
                f"{base}/api/questions/{question_id}", params={"wait": 10}, timeout=20, headers=RESEARCHER_HEADERS
            )
            assert answered.status_code == 200 and answered.json()["observation"] == "On the desk."
            step = httpx.post(
                f"{base}/api/episodes/{episode['id']}/steps", json={"text": "look"}, headers=RESEARCHER_HEADERS
            )
            assert step.status_code == 200 and step.json()["index"] == 1
    assert [ended for _, ended in offers(database)] == ["answered"]
