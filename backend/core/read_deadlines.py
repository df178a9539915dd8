"""Deadlines for reading a request, so that a slow client (headers trickled a byte at a time, a socket that says
nothing, a body that stalls) cannot keep a connection open for as long as it likes.

uvicorn's own ``timeout_keep_alive`` closes only an idle connection between two requests, and each byte received
puts it off: a request's headers and body have no deadline there. ``read_deadlines`` gives its HTTP protocol one: a
request's headers must arrive within ``header_s`` of its first byte (or of the connection's opening), and its body
within ``body_s`` of its headers; else the connection is closed.
"""

from __future__ import annotations

import asyncio

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol


def read_deadlines(header_s: float, body_s: float) -> type[HttpToolsProtocol]:
    """uvicorn's httptools protocol with read deadlines (pass it as ``uvicorn.run(..., http=...)``)."""

    class DeadlinedHttpToolsProtocol(HttpToolsProtocol):
        _deadline: asyncio.TimerHandle | None = None

        def _read_within(self, seconds: float | None) -> None:
            """Close the connection unless what is being read arrives within ``seconds`` (None: no deadline)."""
            if self._deadline is not None:
                self._deadline.cancel()
            self._deadline = None if seconds is None else self.loop.call_later(seconds, self.transport.close)

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._read_within(header_s)

        def on_message_begin(self) -> None:
            super().on_message_begin()
            self._read_within(header_s)

        def on_headers_complete(self) -> None:
            super().on_headers_complete()
            self._read_within(body_s)

        def on_message_complete(self) -> None:
            super().on_message_complete()
            self._read_within(None)

        def handle_websocket_upgrade(self) -> None:  # the socket is the websocket protocol's from here
            self._read_within(None)
            super().handle_websocket_upgrade()

        def connection_lost(self, exc: Exception | None) -> None:
            self._read_within(None)
            super().connection_lost(exc)

    return DeadlinedHttpToolsProtocol
