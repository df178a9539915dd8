"""Placing the questions of a routing round: the free volunteers connected here are offered the oldest questions
nobody holds, read a page at a time (as many as there are free volunteers, and one more), never the whole backlog.

Several desks (one per server process) place questions at once from one database: a question another desk is
offering or has offered is skipped, not waited for, and its volunteer offered the next one in the same round.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from askloop.backend.services.volunteer_messages import QuestionOffered
from askloop.backend.store import offers as offer_store
from askloop.backend.store import questions as question_store
from askloop.backend.store import volunteers as volunteer_store
from askloop.backend.store.invitations import StudyStanding
from askloop.backend.store.offers import OfferRow
from askloop.backend.store.questions import EpisodeBrief, QuestionRow

HELD_LEASE = timedelta(days=1)
"""An open episode's holder keeps each of its items while connected: carrying out a step takes its time."""
MOST_PAGES = 8
"""Pages of questions a round reads at most (each lost to other desks, or held back for them): past them, the round is
tried again soon (``Placement.lost``)."""
NEVER = datetime.min.replace(tzinfo=UTC)

Plan = list[tuple[QuestionRow, int, timedelta]]
"""Offers to make: a question, the volunteer, the lease."""
MessageOf = Callable[[QuestionRow, OfferRow, EpisodeBrief], QuestionOffered]


@dataclass
class Placement:
    """One round's offers, given the open ``offers`` and the open world's ``holders`` (episode id to volunteer id): an
    open episode's question only to its holder, for as long as they hold it; any other first to those it was never
    offered to, then to whoever had it least often and longest ago (across processes, ``shared``, after the others'
    volunteers had a moment to take it). ``skipped``: questions this round does not offer (the human model's). A
    volunteer of a study (``studies``) is offered only its runs' questions, and none once it is over for them."""

    session: Session
    connected: list[int]
    offers: list[OfferRow]
    holders: dict[int, int]
    now: datetime
    skipped: set[int]
    lease: timedelta
    shared: bool
    message_of: MessageOf
    elsewhere_first: timedelta
    """Across processes (``shared``): how long a question that every free volunteer here has had before waits for one
    connected to another process who may not have, before it goes back to one of these."""
    studies: dict[int, StudyStanding] = field(default_factory=dict)
    free: list[int] = field(default_factory=list)
    """The volunteers still free once placed."""
    deferred: list[datetime] = field(default_factory=list)
    """When the questions held back for other processes' volunteers may go to these."""
    lost: bool = False
    """Another desk took a question planned here (or held it while this one tried)."""
    unplaced: bool = True
    """A question may be left that no volunteer here was free for."""

    def place(self) -> list[tuple[OfferRow, QuestionOffered]]:
        """Make the offers; returns them with their messages."""
        connected = [
            v
            for v in volunteer_store.not_paused(self.session, self.connected)
            if v not in self.studies or not self.studies[v].over
        ]
        offered = {o.volunteer_id for o in self.offers}
        busy = offered | set(self.holders.values())
        self.free = [v for v in connected if v not in busy]
        holding = {e: v for e, v in self.holders.items() if v in connected and v not in offered}
        for_holders = question_store.held_episodes_questions(self.session, list(holding))
        plan = [(q, holding.pop(q.episode_id), HELD_LEASE) for q in for_holders if q.episode_id in holding]
        made = self._offer([(q, v, lease) for q, v, lease in plan if q.id not in self.skipped], holders=True)
        after = 0
        for _ in range(MOST_PAGES):
            if not self.free:
                return made
            asked = len(self.free) + 1  # one more: whether a question is left once they are all offered one
            page = question_store.free_questions(self.session, list(self.holders), asked, after)
            if page:
                after = page[-1].id
            made += self._offer(self._plan([q for q in page if q.id not in self.skipped]))
            if len(page) < asked:  # the backlog's end
                self.unplaced = bool(self.deferred)
                return made
        self.lost = True
        return made

    def _plan(self, questions: list[QuestionRow]) -> Plan:
        loose = [q.id for q in questions if q.offered_before]
        before = offer_store.previous_offers(self.session, loose, self.free)
        scoped = {v: study.runs for v, study in self.studies.items() if study.runs}
        runs = question_store.episode_runs(self.session, {q.episode_id for q in questions}) if scoped else {}
        plan: Plan = []
        for question in questions:
            if not self.free:
                break
            takers = [v for v in self.free if v not in scoped or runs.get(question.episode_id) in scoped[v]]
            if not takers:  # every free volunteer here is of another study
                continue
            if question.offered_before:
                chosen = min(takers, key=lambda v: _rank(before.get((question.id, v))))
                _, ended = before.get((question.id, chosen), (0, None))
                if self.shared and ended is not None and ended + self.elsewhere_first > self.now:
                    self.deferred.append(ended + self.elsewhere_first)  # everyone free here had it: maybe not elsewhere
                    continue
            else:  # nobody had it: anyone free will do
                chosen = takers[0]
            self.free.remove(chosen)
            plan.append((question, chosen, self.lease))
        return plan

    def _offer(self, plan: Plan, *, holders: bool = False) -> list[tuple[OfferRow, QuestionOffered]]:
        """Commit the planned offers together, but of the questions another desk took first: their volunteers are free
        again (unless they are the ``holders`` of open episodes, who wait for their own). If one of the volunteers has a question elsewhere (their other tab, on another process), the others are
        made one by one, and they are not free here."""
        if not plan:
            return []
        # read before the offers' commit, in the same transaction (on PostgreSQL, two round trips fewer)
        briefs = question_store.episode_briefs(self.session, {question.episode_id for question, _, _ in plan})
        try:
            made = offer_store.add_offers(self.session, [(q.id, v, lease) for q, v, lease in plan])
        except IntegrityError:
            self.session.rollback()
            made = []
            for question, volunteer_id, lease in plan:
                try:
                    made += offer_store.add_offers(self.session, [(question.id, volunteer_id, lease)])
                except IntegrityError:
                    self.session.rollback()
                    plan = [entry for entry in plan if entry[1] != volunteer_id]
        questions = {question.id: question for question, _, _ in plan}
        taken = {offer.question_id for offer in made}
        again = [volunteer_id for question, volunteer_id, _ in plan if question.id not in taken]
        self.lost = self.lost or bool(again)
        if not holders:
            self.free = again + self.free
        return [
            (
                offer,
                self.message_of(questions[offer.question_id], offer, briefs[questions[offer.question_id].episode_id]),
            )
            for offer in made
        ]


def _rank(previous: tuple[int, datetime | None] | None) -> tuple[int, datetime]:
    """How a volunteer ranks for a question offered to them before (``previous_offers``): fewest times, then longest
    ago, first."""
    count, last = previous or (0, None)
    return count, last or NEVER
