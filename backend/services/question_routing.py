"""Routing the questions: a round of the desk offers every pending question nobody holds to a free volunteer, ends
lapsed leases and holds, and has the human model answer those past their time; evaluators wait here for answers.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from datetime import datetime, timedelta
from typing import Any, Protocol

import anyio
from anyio import to_thread
from pydantic import BaseModel
from sqlalchemy.orm import Session, sessionmaker
from starlette.websockets import WebSocketDisconnect

from askloop.backend.models import utcnow
from askloop.backend.services.answer_types import Reply
from askloop.backend.services.batches import Batches
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.notifier import DESK, RECONNECTED, LocalNotifier, next_wake
from askloop.backend.services.question_placement import Placement
from askloop.backend.services.volunteer_answers import claim_for
from askloop.backend.services.volunteer_messages import (
    Finished,
    QuestionOffered,
    Released,
    ServerMessage,
    Withdrawn,
    WithdrawnReason,
)
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import invitations as invitation_store
from askloop.backend.store import offers as offer_store
from askloop.backend.store import open_world as open_store
from askloop.backend.store import questions as question_store
from askloop.backend.store import screening as screening_store
from askloop.backend.store import volunteers as volunteer_store
from askloop.backend.store.invitations import StudyStanding
from askloop.backend.store.offers import OfferRow
from askloop.backend.store.questions import EpisodeBrief, QuestionRow
from askloop.sim.errors import AskloopError

log = logging.getLogger("askloop")
LONGEST_NAP_S = 30.0

LOST_RACE_RETRY = timedelta(seconds=0.2)
"""How soon a round that lost questions to another desk, and left volunteers free, is tried again: what the other desk
could not offer after all (its transaction failed) is offered then."""


class QuestionNotFoundError(AskloopError, LookupError):
    status = 404

    def __init__(self, question_id: int) -> None:
        super().__init__(f"question {question_id} does not exist")


class VolunteerLink(Protocol):
    """A volunteer's open socket in this process."""

    async def send(self, message: dict[str, Any]) -> None: ...


ScopedView = Callable[[str, str, int], str | None]
"""The URL of the view a question's holder may open while they hold it (the arm's 3D view), if it has one: given the
episode's world, its public id, and the holder's offer id."""


@dataclass(frozen=True)
class Connected:
    volunteer_id: int
    anonymous_id: str
    connection_id: int
    link: VolunteerLink


Push = tuple[int, ServerMessage]
"""A message for the volunteer with this id, sent if they are connected here."""


class QuestionRouting:
    """The desk's routing: its life, its rounds, and the evaluators waiting for answers."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        episodes: EpisodeService,
        notifier: LocalNotifier,
        *,
        lease_s: float = 60.0,
        reconnect_s: float = 10.0,
        settle_s: float = 0.02,
        elsewhere_first_s: float = 0.5,
        shared: bool = False,
        scoped_view: ScopedView | None = None,
    ) -> None:
        """``settle_s``: how long a round waits, at most, for the steps being taken here to land (a burst of questions
        is offered in one round, which does not compete with the steps for the processor). ``shared``: other server
        processes may use the same database (PostgreSQL with its notifier). ``elsewhere_first_s``: with ``shared``,
        how long a question every free volunteer here had waits for another process's volunteers."""
        self.scoped_view = scoped_view
        self.sessions = sessions
        self.episodes = episodes
        self.notifier = notifier
        self.lease = timedelta(seconds=lease_s)
        self.grace = timedelta(seconds=reconnect_s)
        self.settle_s = settle_s
        self.elsewhere_first = timedelta(seconds=elsewhere_first_s)
        self.shared = shared
        self._links: dict[int, Connected] = {}
        self._opening: dict[int, set[int]] = {}
        """The connections being opened here, by id, each with the questions a round has offered on it so far: the one
        its volunteer is found holding is not sent twice."""
        self._told_finished: set[int] = set()
        """The volunteers connected here who were told their part in their study is over."""
        self._invited: dict[int, int | None] = {}
        """The volunteers connected here who joined with an invitation (whose study may restrict them), each with its
        quota, if any: their answer that reaches it starts a round."""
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
        self._asked = True
        """A question may have been asked (here, or told by another process) since the human model's deadlines were
        read: they are read again (with 10,000 questions waiting, reading them is most of a round)."""
        self._next_by_model: datetime | None = None
        self._next_round = utcnow()
        """When the desk's next round is due, at the latest (as its last round planned it)."""
        """When the human model is next to answer a question, as last read."""
        self._out_of_reach = False
        """The notifier was out of the other processes' reach: they may have taken this one's volunteers for gone."""
        self._presence = asyncio.Lock()
        """Held while a volunteer's leaving is recorded, and while those connected here are recorded as present again:
        one who leaves meanwhile is not brought back."""
        self._reads = Batches(self._read_questions, "question-desk-reads")
        """The questions that evaluators waiting here want read: the answers of a burst, told by another process,
        take one query and one worker thread, not one each."""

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
                        self._next_round = utcnow() + timedelta(seconds=nap)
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
            self._asked = True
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
                opening = self._opening.get(connected.connection_id)
                if opening is not None and isinstance(message, QuestionOffered):
                    opening.add(message.question_id)
                await send_or_log(connected, message)

    async def _round(self) -> float:
        """One round; returns the seconds until the next deadline."""
        if self._out_of_reach:
            async with self._presence:
                await self.in_session(self._still_here, list(self._links.values()))
            self._out_of_reach = False  # not before: if that failed, the next round tries again
        pushes, nap, self._unplaced = await self.in_session(self._route, list(self._links))
        await self._push(pushes)
        if pushes:  # questions offered or withdrawn: the study's live page reads them
            self.notifier.publish(DESK)
        return nap

    def _route(self, session: Session, connected: list[int]) -> tuple[list[Push], float, bool]:
        """A round in a few queries, whatever the backlog: the human model answers those past their time, lapsed
        leases and holds end, and free volunteers are offered the oldest questions nobody holds (as many as there
        are such volunteers: a round reads no question it does not offer). Returns the messages for volunteers, the
        seconds until the next deadline, and whether a question may be left unoffered."""
        now = utcnow()
        pushes: list[Push] = []
        due: list[QuestionRow] = []
        if self._asked or (self._next_by_model is not None and self._next_by_model <= now):
            self._asked = False  # before reading: one asked meanwhile is read next round
            if due := question_store.due_questions(session, now):
                holders = {o.question_id: o.volunteer_id for o in offer_store.open_offers(session)}
                pushes += self._answer_by_model(session, due, holders)
            self._next_by_model = question_store.next_due(session, now)
            here = set(connected)
            for withdrawn in offer_store.withdrawn_offers(session):  # a cancelled run's
                if withdrawn.volunteer_id in here and offer_store.end_offer(session, withdrawn.id, "withdrawn"):
                    pushes.append(
                        (withdrawn.volunteer_id, Withdrawn(question_id=withdrawn.question_id, reason="cancelled"))
                    )
        offers = []  # read after the answers: a question answered has no open offer
        for held in offer_store.open_offers(session):
            if held.expires_at(self.grace) > now:
                offers.append(held)
            else:
                how = "expired" if held.left_at is None else "disconnected"
                if offer_store.end_offer(session, held.id, how):
                    reason: WithdrawnReason = "time_up" if how == "expired" else "away"
                    pushes.append((held.volunteer_id, Withdrawn(question_id=held.question_id, reason=reason)))
                    self._tell_others = True
        holds = open_store.open_holds(session)
        if any(h.left_at is not None and h.left_at <= now - self.grace for h in holds):
            for episode_row_id, gone in open_store.end_lapsed_holds(session, now - self.grace):
                pushes.append((gone, Released(episode_id=episode_store.public_id_of(session, episode_row_id))))
            holds = open_store.open_holds(session)
        holders = {h.episode_id: h.volunteer_id for h in holds}
        invited = [v for v in connected if v in self._invited]
        studies = invitation_store.standings(session, invited) if invited else {}
        pushes += self._finished(session, studies)
        placing = Placement(
            session,
            connected,
            offers,
            holders,
            now,
            {q.id for q in due},
            self.lease,
            self.shared,
            self._question_message,
            self.elsewhere_first,
            studies,
        )
        placed = placing.place()
        pushes += [(offer.volunteer_id, message) for offer, message in placed]
        deadlines = [o.expires_at(self.grace) for o in offers + [offer for offer, _ in placed]] + placing.deferred
        deadlines += [self._next_by_model] if self._next_by_model is not None else []
        deadlines += [h.left_at + self.grace for h in holds if h.left_at is not None]
        if placing.lost and placing.free:  # another desk took what was left: what it gives up is offered soon
            deadlines.append(now + LOST_RACE_RETRY)
        nap = min([(d - utcnow()).total_seconds() for d in deadlines] + [LONGEST_NAP_S])
        return pushes, max(nap, 0.01), placing.unplaced

    def _next_questions(self, session: Session, volunteer_ids: list[int]) -> tuple[list[Push], bool]:
        """The next questions of these volunteers connected here, free since their answers were committed a moment ago,
        placed at once rather than in a round (a round reads more, and waits its turn). Returns their messages, and
        whether a round is needed now: one of them is left free (lost a race, or nothing is left for them), or an offer
        made lapses before the round planned next."""
        holders = {h.episode_id: h.volunteer_id for h in open_store.open_holds(session)}
        invited = [v for v in volunteer_ids if v in self._invited]
        studies = invitation_store.standings(session, invited) if invited else {}
        placing = Placement(
            session,
            volunteer_ids,
            [],
            holders,
            utcnow(),
            set(),
            self.lease,
            self.shared,
            self._question_message,
            self.elsewhere_first,
            studies,
        )
        placed = placing.place()
        deadlines = [offer.lease_until for offer, _ in placed] + placing.deferred
        round_needed = placing.lost or any(deadline < self._next_round for deadline in deadlines)
        return [(offer.volunteer_id, message) for offer, message in placed], round_needed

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
        outcomes = self.episodes.answer(session, [(q, Reply("model")) for q in questions], claim_for({}))
        for question, delivered in zip(questions, outcomes, strict=True):
            if isinstance(delivered, Exception):
                log.error(
                    "question desk: the human model could not answer question %s", question.id, exc_info=delivered
                )
                self._asked = True  # read again, and tried again, next round
            elif delivered is not None:
                self._answered(question, delivered)
                if (holder := holders.get(question.id)) is not None:
                    pushes.append((holder, Withdrawn(question_id=question.id, reason="model")))
        return pushes

    def _finished(self, session: Session, studies: dict[int, StudyStanding]) -> list[Push]:
        """A Finished message for each volunteer connected here whose part in their study is over, once a connection;
        none for those its practice round screened out (they were sent to its screened-out link, not its completion
        link). The screening question a volunteer told so holds (a gold one drawn with their last answer) is withdrawn:
        the page shows the end, not the question."""
        over = {v: study for v, study in studies.items() if study.over and v not in self._told_finished}
        self._told_finished |= set(over)
        if over:
            screening_store.withdraw_open_items(session, list(over))
        screened_out = screening_store.screened_out(session, list(over)) if over else set()
        return [
            (v, Finished(reason=study.over, completion_url=study.completion_url))
            for v, study in over.items()
            if v not in screened_out
        ]

    def _question_message(self, question: QuestionRow, offer: OfferRow, brief: EpisodeBrief) -> QuestionOffered:
        return QuestionOffered(
            question_id=question.id,
            episode_id=brief.public_id,
            task=brief.task,
            dialogue=brief.dialogue,
            first_observation=brief.observation,
            question=question.text,
            briefing=question.briefing,
            lease_until=offer.lease_until.isoformat(),
            lease_s=(offer.lease_until - utcnow()).total_seconds(),
            kind=question.kind,
            open_world=question.sticky,
            view=self.scoped_view(brief.env, brief.public_id, offer.id) if self.scoped_view else None,
        )

    def announce(self, episode_row_ids: Sequence[int], *, asked: bool) -> None:
        """Turns or questions were stored (any thread): wake the episodes' followers, in one wake-up; a question is
        told to the other processes' desks once the steps being taken here have landed (this desk is poked by the
        caller)."""
        if episode_row_ids:
            self.notifier.publish(*(f"episode:{episode_row_id}" for episode_row_id in episode_row_ids))
        if asked:
            self._tell_others = self._asked = True

    def _answered(self, question: QuestionRow, delivered: BaseModel) -> None:
        """The question's answer is committed (as ``delivered``): evaluators waiting here have it at once, everyone
        else is woken to read it."""
        with self._handing:
            if question.id in self._waiting:
                self._handed[question.id] = replace(question, status="answered", result=delivered.model_dump())
        self.notifier.publish(f"question:{question.id}", f"episode:{question.episode_id}")

    async def wait_for_answer(
        self, question_id: int, wait: float, *, just_asked: bool = False
    ) -> tuple[QuestionRow, dict[str, Any] | None]:
        """The question and, if it is answered within ``wait`` seconds, its step result.

        ``just_asked``: the caller committed it a moment ago, so it is read only once something happens to it (its
        answer cannot have come before this subscribes: it is offered after the caller's next step on the loop).
        Whatever woke it, it is read once more at the deadline: an answer whose wake-up was lost (told by a process
        that died before sending it, or by one the notifier does not reach) is in the database."""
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
                    if left <= 0:
                        return question, None
                    await next_wake(queue, left)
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


async def send_or_log(connected: Connected, message: ServerMessage) -> None:
    try:
        await connected.link.send(message.wire())
    # The socket is closing (an in-process one raises anyio's error): its disconnect will follow.
    except (WebSocketDisconnect, RuntimeError, OSError, anyio.ClosedResourceError, anyio.BrokenResourceError):
        log.info("question desk: could not reach volunteer %s", connected.anonymous_id)
