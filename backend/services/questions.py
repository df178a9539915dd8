"""The question desk: pending questions offered to connected volunteers, one at a time, and their answers delivered once.

Routing state lives in the database (``question_store``); this process holds only the sockets
of the volunteers connected to it. A round of the desk answers what the human model must
answer (``volunteer_then_model`` past its timeout), ends lapsed leases, and offers every
question nobody holds to a free volunteer: first to those it was never offered to, then to
whoever had it least often and longest ago. It runs when something changes (a question, an
answer, a skip, a connection) and at the next deadline, once the steps being taken here have
landed (a moment at most: questions asked at once go out in one round, here and in the other
processes); nothing is polled by the browser.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from functools import partial
from typing import Any, Protocol

import anyio
from anyio import to_thread
from pydantic import BaseModel
from sqlalchemy import Connection, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker
from starlette.websockets import WebSocketDisconnect

from askloop.backend.models import Episode, utcnow
from askloop.backend.schemas import StepResult
from askloop.backend.services.batches import Batches
from askloop.backend.services.episodes import (
    ENDINGS,
    Answered,
    Claim,
    EpisodeFinishedError,
    EpisodeService,
    QuestionPendingError,
    Reply,
)
from askloop.backend.services.notifier import RECONNECTED, LocalNotifier, next_wake
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import open_world as open_store
from askloop.backend.store import questions as question_store
from askloop.backend.store import volunteers as volunteer_store
from askloop.backend.store.questions import EpisodeBrief, OfferRow, QuestionRow

log = logging.getLogger("askloop")

MAX_ANSWER = 2000
LONGEST_NAP_S = 30.0
ELSEWHERE_FIRST = timedelta(seconds=0.5)
"""Across processes: how long a question that every free volunteer here has had before waits for one connected to
another process who may not have, before it goes back to one of these."""
HELD_LEASE = timedelta(days=1)
"""An open episode's holder keeps each of its items while connected: carrying out a step takes its time."""


class QuestionNotFoundError(LookupError):
    def __init__(self, question_id: int) -> None:
        super().__init__(f"question {question_id} does not exist")


class VolunteerLink(Protocol):
    """A volunteer's open socket in this process."""

    async def send(self, message: dict[str, Any]) -> None: ...


class Who(Protocol):
    """A volunteer, connected or not."""

    @property
    def volunteer_id(self) -> int: ...

    @property
    def anonymous_id(self) -> str: ...


@dataclass(frozen=True)
class VolunteerRef:
    """A volunteer known by their session, without a socket (an upload over HTTP)."""

    volunteer_id: int
    anonymous_id: str


@dataclass(frozen=True)
class Photo:
    """A photo sent with what a volunteer sees, already checked (``photos.check_photo``)."""

    media_type: str
    data: bytes


ScopedView = Callable[[EpisodeBrief, OfferRow], str | None]
"""The URL of the view a question's holder may open while they hold it (the arm's 3D view), if it has one."""


@dataclass(frozen=True)
class Connected:
    volunteer_id: int
    anonymous_id: str
    connection_id: int
    link: VolunteerLink


Push = tuple[int, dict[str, Any]]
"""A message for the volunteer with this id, sent if they are connected here."""


@dataclass(frozen=True)
class _Answer:
    """A volunteer's answer as it came (or, in the open world, what they see, or their ending of the episode)."""

    who: Who
    question_id: int
    text: str
    photo: Photo | None = None
    ending: bool | None = None
    came_at: datetime = field(default_factory=utcnow)

    @property
    def key(self) -> tuple[int, int]:
        return self.who.volunteer_id, self.question_id

    def reply(self) -> Reply:
        return Reply("volunteer", self.text, self.who.anonymous_id, photo=self.photo is not None, ending=self.ending)

    def row(self, offered: question_store.Answering) -> dict[str, Any]:
        """Its ``answers`` row, but for whether it is late."""
        seconds = (self.came_at - offered.offer.offered_at).total_seconds()
        return {
            "question_id": self.question_id,
            "volunteer_id": self.who.volunteer_id,
            "text": self.text,
            "seconds_to_answer": seconds,
        }


@dataclass(frozen=True)
class _Delivering:
    """An answer on its way to its question, under the lease its volunteer holds."""

    offered: question_store.Answering
    answer: _Answer


def _refusal(answer: _Answer, offered: question_store.Answering | None) -> dict[str, Any] | None:
    """Why an answer is refused outright, if it is: nothing of it is stored."""
    if offered is None:
        return {"type": "error", "detail": f"question {answer.question_id} was not offered to you"}
    if answer.photo is not None and offered.question.kind == "question":
        return {"type": "error", "detail": "a photo goes with what you see after a step, not with an answer"}
    return None


class QuestionDesk:
    def __init__(
        self,
        sessions: sessionmaker[Session],
        episodes: EpisodeService,
        notifier: LocalNotifier,
        *,
        lease_s: float = 60.0,
        reconnect_s: float = 10.0,
        settle_s: float = 0.02,
        shared: bool = False,
        scoped_view: ScopedView | None = None,
    ) -> None:
        """``settle_s``: how long a round waits, at most, for the steps being taken here to land (a burst of questions
        is offered in one round, which does not compete with the steps for the processor). ``shared``: other server
        processes may use the same database (PostgreSQL with its notifier)."""
        self.scoped_view = scoped_view
        self.sessions = sessions
        self.episodes = episodes
        self.notifier = notifier
        self.lease = timedelta(seconds=lease_s)
        self.grace = timedelta(seconds=reconnect_s)
        self.settle_s = settle_s
        self.shared = shared
        self._links: dict[int, Connected] = {}
        self._wake = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._waiting: dict[int, int] = {}
        """How many evaluators wait here for each question."""
        self._handed: dict[int, QuestionRow] = {}
        """Questions answered in this process while evaluators wait for them here, as committed: they need no query.
        Kept only while they wait (the stored answer may change after: a volunteer's data erased)."""
        self._handing = threading.Lock()
        self._steps = 0
        """Steps being taken in this process now."""
        self._settled = asyncio.Event()
        self._tell_others = False
        """Since the other processes' desks were last told: a question was stored here, or an offer ended (their
        volunteers may be free for it)."""
        self._unplaced = False
        """The last round left a question that no volunteer here was free for."""
        self._out_of_reach = False
        """The notifier was out of the other processes' reach: they may have taken this one's volunteers for gone."""
        self._presence = asyncio.Lock()
        """Held while a volunteer's leaving is recorded, and while those connected here are recorded as present again:
        one who leaves meanwhile is not brought back."""
        self._reads = Batches(self._read_questions, "question-desk-reads")
        """The questions that evaluators waiting here want read: the answers of a burst, told by another process,
        take one query and one worker thread, not one each."""
        self._answers: Batches[_Answer, dict[str, Any]] = Batches(
            partial(self.in_session, self._store_answers), "question-desk-answers"
        )
        """The volunteers' answers: those that come together are stored in one transaction."""

    # -- life ---------------------------------------------------------------------------------

    async def start(self) -> None:
        """Begin routing. Leases held before a restart run out after the grace period unless their holder comes back."""
        self._wake, self._settled, self._presence = asyncio.Event(), asyncio.Event(), asyncio.Lock()
        await self.in_session(self._leave_gone)
        self._task = asyncio.create_task(self._run(), name="question-desk")

    def _leave_gone(self, session: Session) -> None:
        """Whoever is not connected to a live process (this one, starting, has nobody yet) has left: their leases and
        holds lapse after the grace time unless they come back."""
        if self.shared:
            volunteer_store.close_dead_servers_connections(session)
        else:
            volunteer_store.close_all_connections(session)
        volunteer_store.leave_unconnected(session)
        open_store.leave_unconnected_holds(session)

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        self._task = None
        await self._reads.close()
        await self._answers.close()

    def poke(self) -> None:
        """Ask for a routing round soon (from the event loop's thread)."""
        self._wake.set()

    async def _run(self) -> None:
        async with self.notifier.subscribe("questions", RECONNECTED) as queue:
            forward = asyncio.create_task(self._forward(queue))
            try:
                while True:
                    try:
                        await self._settle()
                        self._notify_others()  # what was asked here reaches the other desks in one round, too
                        self._wake.clear()  # after the settling: what it waited for is in this round
                        nap = await self._round()
                        self._notify_others()
                    except Exception:
                        log.exception("question desk: a routing round failed")
                        nap = 1.0
                    try:  # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow the cancellation that stops us
                        async with asyncio.timeout(nap):
                            await self._wake.wait()
                    except TimeoutError:
                        pass
            finally:
                forward.cancel()

    def _notify_others(self) -> None:
        if self._tell_others:
            self._tell_others = False  # before telling: what happens meanwhile is told next time
            self.notifier.publish_elsewhere("questions")

    @contextmanager
    def taking_step(self) -> Iterator[None]:
        """Around a step being taken (on the event loop's thread): the next round waits for it a moment."""
        self._steps += 1
        try:
            yield
        finally:
            self._steps -= 1
            if not self._steps:
                self._settled.set()

    async def _settle(self) -> None:
        if self._steps:
            self._settled.clear()
            try:
                async with asyncio.timeout(self.settle_s):
                    await self._settled.wait()
            except TimeoutError:
                pass

    async def _forward(self, queue: asyncio.Queue[str]) -> None:
        while True:
            if await queue.get() == RECONNECTED:
                self._out_of_reach = True
            self._wake.set()

    async def in_session(self, work: Callable[..., Any], *args: Any, reading: bool = False) -> Any:
        """``work(session, *args)`` in a worker thread. ``reading``: its statements each on their own, outside a
        transaction (on PostgreSQL no BEGIN and ROLLBACK round trips around them)."""

        def run() -> Any:
            with self.sessions() as session:
                if reading:
                    session.connection(execution_options={"isolation_level": "AUTOCOMMIT"})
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
        if self._out_of_reach:
            async with self._presence:
                await self.in_session(self._still_here, list(self._links.values()))
            self._out_of_reach = False  # not before: if that failed, the next round tries again
        pushes, nap, self._unplaced = await self.in_session(self._route, list(self._links))
        await self._push(pushes)
        return nap

    def _route(self, session: Session, connected: list[int]) -> tuple[list[Push], float, bool]:
        """A round in a few queries, however many questions wait: the human model answers those past their time,
        lapsed leases and holds end, and every question nobody holds is offered in one transaction. Returns the
        messages for volunteers, the seconds until the next deadline, and whether a question is left unoffered."""
        now = utcnow()
        pushes: list[Push] = []
        pending = question_store.pending_questions(session)
        due = {q.id for q in pending if q.model_after is not None and q.model_after <= now}
        if due:
            holders = {o.question_id: o.volunteer_id for o in question_store.open_offers(session)}
            pushes += self._answer_by_model(session, [q for q in pending if q.id in due], holders)
        offers = []  # read after the questions: one answered meanwhile has none, and ``add_offers`` leaves it out
        for held in question_store.open_offers(session):
            if held.expires_at(self.grace) > now:
                offers.append(held)
            else:
                how = "expired" if held.left_at is None else "disconnected"
                if question_store.end_offer(session, held.id, how):
                    pushes.append((held.volunteer_id, {"type": "withdrawn", "question_id": held.question_id}))
                    self._tell_others = True
        holds = open_store.open_holds(session)
        if any(h.left_at is not None and h.left_at <= now - self.grace for h in holds):
            for episode_id, gone in open_store.end_lapsed_holds(session, now - self.grace):
                pushes.append(
                    (gone, {"type": "released", "episode_id": episode_store.public_id_of(session, episode_id)})
                )
            holds = open_store.open_holds(session)
        held_questions = {o.question_id for o in offers}
        waiting = [q for q in pending if q.id not in due and q.id not in held_questions]
        holders = {h.episode_id: h.volunteer_id for h in holds}
        placed, deferred = self._place(session, waiting, connected, offers, holders, now)
        pushes += [(offer.volunteer_id, message) for offer, message in placed]
        deadlines = [o.expires_at(self.grace) for o in offers + [offer for offer, _ in placed]] + deferred
        deadlines += [q.model_after for q in pending if q.model_after is not None and q.id not in due]
        deadlines += [h.left_at + self.grace for h in holds if h.left_at is not None]
        nap = min([(d - utcnow()).total_seconds() for d in deadlines] + [LONGEST_NAP_S])
        return pushes, max(nap, 0.01), len(placed) < len(waiting)

    @staticmethod
    def _still_here(session: Session, connected: list[Connected]) -> None:
        """The volunteers connected here are, whatever another process recorded while this one was out of its sight
        (``close_dead_servers_connections``): their connections, leases and holds are theirs again."""
        volunteer_store.reopen_connections(session, {c.connection_id: c.volunteer_id for c in connected})
        for volunteer_id in {c.volunteer_id for c in connected}:
            open_store.return_to_holds(session, volunteer_id)

    def _answer_by_model(self, session: Session, questions: list[QuestionRow], holders: dict[int, int]) -> list[Push]:
        """The human model answers in the volunteers' place; whoever held a question (``holders``: question id to
        volunteer id) is told it is gone. A failure is logged and the next round tries again: the other questions'
        routing goes on."""
        pushes: list[Push] = []
        outcomes = self.episodes.answer(session, [(q, Reply("model")) for q in questions], self._claim({}))
        for question, delivered in zip(questions, outcomes, strict=True):
            if isinstance(delivered, Exception):
                log.error(
                    "question desk: the human model could not answer question %s", question.id, exc_info=delivered
                )
            elif delivered is not None:
                self._answered(question, delivered)
                if (holder := holders.get(question.id)) is not None:
                    pushes.append((holder, {"type": "withdrawn", "question_id": question.id}))
        return pushes

    def _place(
        self,
        session: Session,
        questions: list[QuestionRow],
        connected: list[int],
        offers: list[OfferRow],
        holders: dict[int, int],
        now: datetime,
    ) -> tuple[list[tuple[OfferRow, dict[str, Any]]], list[datetime]]:
        """Offer these questions (nobody holds them) to free volunteers among ``connected``, given the open ``offers``
        and the open world's ``holders`` (episode id to volunteer id): an open episode's question only to its holder,
        for as long as they hold it; any other first to those it was never offered to, then to whoever had it least
        often and longest ago (across processes, after the others' volunteers had a moment to take it). Returns the
        offers made with their messages, and when the questions held back for other processes may go here."""
        if not questions or not connected:
            return [], []
        offered = {o.volunteer_id for o in offers}
        busy = offered | set(holders.values())
        connected = volunteer_store.not_paused(session, connected)
        free = [v for v in connected if v not in busy]
        loose = [q.id for q in questions if q.offered_before and not (q.sticky and q.episode_id in holders)]
        before = question_store.previous_offers(session, loose, free)
        plan: list[tuple[QuestionRow, int, timedelta]] = []
        deferred: list[datetime] = []
        for question in questions:
            holder = holders.get(question.episode_id) if question.sticky else None
            if holder is not None:
                if holder in connected and holder not in offered:
                    offered.add(holder)
                    plan.append((question, holder, HELD_LEASE))
                continue
            if free:  # else a later question may still be an open episode's, for its holder
                if question.offered_before:
                    chosen = min(free, key=lambda v: _rank(before.get((question.id, v))))
                    _, ended = before.get((question.id, chosen), (0, None))
                    if self.shared and ended is not None and ended + ELSEWHERE_FIRST > now:
                        deferred.append(ended + ELSEWHERE_FIRST)  # everyone free here had it: maybe not elsewhere
                        continue
                else:  # nobody had it: anyone free will do
                    chosen = free[0]
                free.remove(chosen)
                plan.append((question, chosen, self.lease))
        # read before the offers' commit, in the same transaction (on PostgreSQL, two round trips fewer)
        briefs = question_store.episode_briefs(session, {question.episode_id for question, _, _ in plan})
        made = self._add_offers(session, plan)
        messages = [
            (offer, self._question_message(question, offer, briefs[question.episode_id])) for question, offer in made
        ]
        return messages, deferred

    @staticmethod
    def _add_offers(
        session: Session, plan: list[tuple[QuestionRow, int, timedelta]]
    ) -> list[tuple[QuestionRow, OfferRow]]:
        """Commit the planned offers together; if another process offered one of the questions (or gave one of the
        volunteers a question) first, those that still can be are made one by one."""
        if not plan:
            return []
        questions = {question.id: question for question, _, _ in plan}
        try:
            made = question_store.add_offers(session, [(q.id, volunteer_id, lease) for q, volunteer_id, lease in plan])
        except IntegrityError:
            session.rollback()
            made = []
            for question, volunteer_id, lease in plan:
                try:
                    made += question_store.add_offers(session, [(question.id, volunteer_id, lease)])
                except IntegrityError:
                    session.rollback()
        return [(questions[offer.question_id], offer) for offer in made]

    def _question_message(self, question: QuestionRow, offer: OfferRow, brief: EpisodeBrief) -> dict[str, Any]:
        return {
            "type": "question",
            "question_id": question.id,
            "episode_id": brief.public_id,
            "task": brief.task,
            "dialogue": brief.dialogue,
            "question": question.text,
            "briefing": question.briefing,
            "lease_until": offer.lease_until.isoformat(),
            "kind": question.kind,
            "open_world": question.sticky,
            "view": self.scoped_view(brief, offer) if self.scoped_view else None,
        }

    @staticmethod
    def _claim(volunteers: dict[int, _Delivering]) -> Claim:
        """The claim of answered questions: the volunteers' answers (by question id), or the human model's for the
        others. In the open world whoever answers holds the episode, and their photo is stored with the turn."""

        def claim(connection: Connection, answered: Sequence[Answered]) -> list[bool]:
            claims = []
            for question, result in answered:
                if (delivering := volunteers.get(question.id)) is not None:
                    offer_id, row = delivering.offered.offer.id, delivering.answer.row(delivering.offered)
                    claims.append(question_store.AnswerClaim(question.id, result.model_dump(), offer_id, row))
                else:
                    claims.append(question_store.AnswerClaim(question.id, result.model_dump()))
            claimed = question_store.claim(connection, claims)
            for (question, _), taken in zip(answered, claimed, strict=True):
                if taken and question.sticky and (delivering := volunteers.get(question.id)) is not None:
                    volunteer_id = delivering.answer.who.volunteer_id
                    open_store.take_hold(connection, question.episode_id, volunteer_id)
                    if (photo := delivering.answer.photo) is not None:
                        open_store.add_photo(
                            connection,
                            episode_id=question.episode_id,
                            index=question.index,
                            volunteer_id=volunteer_id,
                            media_type=photo.media_type,
                            data=photo.data,
                        )
            return claimed

        return claim

    def announce(self, episode_id: int, *, asked: bool) -> None:
        """A turn or a question was stored (any thread): wake the episode's followers; a question is told to the other
        processes' desks once the steps being taken here have landed (this desk is poked by the caller)."""
        self.notifier.publish(f"episode:{episode_id}")
        if asked:
            self._tell_others = True

    def _answered(self, question: QuestionRow, delivered: BaseModel) -> None:
        """The question's answer is committed (as ``delivered``): evaluators waiting here have it at once, everyone
        else is woken to read it."""
        with self._handing:
            if question.id in self._waiting:
                self._handed[question.id] = replace(question, status="answered", result=delivered.model_dump())
        self.notifier.publish(f"question:{question.id}", f"episode:{question.episode_id}")

    # -- volunteers ---------------------------------------------------------------------------

    async def connect(
        self,
        volunteer_id: int,
        anonymous_id: str,
        link: VolunteerLink,
        welcome: dict[str, Any],
        showing: int | None = None,
    ) -> Connected:
        """Register a volunteer's socket and send ``welcome`` on it; they get back the question they held, if still theirs,
        and the question their page is ``showing`` from before is withdrawn if it is not.

        The volunteer is among those questions may go to from the moment ``welcome`` is sent.
        """
        connection_id = await self.in_session(volunteer_store.open_connection, volunteer_id, self.notifier.server_key)
        if self.shared:  # someone coming back from a process that died: those who do not, have left
            await self.in_session(self._leave_gone)
        connected = Connected(volunteer_id, anonymous_id, connection_id, link)
        previous = self._links.get(volunteer_id)
        self._links[volunteer_id] = connected
        try:
            await link.send(welcome)  # first on the socket: anything pushed to the new link waits for it
            if previous is not None:  # the same session opened again (another tab): the older page is told
                await _send_or_log(previous, {"type": "replaced"})
            held = await self.in_session(self._held_again, volunteer_id)
            if held is not None:
                await self._push([(volunteer_id, held)])
            if showing is not None and (held is None or held["question_id"] != showing):
                await self._push([(volunteer_id, {"type": "withdrawn", "question_id": showing})])
            if (holding := await self.in_session(self._holding_again, volunteer_id)) is not None:
                await self._push([(volunteer_id, holding)])
        except Exception:  # the socket closed before its welcome: nothing may be offered to it
            await self.disconnect(connected)
            raise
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
        briefs = question_store.episode_briefs(session, {question.episode_id})
        return self._question_message(question, offer, briefs[question.episode_id])

    async def disconnect(self, connected: Connected) -> None:
        async with self._presence:
            if self._links.get(connected.volunteer_id) is connected:
                del self._links[connected.volunteer_id]
                await self.in_session(self._left, connected)
            else:  # replaced by a newer connection of the same session, which holds the lease now
                await self.in_session(volunteer_store.close_connection_only, connected.connection_id)
        self.poke()

    @staticmethod
    def _left(session: Session, connected: Connected) -> None:
        """One call (a closing socket's task may be cancelled at its next await): the leases' and holds' grace starts."""
        volunteer_store.close_connection(session, connected.connection_id, connected.volunteer_id)
        open_store.leave_holds(session, connected.volunteer_id)

    async def answer(self, connected: Who, question_id: int, text: str, photo: Photo | None = None) -> dict[str, Any]:
        """Take a volunteer's answer (or, in the open world, what they see, with a ``photo``): delivered if they hold the
        question's lease, else stored as late (without the photo). Answers that come together are stored together."""
        text = text.strip()
        if not text:
            return {"type": "error", "detail": "the answer is empty"}
        if len(text) > MAX_ANSWER:
            return {"type": "error", "detail": f"the answer is over {MAX_ANSWER} characters; nothing was stored"}
        outcome = await self._answers(_Answer(connected, question_id, text, photo))
        if self._unplaced:  # the volunteer is free for a question that waits
            self.poke()
        return outcome

    def _store_answers(self, session: Session, answers: list[_Answer]) -> list[dict[str, Any] | Exception]:
        """Each answer's message for its volunteer once stored (or the error that stopped it): those delivered in one
        transaction, the late ones in another."""
        found = question_store.answering(session, [answer.key for answer in answers])
        offered = [found.get(answer.key) for answer in answers]
        refusals = [_refusal(answer, offer) for answer, offer in zip(answers, offered, strict=True)]
        held = [(i, offer) for i, offer in enumerate(offered) if refusals[i] is None and offer and offer.held]
        delivering: dict[int, _Delivering] = {}
        for i, offer in held:
            delivering.setdefault(offer.question.id, _Delivering(offer, answers[i]))
        replies = [(offer.question, answers[i].reply()) for i, offer in held]
        delivered = self.episodes.answer(session, replies, self._claim(delivering)) if held else []
        outcomes: dict[int, BaseModel | Exception | None] = {}
        for (i, offer), outcome in zip(held, delivered, strict=True):
            if isinstance(outcome, Exception):  # nothing of it was stored: what they typed is kept, as late
                log.error("question desk: an answer to question %s failed", offer.question.id, exc_info=outcome)
            elif outcome is not None:
                self._answered(offer.question, outcome)
            outcomes[i] = outcome
        late = [
            i for i, refusal in enumerate(refusals) if refusal is None and not isinstance(outcomes.get(i), BaseModel)
        ]
        try:
            question_store.add_late_answers(session, [answers[i].row(found[answers[i].key]) for i in late])
        except Exception as error:
            failed: Exception | None = error
        else:
            failed = None
        taken: list[dict[str, Any] | Exception] = []
        for i, answer in enumerate(answers):
            result = outcomes.get(i)
            if (refusal := refusals[i]) is not None:
                taken.append(refusal)
            elif failed is not None and i in late:
                taken.append(failed)
            elif isinstance(result, Exception):  # the lease is still theirs: they may send it again
                taken.append(
                    {"type": "error", "detail": "your answer could not be delivered (it is kept): send it again"}
                )
            else:
                taken.append(self._answered_message(session, answer, found[answer.key], result))
        return taken

    @staticmethod
    def _answered_message(
        session: Session, answer: _Answer, offered: question_store.Answering, delivered: BaseModel | None
    ) -> dict[str, Any]:
        message = {
            "type": "answered",
            "question_id": answer.question_id,
            "late": delivered is None,
            "answered": offered.answered + (delivered is not None),
        }
        if isinstance(delivered, StepResult) and delivered.done and offered.question.sticky:
            try:  # the answer is stored: a failure here is logged, and the hold lapses with its holder's leaving
                open_store.end_hold(session, offered.question.episode_id, "finished")
                message["episode_over"] = episode_store.public_id_of(session, offered.question.episode_id)
            except Exception:
                session.rollback()
                log.exception("question desk: the hold of episode %s did not end", offered.question.episode_id)
        return message

    async def skip(self, connected: Connected, question_id: int) -> dict[str, Any]:
        def skip(session: Session) -> bool:
            held = question_store.held_offer(session, connected.volunteer_id, question_id)
            return held is not None and question_store.end_offer(session, held.id, "skipped")

        skipped = await self.in_session(skip)
        self._tell_others = self._tell_others or skipped
        self.poke()
        return {"type": "skipped", "question_id": question_id, "skipped": skipped}

    # -- the open world: the holder of an episode ends it ----------------------------------------

    async def end_episode(self, connected: Who, episode_id: str, done: bool) -> dict[str, Any]:
        """The holder ends their open episode, saying whether the task was done (outcome ``won`` or ``lost``).

        A step waiting for them gets the ending as its observation; otherwise the episode just finishes."""
        outcome = await self.in_session(self._end_episode, connected, episode_id, done)
        self.poke()
        return outcome

    def _end_episode(self, session: Session, connected: Who, public_id: str, done: bool) -> dict[str, Any]:
        ref = episode_store.episode_ref(session, public_id)
        if ref is None or not self._may_end(session, connected.volunteer_id, ref.id):
            return {"type": "error", "detail": f"you do not hold episode {public_id}"}
        episode_id = ref.id
        try:
            self.episodes.finish(session, episode_id, "won" if done else "lost")
        except EpisodeFinishedError:
            pass  # ended meanwhile (its last turn): the hold ends below
        except QuestionPendingError as pending:
            ending = _Answer(connected, pending.question_id, ENDINGS[done], ending=done)
            offered = question_store.answering(session, [ending.key]).get(ending.key)
            if offered is None or offered.offer.ended is not None:
                return {"type": "error", "detail": "the agent's step is not yours to end: wait for it to reach you"}
            answering = {offered.question.id: _Delivering(offered, ending)}
            (delivered,) = self.episodes.answer(session, [(offered.question, ending.reply())], self._claim(answering))
            if isinstance(delivered, Exception):
                raise delivered from None
            if delivered is not None:
                self._answered(offered.question, delivered)
        open_store.end_hold(session, episode_id, "finished")
        self.notifier.publish(f"episode:{episode_id}")
        outcome = session.scalar(select(Episode.outcome).where(Episode.id == episode_id))
        return {"type": "ended", "episode_id": public_id, "outcome": outcome}

    @staticmethod
    def _may_end(session: Session, volunteer_id: int, episode_id: int) -> bool:
        """Whether the volunteer holds the episode, or holds the step it waits for (taking it over from a holder who
        left)."""
        if open_store.held_episode(session, volunteer_id) == episode_id:
            return True
        waiting = question_store.pending_question_id(session, episode_id)
        return waiting is not None and question_store.held_offer(session, volunteer_id, waiting) is not None

    def end_hold(self, session: Session, episode_id: int) -> Push | None:
        """An episode just finished by its evaluator's step: if it is an open one, its hold ends; returns the message
        for its holder."""
        holder = open_store.end_hold(session, episode_id, "finished")
        if holder is None:
            return None
        public_id, outcome = session.execute(
            select(Episode.public_id, Episode.outcome).where(Episode.id == episode_id)
        ).one()
        return holder, {"type": "ended", "episode_id": public_id, "outcome": outcome}

    async def tell(self, pushes: list[Push]) -> None:
        """Send these messages to the volunteers connected here (those elsewhere are not told), and route again: the
        volunteers may be free."""
        await self._push(pushes)
        self.poke()

    def _holding_again(self, session: Session, volunteer_id: int) -> dict[str, Any] | None:
        """Back within the grace time, the holder of an open episode keeps it (and is told so)."""
        episode_id = open_store.held_episode(session, volunteer_id)
        if episode_id is None:
            return None
        open_store.return_to_holds(session, volunteer_id)
        public_id, task = session.execute(select(Episode.public_id, Episode.task).where(Episode.id == episode_id)).one()
        return {"type": "holding", "episode_id": public_id, "task": task or ""}

    # -- evaluators ---------------------------------------------------------------------------

    async def wait_for_answer(
        self, question_id: int, wait: float, *, just_asked: bool = False
    ) -> tuple[QuestionRow, dict[str, Any] | None]:
        """The question and, if it is answered within ``wait`` seconds, its step result.

        ``just_asked``: the caller committed it a moment ago, so it is read only once something happens to it (its
        answer cannot have come before this subscribes: it is offered after the caller's next step on the loop)."""
        with self._handing:
            self._waiting[question_id] = self._waiting.get(question_id, 0) + 1
        try:
            async with self.notifier.subscribe(f"question:{question_id}") as queue:
                deadline = asyncio.get_running_loop().time() + wait
                if just_asked:
                    await next_wake(queue, wait)
                while True:
                    with self._handing:
                        question = self._handed.get(question_id)
                    if question is None:
                        question = await self._reads(question_id)
                    if question is None:
                        raise QuestionNotFoundError(question_id)
                    if question.status == "answered":
                        return question, question.result
                    left = deadline - asyncio.get_running_loop().time()
                    if left <= 0 or not await next_wake(queue, left):
                        return question, None
        finally:
            with self._handing:
                if self._waiting[question_id] > 1:
                    self._waiting[question_id] -= 1
                else:
                    del self._waiting[question_id]
                    self._handed.pop(question_id, None)

    async def _read_questions(self, question_ids: list[int]) -> list[QuestionRow | None]:
        stored = await self.in_session(question_store.read_questions, question_ids, reading=True)
        return [stored.get(question_id) for question_id in question_ids]


NEVER = datetime.min.replace(tzinfo=UTC)


def _rank(previous: tuple[int, datetime | None] | None) -> tuple[int, datetime]:
    """How a volunteer ranks for a question offered to them before (``previous_offers``): fewest times, then longest
    ago, first."""
    count, last = previous or (0, None)
    return count, last or NEVER


async def _send_or_log(connected: Connected, message: dict[str, Any]) -> None:
    try:
        await connected.link.send(message)
    # The socket is closing (an in-process one raises anyio's error): its disconnect will follow.
    except (WebSocketDisconnect, RuntimeError, OSError, anyio.ClosedResourceError, anyio.BrokenResourceError):
        log.info("question desk: could not reach volunteer %s", connected.anonymous_id)
