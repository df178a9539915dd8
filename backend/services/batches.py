"""Requests served in batches: those that come together, or while one batch is served, are served together.

A burst of requests (the answers of 20 volunteers, the reads of 20 evaluators) then takes one worker
thread and one transaction or query per batch, not one each, and a request alone is served at once.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Sequence
from typing import Generic, TypeVar

GATHERING_PASSES = 4
"""At most this many times two event loop passes for the requests on their way (under a steady stream, a batch starts
anyway)."""
Item = TypeVar("Item")
Outcome = TypeVar("Outcome")


class Batches(Generic[Item, Outcome]):
    """``await batches(item)``: its outcome, from one call of ``serve`` with every item waiting at that moment.

    ``serve`` returns each item's outcome in order; an exception among them is raised to that item's caller alone,
    and one that ``serve`` raises, to all of the batch's.
    """

    def __init__(self, serve: Callable[[list[Item]], Awaitable[Sequence[Outcome | Exception]]], name: str) -> None:
        self._serve = serve
        self._name = name
        self._waiting: list[tuple[Item, asyncio.Future[Outcome]]] = []
        self._task: asyncio.Task[None] | None = None

    async def __call__(self, item: Item) -> Outcome:
        future: asyncio.Future[Outcome] = asyncio.get_running_loop().create_future()
        self._waiting.append((item, future))
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name=self._name)
        return await future

    async def _run(self) -> None:
        batch: list[tuple[Item, asyncio.Future[Outcome]]] = []
        try:
            await self._gather()
            while self._waiting:
                batch, self._waiting = self._waiting, []
                try:
                    outcomes = await self._serve([item for item, _ in batch])
                except Exception as error:
                    outcomes = [error] * len(batch)
                for (_, future), outcome in zip(batch, outcomes, strict=True):
                    if future.done():  # its caller gave up meanwhile
                        continue
                    if isinstance(outcome, Exception):
                        future.set_exception(outcome)
                    else:
                        future.set_result(outcome)
        finally:  # cancelled (closing): nobody waits for an outcome that will not come
            for _, future in [*batch, *self._waiting]:
                future.cancel()
            self._waiting, self._task = [], None

    async def _gather(self) -> None:
        """Let the requests already on their way join the first batch: the event loop reads what has arrived and runs
        it as far as here, for as long as each pass brings more, a few passes at most (a request alone waits for two)."""
        waiting = -1
        for _ in range(GATHERING_PASSES):
            if len(self._waiting) == waiting:
                return
            waiting = len(self._waiting)
            for _ in range(2):  # one pass reads the sockets; the next runs the requests they started
                await asyncio.sleep(0)

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
