"""The demo page in a real browser: an episode is played, and agent text is shown as text."""

from __future__ import annotations

import httpx
import pytest

from askloop.backend.core.migrate import upgrade_database
from tests.browser import ARTIFACTS, chromium_page
from tests.serving import running_server

pytestmark = pytest.mark.browser


def test_play_an_episode_and_escape_what_the_agent_types(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'page.db'}"
    upgrade_database(url)
    hostile = 'think: <img src=x onerror="document.title=\'pwned\'"><b>bold</b>'
    with running_server(url) as base, chromium_page() as page:
        page.goto(base + "/")
        page.click("text=Start episode")
        page.wait_for_selector("#transcript li")
        assert "Your task is to:" in page.inner_text("#transcript")
        page.fill("input[name=text]", hostile)
        page.press("input[name=text]", "Enter")
        page.wait_for_function("document.querySelectorAll('#transcript li').length >= 2")
        transcript = page.inner_text("#transcript")
        assert hostile in transcript and "OK." in transcript
        assert page.query_selector("#transcript img") is None and page.query_selector("#transcript b") is None
        assert page.title() == "askloop"
        first_command = page.query_selector("#commands button")
        command_text = first_command.inner_text()
        first_command.click()
        page.wait_for_function("document.querySelectorAll('#transcript li').length >= 3")
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "demo-page.png"), full_page=True)
        episode_id = int(page.inner_text("#title").split(":")[0].split()[-1])
        stored = httpx.get(f"{base}/api/episodes/{episode_id}").json()
    assert [t["text"] for t in stored["turns"]] == [hostile, command_text]
