"""Guards in front of every route: cookies count only on requests from the app's own pages, and every answer carries
the headers that keep a browser from reading it other than as sent.

``SameOriginCookies`` refuses a request that a credential cookie would authorise (the review session, the 3D
viewer's, the volunteer's view) when another origin's page sent it. ``SameSite=Strict`` does not stop that: a site
is a host whatever its port, so a page on another port of this host posts forms, and opens websockets, with our
cookies. ``SecurityHeaders`` adds ``X-Content-Type-Options: nosniff`` to every answer and a Content-Security-Policy
to every page. ``AttemptLimit`` counts a route's attempts per address (the review's sign-in).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from urllib.parse import urlsplit

from fastapi.responses import JSONResponse
from starlette.datastructures import Headers, MutableHeaders
from starlette.requests import HTTPConnection
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from starlette.websockets import WebSocket

from askloop.backend.api.deps import refuse_socket
from askloop.backend.core.auth import SESSION_COOKIE, bearer_token
from askloop.backend.live3d.relay import COOKIES, VIEW_COOKIE

CREDENTIAL_COOKIES = frozenset({SESSION_COOKIE, VIEW_COOKIE, *COOKIES.values()})
READS = frozenset({"GET", "HEAD", "OPTIONS"})
DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}
CROSS_SITE = (
    "refused: this request came from another site's page (or another port of this host), and the cookie it carries "
    "is honoured only on requests from this server's own pages; a script sends its token as Authorization: Bearer"
)


def from_another_origin(scope: Scope) -> bool:
    """Whether a browser says this request was sent by a page of another origin: by ``Sec-Fetch-Site`` where it sends
    one, else by ``Origin``. A request with neither (a script's) is taken as it comes."""
    headers = Headers(scope=scope)
    site = headers.get("sec-fetch-site")
    if site is not None:
        return site not in ("same-origin", "none")  # "none": the user typed the address or followed a bookmark
    origin = headers.get("origin")
    return origin is not None and _host_and_port(origin) != _host_and_port(f"//{headers.get('host', '')}", origin)


def _host_and_port(address: str, scheme_of: str | None = None) -> tuple[str | None, int | None]:
    """The host and port an origin (``http://host:port``) or a Host header (``//host:port``, the scheme's default port
    taken from ``scheme_of``) names; ``(None, None)`` for an opaque origin (``null``) or one that does not parse."""
    try:
        parts = urlsplit(address)
        scheme = urlsplit(scheme_of).scheme if scheme_of else parts.scheme
        return parts.hostname, parts.port or DEFAULT_PORTS.get(scheme)
    except ValueError:
        return None, None


def _authorised_by_cookie(scope: Scope) -> bool:
    """The request carries a credential cookie, and no bearer token, which the routes would take before it."""
    connection = HTTPConnection(scope)
    return bearer_token(connection) is None and not CREDENTIAL_COOKIES.isdisjoint(connection.cookies)


class SameOriginCookies:
    """Refuse (403, nothing changed) a websocket, or a request that may change something, that a credential cookie
    would authorise and a page of another origin sent. Reads pass: another origin cannot read their answers."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        guarded = scope["type"] == "websocket" or (scope["type"] == "http" and scope["method"] not in READS)
        if guarded and _authorised_by_cookie(scope) and from_another_origin(scope):
            if scope["type"] == "websocket":
                await refuse_socket(WebSocket(scope, receive, send), 403, CROSS_SITE)
            else:
                await JSONResponse(status_code=403, content={"detail": CROSS_SITE, "errors": []})(scope, receive, send)
            return
        await self.app(scope, receive, send)


# The pages show text from agents, volunteers and worlds; they write it with textContent only, and this policy would
# stop any script a mistake let in. The 3D view is a frame of this origin (the review's replay, the volunteer's view).
PAGE_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; connect-src 'self'; "
    "frame-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
PAGES = frozenset({"/", "/review", "/volunteer"})
NOSNIFF = {"x-content-type-options": "nosniff"}
VIEWER_PREFIX = "/viser/"


def page_policy(path: str) -> str:
    """The Content-Security-Policy of an HTML answer at ``path``: the full policy for the app's own pages; for others
    (viser's client, the API docs, whose scripts are not ours to vouch for) only who may frame them: the app's own
    pages for the 3D view, nobody for the rest."""
    if path in PAGES:
        return PAGE_POLICY
    return "frame-ancestors 'self'" if path.startswith(VIEWER_PREFIX) else "frame-ancestors 'none'"


class SecurityHeaders:
    """``X-Content-Type-Options: nosniff`` on every answer (a photo is never read as a page or a script), and each
    page's Content-Security-Policy (``page_policy``)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers.update(NOSNIFF)
                if headers.get("content-type", "").startswith("text/html"):
                    headers.setdefault("content-security-policy", page_policy(scope["path"]))
            await send(message)

        await self.app(scope, receive, with_headers)


class AttemptLimit:
    """At most ``attempts`` in any ``window_s`` seconds from one address, counted in this process."""

    def __init__(self, attempts: int, window_s: float = 60.0, addresses: int = 10_000) -> None:
        self.attempts, self.window_s, self.addresses = attempts, window_s, addresses
        self._times: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def wait_s(self, address: str) -> int:
        """Count an attempt from ``address``: 0 if it may go ahead, else the whole seconds until one may (uncounted)."""
        now = time.monotonic()
        with self._lock:
            if len(self._times) >= self.addresses:  # forget the addresses that have no attempt in the window
                self._times = {a: t for a, t in self._times.items() if t[-1] > now - self.window_s}
            recent = self._times.setdefault(address, deque())
            while recent and recent[0] <= now - self.window_s:
                recent.popleft()
            if len(recent) >= self.attempts:
                return max(1, math.ceil(recent[0] + self.window_s - now))
            recent.append(now)
            return 0
