"""The review pages in a real browser against the real server: sign in, filter, open episodes, mark, export, replay.

One test walks the whole workspace, since each step needs the episodes the ones before stored: a
household episode full of hostile text, one a volunteer answered over the real socket, and an
arm episode played to its end, whose 3D replay is embedded beside its dialogue.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import httpx
import pytest

from askloop.agents import make_agent, rollout
from askloop.backend.core.auth import SESSION_COOKIE
from askloop.backend.core.migrate import upgrade_database
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.rest_episode import RestEpisode
from tests.support.scene import scene_shown
from tests.support.served_volunteers import volunteer_answers
from tests.support.serving import running_server

pytestmark = pytest.mark.browser

LONG_WORD = "x" * 400
HOSTILE = [
    "think: <script>window.pwned = 1</script>",
    'think: <img src=x onerror="window.pwned = 2">',
    "think: javascript:window.pwned=3",
    f"think: {LONG_WORD}",
    "think: \u202eright-to-left override\u202c and \u200fmark",
]


def _wait_until(check, timeout: float = 20.0) -> Any:
    end = time.monotonic() + timeout
    while not (found := check()) and time.monotonic() < end:
        time.sleep(0.2)
    return found


def test_a_researcher_reviews_filters_marks_exports_and_replays_in_the_browser(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'review.db'}"
    upgrade_database(url)
    ARTIFACTS.mkdir(exist_ok=True)
    with running_server(url) as base, httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=60) as api:
        hostile = api.post("/api/episodes", json={"env": "alfworld", "seed": 4, "agent": "<script>x</script>"}).json()
        prompt = {"role": "user", "content": "<script>window.pwned = 4</script> what next?"}
        call = {"kind": "chat", "request": {"model": "m"}, "prompt": [prompt], "reply": HOSTILE[0]}
        for number, turn in enumerate(HOSTILE):
            body = {"text": turn, **({"llm_calls": [call]} if number == 1 else {})}  # the first turn has none
            assert api.post(f"/api/episodes/{hostile['id']}/steps", json=body).status_code == 200
        answered = api.post(
            "/api/episodes", json={"env": "alfworld", "seed": 5, "answerer": "volunteer", "agent": "asker"}
        ).json()
        volunteer_answers(base, answered["id"], "In the <i>cabinet</i> 2.", display_name="<b>Ann</b>")
        arm = RestEpisode(api, {"env": "arm", "task": "task2", "params": {"y": 2}, "seed": 3, "agent": "arm-expert"})
        assert rollout(make_agent("arm-expert"), arm).won
        features = set(api.get("/openapi.json").json()["paths"])

        with chromium_browser() as browser:
            # Without the page's Content-Security-Policy, which would hide an escaping mistake (and stops Playwright's
            # own waiting scripts): the hostile text below must stay text by itself.
            context = browser.new_context(viewport={"width": 1200, "height": 760}, bypass_csp=True)
            page = context.new_page()
            page.goto(f"{base}/review")

            # Sign in: a wrong token is refused; the right one gives an HttpOnly, SameSite cookie that expires.
            form = page.locator("#sign-in-form")
            form.get_by_label("Researcher token").fill("not the token")
            form.get_by_role("button", name="Sign in").click()
            page.wait_for_function(
                "document.getElementById('sign-in-error').textContent.includes('not the researcher')"
            )
            form.get_by_label("Researcher token").fill(RESEARCHER_TOKEN)
            form.get_by_role("button", name="Sign in").click()
            page.wait_for_selector("#episode-table tbody tr")
            (cookie,) = [c for c in context.cookies() if c["name"] == SESSION_COOKIE]
            assert cookie["httpOnly"] and cookie["sameSite"] == "Strict" and cookie["expires"] > time.time()
            assert page.locator("#episode-table tbody tr").count() == 3

            # Pages by cursor: two to a page (the address may choose the size), the next page, and back.
            newest = page.locator("#episode-table tbody tr td a").all_inner_texts()
            page.evaluate("location.hash = '#/episodes?limit=2'")
            page.wait_for_function("document.querySelectorAll('#episode-table tbody tr').length === 2")
            assert page.locator("#count").inner_text() == "Page 1: 2 episodes, and more on the next pages."
            assert page.locator("#previous").is_disabled()
            page.locator("#next").click()
            page.wait_for_function("document.getElementById('count').textContent.startsWith('Page 2')")
            assert page.locator("#episode-table tbody tr td a").all_inner_texts() == newest[2:]
            assert page.locator("#next").is_disabled()
            page.locator("#previous").click()
            page.wait_for_function("document.getElementById('count').textContent.startsWith('Page 1')")
            assert page.locator("#episode-table tbody tr td a").all_inner_texts() == newest[:2]

            # Filter: the world, then text in the dialogue; the export link carries the same filters.
            page.locator("#filters select[name=env]").select_option("alfworld")
            page.locator("#filters input[name=text]").fill("cabinet")
            page.locator("#filters").get_by_role("button", name="Filter").click()
            page.wait_for_function("document.querySelectorAll('#episode-table tbody tr').length === 1")
            assert page.locator("#episode-table tbody tr td").first.inner_text() == str(answered["id"])
            export = page.locator("#export")
            if "/api/review/export" in features:
                query = parse_qs(urlsplit(export.get_attribute("href") or "").query)
                assert query["env"] == ["alfworld"] and query["text"] == ["cabinet"] and query["table"] == ["episodes"]
                page.locator("#export-format").select_option("csv")
                assert "format=csv" in (export.get_attribute("href") or "")
            else:
                assert "not available" in export.inner_text()

            # The volunteer's episode: the facts beside the question, who answered and how fast; mark the answer.
            page.locator("#episode-table tbody tr a").first.click()
            question = page.locator("#dialogue > li.ask").first
            question.wait_for()
            assert "In the <i>cabinet</i> 2." in question.locator(".turn.answer").inner_text()
            assert "answer from volunteer v-" in question.locator(".turn.answer .label").inner_text()
            facts = question.locator(".facts li").first.inner_text()
            assert " is in " in facts, facts  # the room's true placement of objects, as the volunteer read it
            assert "<b>Ann</b>" in question.locator(".answers .who").inner_text()
            if "/api/review/answers/{answer_id}/judgement" in features:
                question.locator("form.mark select").select_option("wrong")
                question.locator("form.mark input").fill("it was in the fridge")
                question.locator("form.mark button").click()
                page.wait_for_function(
                    "document.querySelector('.marked').textContent.startsWith('Marked wrong by researcher on ')"
                )
            else:
                assert "not available" in question.inner_text()

            # Hostile text is shown as text: no script ran, no element was made of it, long words wrap.
            page.goto(f"{base}/review#/episodes/{hostile['id']}")
            page.wait_for_selector("#dialogue > li.think")
            dialogue = page.locator("#dialogue")
            text = dialogue.inner_text()
            for turn in HOSTILE[:3]:
                assert turn.removeprefix("think: ") in text
            assert "\u202eright-to-left override" in text
            if "/api/episodes/{episode_id}/turns/{index}/llm" in features:  # the model's prompt, as text too
                assert page.locator("#dialogue details.prompt").count() == 1  # on the turn with calls, only
                with_calls = page.locator("#dialogue li[data-index='1'] details.prompt")
                with_calls.locator("summary").click()
                with_calls.locator("pre").first.wait_for()
                assert prompt["content"] in with_calls.inner_text()
            assert page.evaluate("window.pwned") is None
            assert page.locator("#dialogue script, #dialogue img, #episode-facts script").count() == 0
            assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
            page.goto(f"{base}/review#/episodes")
            page.wait_for_function("document.querySelectorAll('#episode-table tbody tr').length === 3")
            assert "<script>x</script>" in page.locator("#episode-table").inner_text()
            assert page.evaluate("window.pwned") is None

            # The arm episode: its 3D replay beside the dialogue, jumping to the turn clicked.
            page.goto(f"{base}/review#/episodes/{arm.id}")
            frame = page.frame_locator("#replay-frame")
            frame.locator("canvas[data-engine]").wait_for(timeout=30_000)
            assert _wait_until(lambda: (api.get(f"/api/live3d/{arm.id}").json()["viewer"] or {}).get("updates"))
            page.set_default_timeout(90_000)  # software WebGL in the frame can starve the page on a busy machine
            move = page.locator("#dialogue > li.act").first  # after the question: neither the first turn nor the last
            index = int(move.get_attribute("data-index") or 0)
            assert 0 < index < len(api.get(f"/api/episodes/{arm.id}").json()["turns"]) - 1
            move.get_by_role("button", name="Replay from here").dispatch_event("click")
            status = page.locator("#replay-status")
            assert _wait_until(lambda: status.inner_text() == f"Replaying from turn {index + 1}.", 90), (
                status.inner_text()
            )
            assert "current" in (move.get_attribute("class") or "")
            viewer = api.get(f"/api/live3d/{arm.id}").json()["viewer"]
            assert viewer["mode"] == "replay" and viewer["researcher_layer"] and viewer["connections"] >= 1
            assert viewer["jumped_to_turn"] == index
            drawn = _wait_until(lambda: scene_shown(page.locator("#replay-frame").screenshot()) > 0.2, 40)
            page.screenshot(path=str(ARTIFACTS / "review-arm-replay.png"))
            assert drawn, "see review-arm-replay.png"

            # Volunteers: the page reads the judge's figures, or says they are not there yet.
            page.goto(f"{base}/review#/volunteers")
            note = page.locator("#volunteers-note")
            if "/api/review/volunteers" in features:
                page.wait_for_selector("#volunteer-table tbody tr")
                assert "<b>Ann</b>" in page.locator("#volunteer-table").inner_text()
            else:
                page.wait_for_function(
                    "document.getElementById('volunteers-note').textContent.includes('not available')"
                )
                assert "not available" in note.inner_text()

            # Sign out: the review API refuses the browser again.
            page.get_by_role("button", name="Sign out").click()
            page.wait_for_selector("#sign-in:not([hidden])")
            assert page.evaluate("fetch('/api/review/episodes').then((r) => r.status)") == 401


def test_a_reply_cut_at_max_tokens_is_marked_on_its_call(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'cut.db'}"
    upgrade_database(url)
    with running_server(url) as base, httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=60) as api:
        episode = api.post("/api/episodes", json={"env": "alfworld", "seed": 4, "agent": "aba"}).json()
        prompt = [{"role": "user", "content": "what next?"}]
        for text, finish_reason in (("look", "stop"), ("go to", "length")):
            call = {"kind": "chat", "request": {"model": "m"}, "prompt": prompt, "reply": text}
            body = {"text": text, "llm_calls": [{**call, "finish_reason": finish_reason}]}
            assert api.post(f"/api/episodes/{episode['id']}/steps", json=body).status_code == 200
        with chromium_browser() as browser:
            page = browser.new_context(viewport={"width": 1200, "height": 760}).new_page()
            page.goto(f"{base}/review")
            form = page.locator("#sign-in-form")
            form.get_by_label("Researcher token").fill(RESEARCHER_TOKEN)
            form.get_by_role("button", name="Sign in").click()
            page.wait_for_selector("#episode-table tbody tr")
            page.goto(f"{base}/review#/episodes/{episode['id']}")
            notes = []
            for index in (0, 1):
                details = page.locator(f"#dialogue li[data-index='{index}'] details.prompt")
                details.locator("summary").click()
                details.locator("pre").first.wait_for()
                notes.append(details.locator("p.cut").all_inner_texts())
            assert notes == [[], ["The reply was cut at max_tokens: the model had not finished."]]
