"""The open world in a real browser: a volunteer carries out an agent's episode an evaluator drives over REST."""

from __future__ import annotations

import io
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import pytest
from PIL import Image
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from askloop.backend.core.migrate import upgrade_database
from askloop.backend.live3d.wire import SUBPROTOCOL
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.serving import running_server
from tests.support.volunteer_page import FAST, QUESTION_SHOWN, WAITING_SHOWN, join, offers

pytestmark = pytest.mark.browser


@pytest.fixture
def database(tmp_path) -> str:
    url = f"sqlite:///{tmp_path / 'open.db'}"
    upgrade_database(url)
    return url


STEP_SHOWN = "#step:not([hidden])"
HOLDING_SHOWN = "#holding:not([hidden])"
PACK_UP = "I'm leaving my office. Can you help me pack up?"


def png() -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (16, 12), (30, 120, 200)).save(buffer, format="PNG")
    return buffer.getvalue()


def api(method: str, url: str, **kwargs: Any) -> httpx.Response:
    return httpx.request(method, url, headers=RESEARCHER_HEADERS, timeout=40, **kwargs)


@contextmanager
def stepping(base: str, episode_id: int, text: str) -> Iterator[dict[str, httpx.Response]]:
    """The evaluator's step, waiting for the volunteer in a thread while the test drives the browser."""
    got: dict[str, httpx.Response] = {}
    url = f"{base}/api/episodes/{episode_id}/steps"
    thread = threading.Thread(
        target=lambda: got.update(response=api("POST", url, params={"wait": 30}, json={"text": text}))
    )
    thread.start()
    try:
        yield got
    finally:
        thread.join(timeout=45)


def test_a_volunteer_carries_out_an_open_episode_with_a_photo_and_ends_it(database) -> None:
    hostile = "<img src=x onerror=\"document.title='pwned'\">A laptop, a <b>water bottle</b> and a backpack."
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        page = join(browser, base, name="Ann")
        created = api("POST", f"{base}/api/episodes", params={"wait": 0}, json={"env": "open", "task": PACK_UP})
        assert created.status_code == 202, created.text
        episode_id, look = created.json()["episode_id"], created.json()["question_id"]

        page.wait_for_selector(STEP_SHOWN)
        assert (page.inner_text("#step-title"), page.inner_text("#step-task")) == ("Look around", PACK_UP)
        page.get_by_label("What you see now").fill(hostile)
        photo = page.get_by_label("Photo (optional: JPEG or PNG, up to 5 MB)")
        photo.set_input_files(files=[{"name": "desk.png", "mimeType": "image/png", "buffer": b"not a picture"}])
        page.get_by_role("button", name="Done", exact=True).click()
        page.wait_for_function("document.getElementById('step-error').textContent.includes('not a readable')")
        assert page.is_visible(STEP_SHOWN) and offers(database) == [(1, None)]  # refused; nothing changed
        assert api("GET", f"{base}/api/questions/{look}", params={"wait": 0}).status_code == 202
        photo.set_input_files(files=[{"name": "desk.png", "mimeType": "image/png", "buffer": png()}])
        page.get_by_role("button", name="Done", exact=True).click()
        page.wait_for_selector(WAITING_SHOWN)
        assert page.is_visible(HOLDING_SHOWN) and page.inner_text("#holding-task") == PACK_UP

        first = api("GET", f"{base}/api/questions/{look}", params={"wait": 10})
        assert first.status_code == 200 and first.json()["observation"] == hostile
        stored_photo = api("GET", base + first.json()["photo"])
        assert (stored_photo.headers["content-type"], stored_photo.content) == ("image/png", png())

        with stepping(base, episode_id, "disconnect the laptop") as got:
            page.wait_for_selector(STEP_SHOWN)
            assert page.inner_text("#action") == "disconnect the laptop"
            assert page.inner_text("#step-dialogue") == f"(start)\n{hostile}\n(This is the agent's first turn.)"
            page.get_by_label("What you see now").fill("You disconnect the laptop.")
            page.get_by_label("What you see now").press("Enter")
            page.wait_for_selector(WAITING_SHOWN)
        assert got["response"].status_code == 200
        assert (got["response"].json()["observation"], got["response"].json()["actor"]) == (
            "You disconnect the laptop.",
            "volunteer",
        )

        with stepping(base, episode_id, "ask: Besides the laptop, do you need to pack anything else?") as got:
            page.wait_for_selector(QUESTION_SHOWN)
            assert not page.get_by_role("button", name="Skip").is_visible()  # the episode's questions are hers
            page.get_by_label("Your answer").fill("Yes, my mouse.")
            page.get_by_label("Your answer").press("Enter")
        assert got["response"].json()["observation"] == "Yes, my mouse."

        pending = api(
            "POST",
            f"{base}/api/episodes/{episode_id}/steps",
            params={"wait": 0},
            json={"text": "put the laptop and mouse in the backpack"},
        )
        page.wait_for_selector(STEP_SHOWN)
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "volunteer-open-world.png"), full_page=True)
        page.get_by_role("button", name="End the task…").click()  # apart from Done, and confirmed
        page.get_by_role("button", name="Task done").click()
        page.wait_for_function("document.getElementById('note').textContent.includes('task done')")
        assert not page.is_visible(HOLDING_SHOWN) and page.title() != "pwned"
        last = api("GET", f"{base}/api/questions/{pending.json()['question_id']}", params={"wait": 10}).json()
        assert (last["done"], last["won"]) == (True, True)
        episode = api("GET", f"{base}/api/episodes/{episode_id}").json()

        # The researcher sees the photo beside the first observation, its caption as text.
        review = browser.new_context(bypass_csp=True).new_page()  # wait_for_function evaluates a string
        review.goto(f"{base}/review")
        review.get_by_label("Researcher token").fill(RESEARCHER_TOKEN)
        review.get_by_role("button", name="Sign in").click()
        review.wait_for_selector("#episode-table tbody tr")
        review.goto(f"{base}/review#/episodes/{episode_id}")
        review.wait_for_function("document.querySelector('figure.photo img')?.naturalWidth > 0")
        assert review.inner_text("figure.photo figcaption") == hostile and review.title() != "pwned"
    assert (episode["status"], episode["outcome"], episode["observation"]) == ("finished", "won", hostile)
    assert [t["reply"] for t in episode["turns"]] == [
        "You disconnect the laptop.",
        "Yes, my mouse.",
        "The volunteer ended the episode: the task is done.",
    ]


def test_an_arm_question_shows_its_holder_the_highlighted_3d_view_and_nobody_else(database) -> None:
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        page = join(browser, base)
        body = {"env": "arm", "task": "task2", "params": {"y": 3}, "seed": 3, "answerer": "volunteer"}
        episode_id = api("POST", f"{base}/api/episodes", json=body).json()["id"]
        other_id = api("POST", f"{base}/api/episodes", json={**body, "answerer": "model"}).json()["id"]
        question = api(
            "POST", f"{base}/api/episodes/{episode_id}/steps", params={"wait": 0}, json={"text": "ask: which base?"}
        )
        assert question.status_code == 202
        page.wait_for_selector(QUESTION_SHOWN)
        view = page.get_attribute("#view", "src")
        assert (
            view is not None and view.startswith(f"/viser/{episode_id}/volunteer/?offer=") and page.is_visible("#view")
        )
        page.frame_locator("#view").locator("canvas[data-engine]").wait_for(timeout=30_000)  # viser's client, relayed
        live = lambda: api("GET", f"{base}/api/live3d/{episode_id}").json()["viewer"]["connections"]  # noqa: E731
        for _ in range(100):
            if live() >= 1:
                break
            page.wait_for_timeout(100)
        assert live() >= 1  # its websocket got through with the cookie the page set

        capability = view.split("?offer=")[1]
        offer_id = capability.split(".")[0]
        assert httpx.get(f"{base}/viser/{episode_id}/volunteer/").status_code == 401  # no capability
        assert (
            httpx.get(f"{base}/viser/{episode_id}/volunteer/", params={"offer": f"{offer_id}.forged"}).status_code
            == 401
        )
        assert httpx.get(f"{base}/viser/{other_id}/volunteer/", params={"offer": capability}).status_code == 403
        assert httpx.get(base + view).status_code == 200

        # The viewer's software rendering slows this renderer down: the rest runs without the frame, and a socket of
        # our own stands in for it to see the view closed when the lease ends.
        page.eval_on_selector("#view", "frame => frame.removeAttribute('src')")
        socket_url = f"ws{base.removeprefix('http')}/viser/{episode_id}/volunteer"
        cookie = {"Cookie": f"askloop_view={capability}"}
        with connect(socket_url, subprotocols=[SUBPROTOCOL], max_size=None, additional_headers=cookie) as relayed:
            relayed.recv(timeout=10)  # the scene as it is
            page.get_by_label("Your answer").fill("The first one.")
            page.get_by_label("Your answer").press("Enter")
            page.wait_for_selector(WAITING_SHOWN)
            with pytest.raises(ConnectionClosed):
                while True:
                    relayed.recv(timeout=10)
        assert httpx.get(base + view).status_code == 403  # the lease ended with the answer, and so did the view


def test_a_step_with_long_words_fits_a_phone_and_its_dialogue_reads_turn_by_turn(database) -> None:
    long_word = "x" * 150
    with running_server(database, settings=FAST) as base, chromium_browser() as browser:
        page = join(browser, base)
        created = api("POST", f"{base}/api/episodes", params={"wait": 0}, json={"env": "open", "task": long_word})
        episode_id = created.json()["episode_id"]
        page.wait_for_selector(STEP_SHOWN)
        page.get_by_label("What you see now").fill("A desk.")
        page.get_by_role("button", name="Done", exact=True).click()
        page.wait_for_selector(WAITING_SHOWN)  # the look stored: a step sent before it is refused (409)
        with stepping(base, episode_id, f"pick up the {long_word}") as first:
            page.wait_for_function("document.getElementById('step-title').textContent !== 'Look around'")
            page.get_by_label("What you see now").fill("You hold it.")
            page.get_by_role("button", name="Done", exact=True).click()
        assert first["response"].status_code == 200
        with stepping(base, episode_id, "put it in the backpack"):
            page.wait_for_function("document.getElementById('step-dialogue').textContent.includes('You hold it.')")
            said, told = page.inner_text("#step-dialogue li:not(.start)").split("\n")  # after the first look
            width = page.evaluate("document.documentElement.scrollWidth")
            page.screenshot(path=str(ARTIFACTS / "open-world-long-words.png"), full_page=True)
            page.get_by_label("What you see now").fill("It is in the backpack.")
            page.get_by_role("button", name="Done", exact=True).click()
    assert (said, told) == (f"pick up the {long_word}", "You hold it.")
    assert width <= 390  # no sideways scrolling on a phone
