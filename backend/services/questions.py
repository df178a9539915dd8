"""The question desk: pending questions offered to connected volunteers, one at a time, and their answers delivered once.

Routing state lives in the database (``question_store``); this process holds only the sockets
of the volunteers connected to it. A round of the desk answers what the human model must
answer (``volunteer_then_model`` past its timeout), ends lapsed leases, and offers every
question nobody holds to a free volunteer: first to those it was never offered to, then to
whoever had it least often and longest ago. It runs when something changes (a question, an
answer, a skip, a connection) and at the next deadline; nothing is polled by the browser.

A question just asked does not wait for a round: the thread that stored it offers it at once to
a free volunteer connected here (``asked``), unless older questions are waiting for one. Which
volunteers are free is kept in memory only to spread concurrent offers over different people;
the database's unique open offers decide, and a round corrects what memory got wrong.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, Protocol

from anyio import to_thread
from sqlalchemy import Connection
from sqlalchemy.orm import Session, sessionmaker
from starlette.websockets import WebSocketDisconnect

from askloop.backend.models import utcnow
from askloop.backend.schemas import StepResult
from askloop.backend.services import question_store
from askloop.backend.services.episodes import EpisodeService, PendingQuestion, Reply
from askloop.backend.services.notifier import LocalNotifier, next_wake
from askloop.backend.services.question_store import OfferRow, QuestionRow

log = logging.getLogger("askloop")

MAX_ANSWER = 2000
DONT_KNOW = "I don't know."
LONGEST_NAP_S = 30.0


class QuestionNotFoundError(LookupError):
    def __init__(self, question_id: int) -> None:
        super().__init__(f"question {question_id} does not exist")


class VolunteerLink(Protocol):
    """A volunteer's open socket in this process."""

    async def send(self, message: dict[str, Any]) -> None: ...


@dataclass(frozen=True)
class Connected:
    volunteer_id: int
    anonymous_id: str
    connection_id: int
    link: VolunteerLink


Push = tuple[int, dict[str, Any]]
"""A message for the volunteer with this id, sent if they are connected here."""


class QuestionDesk:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        episodes: EpisodeService,
        notifier: LocalNotifier,
        *,
        lease_s: float = 60.0,
        reconnect_s: float = 10.0,
        shared: bool = False,
    ) -> None:
        """``shared``: other server processes may use the same database (PostgreSQL with its notifier)."""
        self.sessions = sessions
        self.episodes = episodes
        self.notifier = notifier
        self.lease = timedelta(seconds=lease_s)
        self.grace = timedelta(seconds=reconnect_s)
        self.shared = shared
        self._links: dict[int, Connected] = {}
        self._picking = threading.Lock()  # guards _links' membership, _busy and _backlog (offers are made in threads)
        self._busy: dict[int, float] = {}
        """Volunteers connected here who hold a question, with the number of the change that found them so; ``inf``
        while an offer to them is being written (a round's correction leaves those and later ones alone)."""
        self._changes = itertools.count()
        self._backlog = False
        """The last round left questions nobody here could take: new ones queue behind them, for the rounds."""
        self._loop: asyncio.AbstractEventLoop | None = None
        self._next_round = 0.0
        """When the routing loop next runs a round unless woken (``time.monotonic``)."""
        self._sending: set[asyncio.Task[None]] = set()
        self._wake = asyncio.Event()
        self._task: asyncio.Task[None] | None = None

    # -- life ---------------------------------------------------------------------------------

    async def start(self) -> None:
        """Begin routing. Leases held before a restart run out after the grace period unless their holder comes back."""
        self._wake = asyncio.Event()
        self._loop = asyncio.get_running_loop()
        if not self.shared:
            await self.in_session(question_store.close_all_connections)
        await self.in_session(question_store.leave_unconnected)
        self._task = asyncio.create_task(self._run(), name="question-desk")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None

    def poke(self) -> None:
        """Ask for a routing round soon (from the event loop's thread)."""
        self._wake.set()

    async def _run(self) -> None:
        async with self.notifier.subscribe("questions") as queue:
            forward = asyncio.create_task(self._forward(queue))
            try:
                while True:
                    self._wake.clear()
                    try:
                        nap = await self._round()
                    except Exception:
                        log.exception("question desk: a routing round failed")
                        nap = 1.0
                    self._next_round = time.monotonic() + nap
                    try:  # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow the cancellation that stops us
                        async with asyncio.timeout(nap):
                            await self._wake.wait()
                    except TimeoutError:
                        pass
            finally:
                forward.cancel()

    async def _forward(self, queue: asyncio.Queue[str]) -> None:
        while True:
            await queue.get()
            self._wake.set()

    async def in_session(self, work: Callable[..., Any], *args: Any) -> Any:
        def run() -> Any:
            with self.sessions() as session:
                return work(session, *args)

        return await to_thread.run_sync(run)

    async def _push(self, pushes: list[Push]) -> None:
        for volunteer_id, message in pushes:
            connected = self._links.get(volunteer_id)
            if connected is not None:
                await _send_or_log(connected, message)

    # -- a routing round ----------------------------------------------------------------------

    async def _round(self) -> float:
        """One round; returns the seconds until the next deadline."""
        pushes, due, nap = await self.in_session(self._route)
        await self._push(pushes)
        for question in due:
            await self._push(await self.in_session(self._answer_by_model, question))
        return nap

    def _answer_by_model(self, session: Session, question: QuestionRow) -> list[Push]:
        """The human model answers in the volunteers' place; whoever held the question is told it is gone."""
        holders = [o.volunteer_id for o in question_store.open_offers(session) if o.question_id == question.id]
        if self.episodes.answer(session, question, Reply("model"), self._claim(question, None, None)) is None:
            return []
        self._answered(question, "questions")  # a holder connected to another process is free again
        self._free(holders)
        return [(holder, {"type": "withdrawn", "question_id": question.id}) for holder in holders]

    def _route(self, session: Session) -> tuple[list[Push], list[QuestionRow], float]:
        """End lapsed leases and offer what nobody holds; the pushes, the questions due to the model, and the nap."""
        read = next(self._changes)
        now = utcnow()
        pushes: list[Push] = []
        due: list[QuestionRow] = []
        unheld: list[QuestionRow] = []
        busy: set[int] = set()
        deadlines: list[datetime] = []
        for question, held in question_store.pending_questions(session):
            if question.model_after is not None and question.model_after <= now:
                due.append(question)  # its holder, if any, is told when the model has answered
                if held is not None:
                    busy.add(held.volunteer_id)
                continue
            if held is not None and held.expires_at(self.grace) <= now:
                how = "expired" if held.left_at is None else "disconnected"
                if question_store.end_offer(session, held.id, how):
                    pushes.append((held.volunteer_id, {"type": "withdrawn", "question_id": held.question_id}))
                held = None
            if held is None:
                unheld.append(question)
            else:
                busy.add(held.volunteer_id)
                deadlines.append(held.expires_at(self.grace))
            if question.model_after is not None:
                deadlines.append(question.model_after)
        with self._picking:  # what this round read corrects what was marked before it read
            for volunteer_id, marked in list(self._busy.items()):
                if marked < read and volunteer_id not in busy:
                    del self._busy[volunteer_id]
            for volunteer_id in busy & self._links.keys():
                self._busy.setdefault(volunteer_id, read)
        offered, left = self._offer(session, unheld)
        with self._picking:
            self._backlog = left
        deadlines += [offer.lease_until for offer in offered]
        pushes += self._messages(session, offered, unheld)
        nap = min([(d - utcnow()).total_seconds() for d in deadlines] + [LONGEST_NAP_S])
        return pushes, due, max(nap, 0.01)

    def _offer(
        self, session: Session, questions: list[QuestionRow], *, asked: bool = False
    ) -> tuple[list[OfferRow], bool]:
        """Offer the questions, oldest first, to free volunteers connected here, in one transaction.

        Returns the offers made, and whether some question found no free volunteer. ``asked``: the
        questions were just asked, so none was offered before.
        """
        with self._picking:
            free = [v for v in self._links if v not in self._busy]
        free = question_store.not_paused(session, free) if questions and free else []
        if not questions or not free:
            return [], bool(questions)
        before = {} if asked else question_store.previous_offers(session, [q.id for q in questions], free)
        never = datetime.min.replace(tzinfo=UTC)
        choices: dict[int, int] = {}
        with self._picking:
            free = [v for v in free if v not in self._busy]
            for question in questions:
                if not free:
                    break
                count_and_when = {v: before.get((question.id, v), (0, never)) for v in free}
                chosen = min(free, key=lambda v: (count_and_when[v][0], count_and_when[v][1] or never))
                free.remove(chosen)
                self._busy[chosen] = math.inf
                choices[question.id] = chosen
        try:
            offers = question_store.offer_each(session, choices, lease=self.lease)
        except BaseException:
            self._free(list(choices.values()), writing=True)
            raise
        made = {offer.volunteer_id for offer in offers}
        refused = [v for v in choices.values() if v not in made]  # the question was taken, or they hold another one
        taken = question_store.busy_among(session, refused) if refused else set()
        with self._picking:
            for volunteer_id in choices.values():
                if self._busy.get(volunteer_id) == math.inf:
                    if volunteer_id in made or volunteer_id in taken:
                        self._busy[volunteer_id] = next(self._changes)
                    else:
                        del self._busy[volunteer_id]
        return offers, len(offers) < len(questions)

    def _free(self, volunteer_ids: list[int], *, writing: bool = False) -> None:
        """These volunteers hold no question any more (or, ``writing``, the offer to them was not written)."""
        with self._picking:
            for volunteer_id in volunteer_ids:
                if not writing or self._busy.get(volunteer_id) == math.inf:
                    self._busy.pop(volunteer_id, None)

    def _messages(self, session: Session, offers: list[OfferRow], questions: list[QuestionRow]) -> list[Push]:
        """The question messages of these offers (each of one of ``questions``), for their volunteers."""
        by_id = {question.id: question for question in questions}
        dialogues = (
            question_store.dialogues(session, {by_id[o.question_id].episode_id for o in offers}) if offers else {}
        )
        return [(o.volunteer_id, self._question_message(by_id[o.question_id], o, dialogues)) for o in offers]

    def _question_message(
        self,
        question: QuestionRow,
        offer: OfferRow,
        dialogues: dict[int, tuple[str, list[dict[str, str]]]],
    ) -> dict[str, Any]:
        task, turns = dialogues[question.episode_id]
        return {
            "type": "question",
            "question_id": question.id,
            "episode_id": question.episode_id,
            "task": task,
            "dialogue": turns,
            "question": question.text,
            "briefing": question.briefing,
            "lease_until": offer.lease_until.isoformat(),
        }

    def _claim(
        self, question: QuestionRow, offer: OfferRow | None, answer: dict[str, Any] | None
    ) -> Callable[[Connection, StepResult], bool]:
        def claim(connection: Connection, result: StepResult) -> bool:
            return question_store.claim(
                connection, question.id, result.model_dump(), offer_id=offer.id if offer else None, answer=answer
            )

        return claim

    def asked(self, session: Session, pending: PendingQuestion) -> None:
        """A question was just stored, by this thread: offer it at once to a free volunteer connected here, unless older
        questions wait for one; else the rounds of every process take it."""
        with self._picking:
            backlog = self._backlog
        question = None if backlog else question_store.read_question(session, pending.question_id)
        offers = self._offer(session, [question], asked=True)[0] if question is not None else []
        if offers:
            assert question is not None
            self._push_soon(self._messages(session, offers, [question]))
            deadline = min([offers[0].lease_until] + ([question.model_after] if question.model_after else []))
            if time.monotonic() + (deadline - utcnow()).total_seconds() < self._next_round and self._loop is not None:
                self._loop.call_soon_threadsafe(self.poke)  # the routing loop must wake for this lease or timeout
        self.announce(pending.episode_id, asked=not offers)

    def announce(self, episode_id: int, *, asked: bool) -> None:
        """A turn or a question was stored: wake the episode's followers, and for a question the desks (any thread)."""
        self.notifier.publish(f"episode:{episode_id}", *(["questions"] if asked else []))

    def _answered(self, question: QuestionRow, *topics: str) -> None:
        """Wake whoever waits for the answer or follows the episode (and ``topics``), in every process."""
        self.notifier.publish(f"question:{question.id}", f"episode:{question.episode_id}", *topics)

    def _push_soon(self, pushes: list[Push]) -> None:
        """Have the event loop push these (from a worker thread, without waiting for it)."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._start_push, pushes)

    def _start_push(self, pushes: list[Push]) -> None:
        task = asyncio.create_task(self._push(pushes))
        self._sending.add(task)  # a reference until it is done: the loop keeps only weak ones
        task.add_done_callback(self._sending.discard)

    # -- volunteers ---------------------------------------------------------------------------

    async def connect(
        self, volunteer_id: int, anonymous_id: str, link: VolunteerLink, welcome: dict[str, Any]
    ) -> Connected:
        """Register a volunteer's socket and send ``welcome`` on it; they get back the question they held, if still theirs.

        The volunteer is among those questions may go to from the moment ``welcome`` is sent.
        """
        connection_id = await self.in_session(question_store.open_connection, volunteer_id)
        connected = Connected(volunteer_id, anonymous_id, connection_id, link)
        with self._picking:
            previous = self._links.get(volunteer_id)
            self._links[volunteer_id] = connected
        await link.send(welcome)  # first on the socket: anything pushed to the new link waits for it
        if previous is not None:  # the same session opened again (another tab): the older page is told
            await _send_or_log(previous, {"type": "replaced"})
        held = await self.in_session(self._held_again, volunteer_id)
        if held is not None:
            await self._push([(volunteer_id, held)])
        self.poke()
        return connected

    def _held_again(self, session: Session, volunteer_id: int) -> dict[str, Any] | None:
        offer = question_store.held_offer(session, volunteer_id)
        if offer is None or offer.expires_at(self.grace) <= utcnow():
            return None
        question = question_store.read_question(session, offer.question_id)
        if question is None or question.status != "pending":
            return None
        question_store.came_back(session, offer.id)
        with self._picking:
            self._busy[volunteer_id] = next(self._changes)
        return self._messages(session, [offer], [question])[0][1]

    async def disconnect(self, connected: Connected) -> None:
        with self._picking:
            current = self._links.get(connected.volunteer_id) is connected
            if current:
                del self._links[connected.volunteer_id]
                self._busy.pop(connected.volunteer_id, None)
        if current:
            await self.in_session(question_store.close_connection, connected.connection_id, connected.volunteer_id)
        else:  # replaced by a newer connection of the same session, which holds the lease now
            await self.in_session(question_store.close_connection_only, connected.connection_id)
        self.poke()

    async def answer(self, connected: Connected, question_id: int, text: str) -> dict[str, Any]:
        """Take a volunteer's answer: delivered if they hold the question's lease, else stored as late."""
        text = text.strip()
        if not text:
            return {"type": "error", "detail": "the answer is empty"}
        if len(text) > MAX_ANSWER:
            return {"type": "error", "detail": f"the answer is over {MAX_ANSWER} characters; nothing was stored"}
        outcome = await self.in_session(self._take_answer, connected, question_id, text)
        with self._picking:
            backlog = self._backlog
        if backlog or outcome.get("late"):  # a question may wait for the volunteer now free
            self.poke()
        return outcome

    def _take_answer(self, session: Session, connected: Connected, question_id: int, text: str) -> dict[str, Any]:
        offered = question_store.was_offered(session, connected.volunteer_id, question_id)
        if offered is None:
            return {"type": "error", "detail": f"question {question_id} was not offered to you"}
        seconds = (utcnow() - offered.offered_at).total_seconds()
        question = question_store.read_question(session, question_id)
        held = offered if offered.ended is None else None
        delivered = None
        if question is not None and question.status == "pending" and held is not None:
            answer = {"volunteer_id": connected.volunteer_id, "text": text, "seconds_to_answer": seconds}
            reply = Reply("volunteer", text, connected.anonymous_id)
            delivered = self.episodes.answer(session, question, reply, self._claim(question, held, answer))
        if delivered is None:
            question_store.add_late_answer(
                session, question_id=question_id, volunteer_id=connected.volunteer_id, text=text, seconds=seconds
            )
        else:
            assert question is not None
            self._free([connected.volunteer_id])
            self._answered(question)
        answered = question_store.answered_count(session, connected.volunteer_id)
        return {"type": "answered", "question_id": question_id, "late": delivered is None, "answered": answered}

    async def skip(self, connected: Connected, question_id: int) -> dict[str, Any]:
        def skip(session: Session) -> bool:
            held = question_store.held_offer(session, connected.volunteer_id, question_id)
            if held is None or not question_store.end_offer(session, held.id, "skipped"):
                return False
            self._free([connected.volunteer_id])
            return True

        skipped = await self.in_session(skip)
        self.poke()
        return {"type": "skipped", "question_id": question_id, "skipped": skipped}

    # -- evaluators ---------------------------------------------------------------------------

    async def wait_for_answer(self, question_id: int, wait: float) -> tuple[QuestionRow, dict[str, Any] | None]:
        """The question and, if it is answered within ``wait`` seconds, its step result."""
        async with self.notifier.subscribe(f"question:{question_id}") as queue:
            deadline = asyncio.get_running_loop().time() + wait
            while True:
                question = await self.in_session(question_store.read_question, question_id)
                if question is None:
                    raise QuestionNotFoundError(question_id)
                if question.status == "answered":
                    return question, question.result
                left = deadline - asyncio.get_running_loop().time()
                if left <= 0 or not await next_wake(queue, left):
                    return question, None


async def _send_or_log(connected: Connected, message: dict[str, Any]) -> None:
    try:
        await connected.link.send(message)
    except (WebSocketDisconnect, RuntimeError, OSError):  # the socket is closing; its disconnect will follow
        log.info("question desk: could not reach volunteer %s", connected.anonymous_id)
