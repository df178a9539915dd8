"""The pages in Chromium under their Content-Security-Policy, with nothing of theirs refused; and a form another
origin's page posts with the researcher's review cookie changes nothing: neither a page on another port of this host
(which the SameSite=Strict cookie goes with) nor a page of another site (which it does not).

The other pages are served by a second real loopback HTTP server; Chromium signs in on the app, then opens them.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest

from askloop.backend.core.migrate import upgrade_database
from tests.support.auth import RESEARCHER_HEADERS, RESEARCHER_TOKEN
from tests.support.browser import chromium_browser
from tests.support.serving import running_server

pytestmark = pytest.mark.browser


def _erasing_form(action: str) -> bytes:
    """A page that posts an empty form to ``action`` as it loads, as the trial's attacking page did."""
    return (
        f'<!doctype html><form id="f" method="post" action="{action}"></form>'
        '<script>document.getElementById("f").submit()</script>'
    ).encode()


@contextmanager
def other_server(page: bytes) -> Iterator[int]:
    """A loopback HTTP server on a port of its own that answers every GET with ``page``; yields its port."""

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("content-type", "text/html")
            self.send_header("content-length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *_args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server.server_address[1]
    finally:
        server.shutdown()
        server.server_close()


def _join(api: httpx.Client, name: str) -> str:
    version = api.get("/api/volunteers/consent").json()["version"]
    joined = api.post("/api/volunteers", json={"consent": True, "consent_version": version, "display_name": name})
    assert joined.status_code == 201, joined.text
    return str(joined.json()["anonymous_id"])


def _volunteers(api: httpx.Client) -> dict[str, tuple[str | None, bool]]:
    return {v["id"]: (v["display_name"], v["paused"]) for v in api.get("/api/review/volunteers").json()}


def test_the_pages_run_under_their_policy_with_nothing_refused(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'pages.db'}"
    upgrade_database(url)
    with running_server(url) as base, chromium_browser() as browser:
        page = browser.new_page()
        refused: list[str] = []
        page.on("console", lambda message: refused.append(message.text) if "Content Security" in message.text else None)
        page.goto(f"{base}/?token={RESEARCHER_TOKEN}")
        page.wait_for_url(f"{base}/")  # the page's script took the token out of the address bar
        page.goto(f"{base}/volunteer")
        page.wait_for_selector("#consent-text:not(:empty)")  # fetched and written by its script
        page.goto(f"{base}/review")
        page.get_by_label("Researcher token").fill("not the token")
        page.get_by_role("button", name="Sign in").click()
        page.wait_for_selector("#sign-in-error:not(:empty)")
        assert refused == []


def test_a_form_from_another_port_or_site_erases_nobody_and_one_from_the_app_does(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'cross-site.db'}"
    upgrade_database(url)
    with running_server(url) as base, httpx.Client(base_url=base, headers=RESEARCHER_HEADERS, timeout=30) as api:
        kept, erased = _join(api, "Ann"), _join(api, "Bo")
        port = base.rsplit(":", 1)[1]
        with (
            other_server(_erasing_form(f"{base}/api/review/volunteers/{kept}/erase")) as other,
            chromium_browser() as b,
        ):
            context = b.new_context()
            page = context.new_page()
            page.goto(f"{base}/review")
            signed_in = page.evaluate(
                """async token => (await fetch('/api/review/session', {method: 'POST',
                    headers: {'content-type': 'application/json'}, body: JSON.stringify({token})})).status""",
                RESEARCHER_TOKEN,
            )
            assert signed_in == 200

            # Another port of this host: the browser sends the cookie, the server refuses the request.
            with page.expect_response(f"{base}/api/review/volunteers/{kept}/erase") as answer:
                page.goto(f"http://127.0.0.1:{other}/")
            assert answer.value.status == 403 and "another site" in answer.value.json()["detail"]
            # Another site (localhost is not 127.0.0.1): the cookie stays behind.
            with page.expect_response(f"{base}/api/review/volunteers/{kept}/erase") as answer:
                page.goto(f"http://localhost:{other}/")
            assert answer.value.status == 401
            assert _volunteers(api)[kept] == ("Ann", False)

            # The same form on the app's own page does erase: the cookie still works where it belongs.
            page.goto(f"http://127.0.0.1:{port}/review")
            with page.expect_response(f"{base}/api/review/volunteers/{erased}/erase") as answer:
                page.evaluate(
                    """action => { const form = document.createElement('form');
                        form.method = 'post'; form.action = action; document.body.append(form); form.submit(); }""",
                    f"/api/review/volunteers/{erased}/erase",
                )
            assert answer.value.status == 200
            context.close()
        assert _volunteers(api) == {kept: ("Ann", False), erased: (None, True)}
