"""The API docs in a real browser, with every request that would leave the machine refused."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

import pytest
from playwright.sync_api import Route

from tests.support.auth import RESEARCHER_TOKEN
from tests.support.browser import ARTIFACTS, chromium_page
from tests.support.serving import running_server

pytestmark = pytest.mark.browser

REDOC_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"
OPERATIONS = [
    ("POST", "/api/episodes"),
    ("GET", "/api/episodes"),
    ("POST", "/api/episodes/{episode_id}/steps"),
    ("GET", "/api/episodes/{episode_id}"),
    ("GET", "/api/health"),
]


@pytest.mark.parametrize("page_path", ["/docs", "/redoc"])
def test_the_api_docs_list_the_operations_offline(tmp_path: Path, page_path: str) -> None:
    elsewhere: list[str] = []
    with running_server(f"sqlite:///{tmp_path / 'docs.db'}") as base, chromium_page() as page:

        def only_this_server(route: Route) -> None:
            if urlsplit(route.request.url).netloc == urlsplit(base).netloc or route.request.url.startswith("data:"):
                route.continue_()
            else:
                elsewhere.append(route.request.url)
                route.abort()

        page.route("**/*", only_this_server)
        page.goto(base + page_path)
        if page_path == "/docs":
            page.wait_for_selector(".opblock-summary-path", timeout=20_000)
            listed = page.evaluate(
                """[...document.querySelectorAll('.opblock-summary')].map(s => [
                    s.querySelector('.opblock-summary-method').innerText,
                    s.querySelector('.opblock-summary-path').getAttribute('data-path')])"""
            )
            shown = {(method, path.replace("\u200b", "")) for method, path in listed if path}
        else:
            page.wait_for_selector("text=Start an episode and return its first observation.", timeout=20_000)
            listed = page.evaluate(
                """[...document.querySelectorAll('span.http-verb')].map(verb => [
                    verb.innerText.toUpperCase(), verb.nextElementSibling && verb.nextElementSibling.innerText])"""
            )
            shown = {(method, path) for method, path in listed if path}
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / f"api{page_path.replace('/', '-')}.png"), full_page=False)
    # ReDoc's menu links to its maker with a logo from its CDN: an image, nothing the page needs to work.
    assert [url for url in elsewhere if url != REDOC_LOGO] == []
    assert set(OPERATIONS) <= shown, shown


@pytest.mark.parametrize("path", ["/api/episodes", "/api/runs"])
def test_try_it_out_in_the_docs_succeeds_with_the_example_as_it_stands(tmp_path: Path, path: str) -> None:
    with running_server(f"sqlite:///{tmp_path / 'docs.db'}") as base, chromium_page() as page:
        page.goto(base + "/docs")
        page.click("button.authorize")
        evaluator = page.locator(".auth-container").first
        evaluator.locator("input").fill(RESEARCHER_TOKEN)
        evaluator.locator("button.authorize").click()
        page.click("button.close-modal")
        operation = page.locator(f".opblock-post:has(.opblock-summary-path[data-path='{path}'])")
        operation.locator(".opblock-summary").click()
        operation.locator("button.try-out__btn").click()
        sent = operation.locator("textarea.body-param__text").input_value()
        operation.locator("button.execute").click()
        status = operation.locator(".live-responses-table td.response-col_status:not(.col_header)")
        status.wait_for(timeout=20_000)
        assert status.inner_text().strip() == ("201" if path == "/api/episodes" else "202"), sent
        assert '"env": "alfworld"' in sent and "string" not in sent
