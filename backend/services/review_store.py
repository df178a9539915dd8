"""What researchers review of volunteers: their figures, pausing, erasure on request, and judging their answers.

Answers are scored on reading (``judging.score``: cheap, and always by today's rules); only a
researcher's mark is stored. An answer counts as right or wrong by the researcher's mark if there
is one ("unclear" leaves it out), else by its score ("agrees", "disagrees"; "not checkable" leaves
it out).
"""

from __future__ import annotations

import statistics
from collections import Counter, defaultdict
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal

from sqlalchemy import Row, Select, delete, func, select, update
from sqlalchemy.orm import Session

from askloop.backend.models import (
    Answer,
    Episode,
    Erasure,
    Judgement,
    LLMCall,
    Offer,
    Photo,
    Question,
    Turn,
    Volunteer,
    utcnow,
)
from askloop.backend.services.judging import Auto, score

ERASED = "[erased at the volunteer's request]"
Verdict = Literal["correct", "wrong", "unclear"]


@dataclass(frozen=True)
class VolunteerStats:
    id: str
    """The volunteer's anonymous id."""
    display_name: str | None
    answered: int
    skipped: int
    expired: int
    """Leases that ran out, the holder's page closed, or ended by someone else answering first."""
    median_seconds_to_answer: float | None
    accuracy: float | None
    consent_version: str
    paused: bool


@dataclass(frozen=True)
class AnswerRow:
    id: int
    question_id: int
    episode_id: str
    """The episode's public id."""
    index: int
    """The turn the question became."""
    env: str
    volunteer: str
    question: str
    briefing: str
    text: str
    seconds_to_answer: float
    late: bool
    created_at: datetime
    reference: str
    """The human model's answer to the same question from the same facts."""
    auto: Auto
    model_answered: bool
    """The human model's answer named something to compare (it did not say "I don't know.")."""
    verdict: str | None
    note: str

    @property
    def counts_as(self) -> bool | None:
        """Right (True), wrong (False) or left out (None): the researcher's mark, else the automatic score."""
        if self.verdict is not None:
            return {"correct": True, "wrong": False}.get(self.verdict)
        return {"agrees": True, "disagrees": False}.get(self.auto)


def _answer_query() -> Select[*tuple[Any, ...]]:
    return (
        select(
            Answer.id,
            Answer.question_id,
            Episode.public_id.label("episode_id"),
            Question.index,
            Episode.env,
            Volunteer.anonymous_id.label("volunteer"),
            Question.text.label("question"),
            Question.briefing,
            Answer.text,
            Answer.seconds_to_answer,
            Answer.late,
            Answer.created_at,
            Judgement.verdict,
            func.coalesce(Judgement.note, "").label("note"),
        )
        .join(Question, Question.id == Answer.question_id)
        .join(Episode, Episode.id == Question.episode_id)
        .join(Volunteer, Volunteer.id == Answer.volunteer_id)
        .outerjoin(Judgement, Judgement.answer_id == Answer.id)
        .order_by(Answer.id)
    )


def _scored(row: Row[Any]) -> AnswerRow:
    scored = score(row.env, row.question, row.briefing, row.text)
    return AnswerRow(
        **row._asdict(), reference=scored.reference, auto=scored.auto, model_answered=scored.model_answered
    )


def answers(session: Session, *, volunteer: str | None = None, episode: str | None = None) -> list[AnswerRow]:
    """Volunteers' answers (of this volunteer, in this episode), oldest first, each with its score and mark."""
    query = _answer_query()
    if volunteer is not None:
        query = query.where(Volunteer.anonymous_id == volunteer)
    if episode is not None:
        query = query.where(Episode.public_id == episode)
    return [_scored(row) for row in session.execute(query)]


def answer(session: Session, answer_id: int) -> AnswerRow | None:
    row = session.execute(_answer_query().where(Answer.id == answer_id)).one_or_none()
    return None if row is None else _scored(row)


def judge(session: Session, answer_id: int, *, verdict: Verdict, note: str, by: str) -> AnswerRow | None:
    """Store (or replace) a researcher's mark on an answer; None if there is no such answer."""
    if session.get(Answer, answer_id) is None:
        return None
    mark = session.scalars(select(Judgement).where(Judgement.answer_id == answer_id)).one_or_none()
    if mark is None:
        mark = Judgement(answer_id=answer_id)
        session.add(mark)
    mark.verdict, mark.note, mark.judged_by, mark.judged_at = verdict, note, by, utcnow()
    session.commit()
    return answer(session, answer_id)


# -- volunteers ---------------------------------------------------------------------------------


def volunteer_stats(session: Session, anonymous_id: str | None = None) -> list[VolunteerStats]:
    """Each volunteer's figures (or only this one's), in the order they joined."""
    people = select(Volunteer).order_by(Volunteer.id)
    if anonymous_id is not None:
        people = people.where(Volunteer.anonymous_id == anonymous_id)
    volunteers = list(session.scalars(people))
    ids = [v.id for v in volunteers]
    ends: Counter[tuple[int, str | None]] = Counter()
    for volunteer_id, ended, count in session.execute(
        select(Offer.volunteer_id, Offer.ended, func.count())
        .where(Offer.volunteer_id.in_(ids))
        .group_by(Offer.volunteer_id, Offer.ended)
    ):
        ends[(volunteer_id, ended)] = count
    seconds: defaultdict[int, list[float]] = defaultdict(list)
    for volunteer_id, taken in session.execute(
        select(Answer.volunteer_id, Answer.seconds_to_answer).where(
            Answer.volunteer_id.in_(ids), Answer.late.is_(False)
        )
    ):
        seconds[volunteer_id].append(taken)
    judged: defaultdict[str, list[bool]] = defaultdict(list)
    for row in answers(session, volunteer=anonymous_id):
        if row.counts_as is not None:
            judged[row.volunteer].append(row.counts_as)
    return [
        VolunteerStats(
            id=v.anonymous_id,
            display_name=v.display_name,
            answered=len(seconds[v.id]),
            skipped=ends[(v.id, "skipped")],
            expired=ends[(v.id, "expired")] + ends[(v.id, "disconnected")],
            median_seconds_to_answer=statistics.median(seconds[v.id]) if seconds[v.id] else None,
            accuracy=statistics.fmean(judged[v.anonymous_id]) if judged[v.anonymous_id] else None,
            consent_version=v.consent_version,
            paused=v.paused,
        )
        for v in volunteers
    ]


def set_paused(session: Session, anonymous_id: str, paused: bool) -> VolunteerStats | None:
    """Pause a volunteer (no question is offered to them) or let them answer again; None if there is no such one."""
    changed = session.execute(update(Volunteer).where(Volunteer.anonymous_id == anonymous_id).values(paused=paused))
    session.commit()
    if not changed.rowcount:  # type: ignore[attr-defined]
        return None
    return volunteer_stats(session, anonymous_id)[0]


def erase(session: Session, anonymous_id: str, *, by: str) -> Erasure | None:
    """Erase a volunteer's data on request, in one transaction, and log it; None if there is no such volunteer.

    Their answers' text and the replies of the turns they answered become ``ERASED``, and so does their text wherever
    the model calls of those episodes quote it; the turns, questions and offers stay (the episode's structure, timings
    and who answered, by anonymous id).
    Their display name is removed and they are paused, so that nothing new of theirs is stored.
    """
    volunteer = session.scalars(select(Volunteer).where(Volunteer.anonymous_id == anonymous_id)).one_or_none()
    if volunteer is None:
        return None
    _erase_from_model_calls(session, volunteer.id)  # first: it finds their text in the answers
    erased_answers = session.execute(
        update(Answer).where(Answer.volunteer_id == volunteer.id, Answer.text != ERASED).values(text=ERASED)
    ).rowcount  # type: ignore[attr-defined]
    erased_turns = session.execute(
        update(Turn).where(Turn.volunteer == anonymous_id, Turn.reply != ERASED).values(reply=ERASED)
    ).rowcount  # type: ignore[attr-defined]
    for question in session.scalars(
        select(Question).where(Question.result.is_not(None), Question.id.in_(_answered_questions(anonymous_id)))
    ):
        question.result = {**(question.result or {}), "observation": ERASED}
    _erase_open_world(session, volunteer.id)
    volunteer.display_name = None
    volunteer.paused = True
    log = Erasure(volunteer=anonymous_id, erased_by=by, erased_at=utcnow(), answers=erased_answers, turns=erased_turns)
    session.add(log)
    session.commit()
    return log


def _erase_from_model_calls(session: Session, volunteer_id: int) -> None:
    """An agent's later prompts (and a captioner's) quote what the volunteer typed: it goes from those of its episode."""
    typed: dict[int, set[str]] = {}
    query = (
        select(Question.episode_id, Answer.text)
        .join(Question, Question.id == Answer.question_id)
        .where(Answer.volunteer_id == volunteer_id, Answer.text != ERASED)
    )
    for episode_id, text in session.execute(query):
        typed.setdefault(episode_id, set()).add(text)
    for call in session.scalars(select(LLMCall).where(LLMCall.episode_id.in_(typed))):
        texts = sorted(typed[call.episode_id], key=len, reverse=True)  # a longer text first: it may hold a shorter
        call.prompt, call.reply = _without(call.prompt, texts), _without(call.reply, texts)


def _without(value: Any, texts: list[str]) -> Any:
    """``value`` (text, or JSON made of lists and dicts) with each of ``texts`` in its strings replaced by ``ERASED``."""
    if isinstance(value, str):
        for text in texts:
            value = value.replace(text, ERASED)
        return value
    if isinstance(value, list):
        return [_without(item, texts) for item in value]
    if isinstance(value, dict):
        return {key: _without(item, texts) for key, item in value.items()}
    return value


def _erase_open_world(session: Session, volunteer_id: int) -> None:
    """Their photos go, and the first observations they typed (an open episode's look is no turn)."""
    session.execute(delete(Photo).where(Photo.volunteer_id == volunteer_id))
    looked = select(Answer.question_id).where(Answer.volunteer_id == volunteer_id, Answer.late.is_(False))
    for look in session.scalars(select(Question).where(Question.kind == "look", Question.id.in_(looked))):
        look.result = {**(look.result or {}), "observation": ERASED, "photo": None}
        session.execute(update(Episode).where(Episode.id == look.episode_id).values(observation=ERASED))


def _answered_questions(anonymous_id: str) -> Select[int]:
    """The questions whose turn this volunteer's answer became."""
    return (
        select(Question.id)
        .join(Turn, (Turn.episode_id == Question.episode_id) & (Turn.index == Question.index))
        .where(Turn.volunteer == anonymous_id)
    )


def erasures(session: Session) -> list[Erasure]:
    return list(session.scalars(select(Erasure).order_by(Erasure.id)))


# -- the human model, on the questions people were asked ---------------------------------------


@dataclass(frozen=True)
class Room:
    episode_id: str
    right: int
    asked: int

    @property
    def accuracy(self) -> float:
        return self.right / self.asked


@dataclass(frozen=True)
class HumanModelTable:
    """The paper's human-model table (appendix: 8 rooms x 5 questions, accuracy per room, mean ± std)."""

    env: str
    rooms: list[Room]
    questions: int

    @property
    def mean(self) -> float | None:
        return statistics.fmean(r.accuracy for r in self.rooms) if self.rooms else None

    @property
    def std(self) -> float | None:
        return statistics.pstdev(r.accuracy for r in self.rooms) if self.rooms else None

    def line(self) -> str:
        if not self.rooms:
            return "human model on the questions people were asked: no question with a researcher's mark yet"
        per_room = " ".join(f"{100 * r.accuracy:.0f}" for r in self.rooms)
        assert self.mean is not None and self.std is not None
        return (
            f"human model on the questions people were asked: {100 * self.mean:.1f}% ± {100 * self.std:.1f} "
            f"over {len(self.rooms)} rooms of up to {self.questions} questions (per room: {per_room})"
        )


def model_right(row: AnswerRow) -> bool | None:
    """Was the human model right on this answer's question, by the researcher's mark of the person's answer?

    Marked correct: the model is right if it agrees, wrong if it disagrees or could not answer.
    Marked wrong: the model is wrong if it agrees; otherwise unknown. Unmarked or unclear: unknown.
    """
    if row.verdict == "correct":
        if row.auto == "not checkable":
            return None if row.model_answered else False
        return row.auto == "agrees"
    if row.verdict == "wrong" and row.auto == "agrees":
        return False
    return None


def human_model_table(session: Session, *, env: str, rooms: int, questions: int) -> HumanModelTable:
    """The first ``rooms`` episodes of ``env`` with a marked delivered answer, up to ``questions`` questions each."""
    query = _answer_query().where(Episode.env == env, Answer.late.is_(False), Judgement.verdict.is_not(None))
    by_room: dict[str, list[bool]] = {}
    for row in session.execute(query.order_by(None).order_by(Question.episode_id, Question.index)):
        right = model_right(_scored(row))
        if right is None:
            continue
        if row.episode_id not in by_room and len(by_room) == rooms:
            break
        outcomes = by_room.setdefault(row.episode_id, [])
        if len(outcomes) < questions:
            outcomes.append(right)
    table = [Room(episode_id, sum(outcomes), len(outcomes)) for episode_id, outcomes in by_room.items()]
    return HumanModelTable(env, table, questions)
