"""An evaluator's HTTP/1.1 keep-alive connection with nothing but a protocol library (h11) between it and the socket:
what a bench times is the server, not a client's own work (httpx spends tens of milliseconds of the bench's CPU on 20
requests at once on a loaded machine)."""

from __future__ import annotations

import asyncio
import json
from typing import Any
from urllib.parse import urlsplit

import h11

from tests.support.auth import RESEARCHER_HEADERS


class Evaluator:
    """One episode's evaluator on its own keep-alive HTTP/1.1 connection."""

    def __init__(self, host: str, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.host, self.reader, self.writer = host, reader, writer
        self.http = h11.Connection(h11.CLIENT)

    @classmethod
    async def open(cls, base: str) -> Evaluator:
        url = urlsplit(base)
        assert url.hostname is not None and url.port is not None
        return cls(url.netloc, *await asyncio.open_connection(url.hostname, url.port))

    async def post(self, target: str, body: dict[str, Any]) -> tuple[int, bytes]:
        """The status and body of the answer to a JSON POST, on a new connection if the server closed this one."""
        if self.reader.at_eof():
            # The server closed it while idle (its keep-alive ran out between two bursts): reconnect, as httpx would.
            await self.close()
            hostname, port = self.host.rsplit(":", 1)
            self.reader, self.writer = await asyncio.open_connection(hostname, int(port))
            self.http = h11.Connection(h11.CLIENT)
        data = json.dumps(body).encode()
        headers = [("host", self.host), ("content-type", "application/json"), ("content-length", str(len(data)))]
        request = h11.Request(method="POST", target=target, headers=headers + list(RESEARCHER_HEADERS.items()))
        self.writer.write(
            self.http.send(request) + self.http.send(h11.Data(data=data)) + self.http.send(h11.EndOfMessage())
        )
        status, chunks = 0, []
        while not isinstance(event := self.http.next_event(), h11.EndOfMessage):
            if event is h11.NEED_DATA:
                self.http.receive_data(await self.reader.read(65536))
            elif isinstance(event, h11.Response):
                status = event.status_code
            elif isinstance(event, h11.Data):
                chunks.append(event.data)
        self.http.start_next_cycle()
        return status, b"".join(chunks)

    async def close(self) -> None:
        self.writer.close()
        await self.writer.wait_closed()
