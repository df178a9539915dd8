"""The volunteer's page in a real browser against ``askloop serve``: a person joining it, what it shows, and the offers
the server made them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import httpx
from sqlalchemy import create_engine, text

from tests.support.auth import RESEARCHER_HEADERS

FAST = {"ASKLOOP_VOLUNTEER_RECONNECT_S": "0.5"}
PHONE = {"width": 390, "height": 844}
DESKTOP = {"width": 1280, "height": 800}
QUESTION_SHOWN = "#question:not([hidden])"
WAITING_SHOWN = "#waiting:not([hidden])"


def join(browser: Any, base: str, name: str | None = None, viewport: dict[str, int] = PHONE) -> Any:
    """A new person opens the volunteer's page (on a phone, unless ``viewport`` says), agrees, and waits for
    questions."""
    invitation = httpx.post(f"{base}/api/invitations", json={}, headers=RESEARCHER_HEADERS).json()
    page = join_by(browser, base, invitation["link"], name, viewport)
    page.wait_for_selector(WAITING_SHOWN)
    return page


def join_by(
    browser: Any,
    base: str,
    link: str,
    name: str | None = None,
    viewport: dict[str, int] = PHONE,
    opened: Callable[[Any], object] | None = None,
) -> Any:
    """A new person opens the invitation's ``link`` (on a phone, unless ``viewport`` says), and agrees to take part.
    ``opened`` is called with the new page before it loads anything (to watch its sockets, say)."""
    page = browser.new_context(viewport=viewport, bypass_csp=True).new_page()
    if opened is not None:
        opened(page)
    page.goto(base + link)
    page.wait_for_function("document.getElementById('consent-text').textContent.length > 0")
    page.get_by_label("I agree to take part").check()
    if name:
        page.get_by_label("Display name (optional)").fill(name)
    page.get_by_role("button", name="Start").click()
    return page


def offers(database: str) -> list[tuple[int, str | None]]:
    """Each offer of a question so far, in order: the volunteer it went to and how it ended."""
    engine = create_engine(database)
    with engine.connect() as connection:
        rows = connection.execute(text("SELECT volunteer_id, ended FROM offers ORDER BY id")).all()
    engine.dispose()
    return [(row[0], row[1]) for row in rows]
