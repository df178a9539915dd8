"""The demo page in a real browser against a real server: each world's help, every kind of turn, phone layout."""

from __future__ import annotations

import re
from collections.abc import Iterator

import httpx
import pytest

from askloop.backend.core.migrate import upgrade_database
from askloop.sim.arm.tasks import ORDINALS
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.browser import ARTIFACTS, chromium_page
from tests.support.serving import running_server

pytestmark = pytest.mark.browser

LISTED = re.compile(r"^(.+) \((-?[\d.]+), (-?[\d.]+)\)$")
TAP_TARGETS = "button, input, select, a, summary"
KINDS = ("think", "ask", "answer", "act", "observation")


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Iterator[str]:
    url = f"sqlite:///{tmp_path_factory.mktemp('page') / 'page.db'}"
    upgrade_database(url)
    with running_server(url) as base_url:
        yield base_url


def open_page(page, base: str) -> None:
    """The demo page by the link ``make run`` prints: the token comes in the address and leaves it at once."""
    page.goto(f"{base}/?token={RESEARCHER_TOKEN}")
    page.wait_for_function("!location.search.includes('token')")


def start(page, env: str = "alfworld", seed: str = "", max_steps: str = "50", **choices: str) -> str:
    """Fill the start form, start, and wait for the new episode's first observation; its id."""
    previous = page.get_attribute("#episode", "data-id")
    page.select_option("select[name=env]", env)
    for name, value in choices.items():
        page.select_option(f"select[name={name}]", value)
    page.fill("input[name=seed]", seed)
    page.fill("input[name=max_steps]", max_steps)
    page.click("text=Start episode")
    page.wait_for_function(
        "previous => document.querySelector('#episode').dataset.id && "
        "document.querySelector('#episode').dataset.id !== previous",
        arg=previous,
    )
    return page.get_attribute("#episode", "data-id")


def play(page, text: str) -> None:
    """Type a turn and wait for its reply."""
    count = page.locator("#transcript > li").count()
    page.fill("input[name=text]", text)
    page.press("input[name=text]", "Enter")
    page.wait_for_function(f"document.querySelectorAll('#transcript > li').length >= {count + 2}")


def listed_objects(page) -> list[tuple[str, float, float]]:
    """The side list of the arm's objects as the page shows it: (name, x, y)."""
    rows = [LISTED.match(text) for text in page.locator("#objects li").all_inner_texts()]
    assert all(rows), rows
    return [(m[1], float(m[2]), float(m[3])) for m in rows if m]


def small_tap_targets(page) -> list[str]:
    """Every visible tap target smaller than 44 x 44 CSS px, described."""
    small = []
    for target in page.locator(TAP_TARGETS).all():
        box = target.bounding_box()
        if box and target.is_visible() and (box["width"] < 44 or box["height"] < 44):
            small.append(f"{target.evaluate('e => e.outerHTML')[:80]} {box['width']:.0f}x{box['height']:.0f}")
    return small


def test_household_episode_commands_by_verb_and_escaped_text(base) -> None:
    hostile = "think: <img src=x onerror=\"document.title='pwned'\"><b>bold</b>"
    with chromium_page() as page:
        page.goto(base + "/")
        # Without the token in the address the page asks for it; once given, it plays.
        assert page.is_visible("#token") and "token" in page.inner_text("#token-note")
        page.get_by_label("Token").fill(RESEARCHER_TOKEN)
        page.click("text=Use this token")
        assert page.is_hidden("#token")
        episode_id = start(page, seed="7")
        assert "Your task is to:" in page.inner_text("#transcript")
        assert page.get_attribute("input[name=text]", "placeholder").startswith("think: ...")
        assert page.is_visible("#household-help") and not page.is_visible("#arm-help")
        play(page, hostile)
        transcript = page.inner_text("#transcript")
        assert hostile in transcript and "OK." in transcript
        assert page.query_selector("#transcript img") is None and page.query_selector("#transcript b") is None
        assert page.title() == "askloop"
        rows = page.locator("#commands .verb").all()
        verbs = [row.locator(".verb-name").inner_text() for row in rows]
        assert "go to" in verbs and len(verbs) == len(set(verbs))
        for verb, row in zip(verbs, rows, strict=True):
            assert all(c == verb or c.startswith(verb + " ") for c in row.locator("button").all_inner_texts())
        command = page.locator("#commands .verb", has_text="go to").locator("button").first
        command_text = command.inner_text()
        command.click()
        page.wait_for_function("document.querySelectorAll('#transcript > li').length >= 5")
        assert page.inner_text("#status") == "2 turns of 50 · reward 0"
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "demo-page.png"), full_page=True)
    stored = httpx.get(f"{base}/api/episodes/{episode_id}", headers=RESEARCHER_HEADERS).json()
    assert [t["text"] for t in stored["turns"]] == [hostile, command_text]


def test_an_arm_episode_played_with_only_the_help_the_page_gives(base) -> None:
    with chromium_page() as page:
        responses, script_errors = [], []
        page.on("response", lambda response: responses.append(response) if "/api/" in response.url else None)
        page.on("pageerror", script_errors.append)
        page.set_viewport_size({"width": 1280, "height": 900})
        open_page(page, base)
        episode_id = start(page, env="arm", seed="3", task="task1")
        help_text = page.inner_text("#arm-help")
        assert "move_to(x1, y1, x2, y2)" in help_text
        assert "x ∈ [0.25, 0.75] m" in help_text and "y ∈ [−0.5, 0.5] m" in help_text  # noqa: RUF001  (the page writes a true minus sign)
        assert '"left" means smaller y' in help_text
        assert page.get_attribute("input[name=text]", "placeholder").startswith("move_to(x1, y1, x2, y2)")
        first_listing = [name for name, _, _ in listed_objects(page)]

        play(page, "think: I should find out which red block is meant.")
        play(page, "move_to(0.5, 0.1)")
        assert "move_to takes four numbers" in page.locator("#transcript > li").last.inner_text()
        question = re.search(r"ask: Which red block should I move\?", help_text)
        assert question
        play(page, question[0])
        answer = page.locator("#transcript > li.answer").last.inner_text()
        assert "from model" in answer
        rank = ORDINALS.index(re.search(r"The (\w+) red block from the left", answer)[1])

        objects = listed_objects(page)
        assert [name for name, _, _ in objects] == first_listing, "the list keeps its order from turn to turn"
        reds = [(x, y) for name, x, y in objects if name == "red block"]
        assert reds == sorted(reds, key=lambda xy: xy[1]), "each colour is listed from left to right"
        (bowl,) = [(x, y) for name, x, y in objects if name == "green bowl"]
        titles = page.locator("#sketch title").all_text_contents()
        assert sorted(titles) == sorted(f"{name} ({x}, {y})" for name, x, y in objects)
        target = sorted(reds, key=lambda xy: xy[1])[rank]  # the help: left is smaller y
        play(page, f"move_to({target[0]}, {target[1]}, {bowl[0]}, {bowl[1]})")
        page.wait_for_selector("#outcome:not([hidden])")
        assert page.inner_text("#outcome-text") == "Won: the task is done after 4 turns, reward 1."
        assert page.inner_text("#status") == "4 turns of 50 · reward 1"
        assert page.is_hidden("#turn")

        looks = {
            kind: page.locator(f"#transcript > li.{kind}").first.evaluate(
                "e => { const s = getComputedStyle(e); "
                "return [s.color, s.fontWeight, s.fontStyle, s.backgroundColor, s.borderLeftColor].join(' '); }"
            )
            for kind in KINDS
        }
        assert len(set(looks.values())) == len(KINDS), looks
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "demo-arm.png"), full_page=True)

        page.click("text=New episode")
        new_id = start_waited(page, episode_id)
        assert new_id != episode_id and page.locator("#transcript > li").count() == 1
        assert page.is_hidden("#outcome") and page.is_visible("#turn")
        replies = [response.text() for response in responses]
    assert script_errors == []
    assert len(replies) == 8  # two episodes (created, read) and four steps
    assert not [reply for reply in replies if re.search("privileged|target_|hint_", reply)]
    stored = httpx.get(f"{base}/api/episodes/{episode_id}", headers=RESEARCHER_HEADERS).json()
    assert stored["outcome"] == "won" and len(stored["turns"]) == 4


def start_waited(page, previous: str) -> str:
    page.wait_for_function("previous => document.querySelector('#episode').dataset.id !== previous", arg=previous)
    return page.get_attribute("#episode", "data-id")


def test_empty_seed_is_random_and_each_error_sits_by_its_form(base) -> None:
    with chromium_page() as page:
        open_page(page, base)
        first = start(page)
        second = start(page)
        seeds = [
            httpx.get(f"{base}/api/episodes/{i}", headers=RESEARCHER_HEADERS).json()["seed"] for i in (first, second)
        ]
        assert len(set(seeds)) == 2, "an empty seed is a fresh random seed each time"
        assert page.inner_text("#title").startswith(f"Episode {second} (seed {seeds[1]}): ")

        transcript = page.inner_text("#transcript")
        page.fill("input[name=seed]", "99999999999")
        page.click("text=Start episode")
        page.wait_for_selector("#start-error:not(:empty)")
        assert "less than or equal to 2147483647" in page.inner_text("#start #start-error")
        assert page.inner_text("#transcript") == transcript and page.is_hidden("#turn-error")

        episode_id = start(page, max_steps="3")
        for _ in range(3):
            httpx.post(
                f"{base}/api/episodes/{episode_id}/steps", json={"text": "look"}, headers=RESEARCHER_HEADERS
            ).raise_for_status()
        page.fill("input[name=text]", "look")
        page.press("input[name=text]", "Enter")
        page.wait_for_selector("#turn-error:not(:empty)")
        assert "finished" in page.inner_text("#turn #turn-error")
        assert page.is_hidden("#start-error") and page.locator("#transcript > li").count() == 1

        start(page, max_steps="2")
        play(page, "look")
        play(page, "think: the limit is near")
        page.wait_for_selector("#outcome:not([hidden])")
        assert page.inner_text("#outcome-text") == "Lost: the step limit of 2 turns was reached, reward 0."
        assert page.inner_text("#status") == "2 turns of 2 · reward 0"


@pytest.mark.parametrize(
    ("env", "question"), [("alfworld", "ask: Where is the mug?"), ("arm", "ask: Which red block should I move?")]
)
def test_an_empty_question_is_refused_with_a_hint_and_spends_no_turn(base, env: str, question: str) -> None:
    with chromium_page() as page:
        open_page(page, base)
        episode_id = start(page, env=env)
        page.fill("input[name=text]", " ASK:  ")
        page.press("input[name=text]", "Enter")
        page.wait_for_selector("#turn-error:not(:empty)")
        assert page.inner_text("#turn-error") == (
            f"Type the question after ask:, like {question} (an empty one would spend a turn)."
        )
        assert page.input_value("input[name=text]") == " ASK:  ", "kept, to finish"
        assert page.locator("#transcript > li").count() == 1
        stored = httpx.get(f"{base}/api/episodes/{episode_id}", headers=RESEARCHER_HEADERS).json()
        assert stored["turns"] == []
        play(page, question)  # the hint's example, as a volunteer would copy it
        assert page.inner_text("#turn-error") == ""


def test_phone_layout_has_no_tap_target_under_44px_and_a_local_favicon(base) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    with chromium_page() as page:
        failed = []
        page.on("pageerror", failed.append)
        page.on("requestfailed", failed.append)
        page.on("response", lambda response: failed.append(response) if response.status >= 400 else None)
        page.set_viewport_size({"width": 390, "height": 844})
        open_page(page, base)
        icon = page.get_attribute("link[rel=icon]", "href")
        served = httpx.get(base + icon)
        assert served.status_code == 200 and served.headers["content-type"].startswith("image/svg+xml")
        assert small_tap_targets(page) == []
        start(page, seed="7")
        assert page.locator("#commands button").count() > 5
        assert small_tap_targets(page) == []
        page.screenshot(path=str(ARTIFACTS / "demo-phone-household.png"), full_page=True)
        start(page, env="arm", seed="3", task="task3")
        play(page, "ask: Which color should be put on the # 1 base?")
        page.click("#transcript details summary")
        assert small_tap_targets(page) == []
        assert page.evaluate("document.documentElement.scrollWidth") <= 390, "nothing scrolls sideways"
        page.screenshot(path=str(ARTIFACTS / "demo-phone-arm.png"), full_page=True)
    assert failed == [], "no script error and no failed request (the favicon is served locally)"
