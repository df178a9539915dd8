"""Every SQL statement of the study's live view: one run's episodes being played, its questions waiting, and the
volunteers of the study with their answers to its questions."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import Select, and_, func, select, union
from sqlalchemy.orm import Session

from askloop.backend.models import (
    Answer,
    Episode,
    Invitation,
    Offer,
    Question,
    RunItem,
    Turn,
    Volunteer,
    VolunteerConnection,
)
from askloop.backend.store.invitations import standings
from askloop.backend.store.runs import volunteers_of


@dataclass(frozen=True)
class PlayingEpisode:
    id: int
    public_id: str
    room: int
    seed: int | None
    turns: int
    waiting: bool


@dataclass(frozen=True)
class PendingQuestion:
    id: int
    episode_id: str
    kind: str
    text: str
    asked_at: datetime
    held_by: str | None


@dataclass(frozen=True)
class StudyPerson:
    id: int
    anonymous_id: str
    display_name: str | None
    paused: bool
    invitation_id: int | None
    online: bool
    holding: int | None


def _run_questions(run_id: str) -> Select[int]:
    return select(Question.id).join(Episode, Episode.id == Question.episode_id).where(Episode.run_id == run_id)


def playing_episodes(session: Session, run_id: str) -> list[PlayingEpisode]:
    """The run's episodes still running, oldest first: room and agent seed, turns so far, and whether one waits."""
    turns = select(func.count()).where(Turn.episode_id == Episode.id).scalar_subquery()
    waiting = select(Question.id).where(Question.episode_id == Episode.id, Question.status == "pending").exists()
    rows = session.execute(
        select(Episode.id, Episode.public_id, Episode.seed, RunItem.seed, turns, waiting)
        .outerjoin(RunItem, RunItem.episode_id == Episode.id)
        .where(Episode.run_id == run_id, Episode.status == "running")
        .order_by(Episode.created_at, Episode.id)
    )
    return [PlayingEpisode(*row) for row in rows]


def pending_questions(session: Session, run_id: str) -> list[PendingQuestion]:
    """The questions of the run's episodes that wait for an answer, oldest first, with who holds each now."""
    held = and_(Offer.question_id == Question.id, Offer.ended.is_(None))
    rows = session.execute(
        select(
            Question.id, Episode.public_id, Question.kind, Question.text, Question.created_at, Volunteer.anonymous_id
        )
        .join(Episode, Episode.id == Question.episode_id)
        .outerjoin(Offer, held)
        .outerjoin(Volunteer, Volunteer.id == Offer.volunteer_id)
        .where(Episode.run_id == run_id, Question.status == "pending")
        .order_by(Question.created_at, Question.id)
    )
    return [PendingQuestion(*row) for row in rows]


def study_volunteer_ids(session: Session, run_id: str) -> list[int]:
    """The volunteers of the run's study: those connected now who may be offered its questions (``volunteers_of``),
    and those who answered or hold a question of the run's episodes."""
    questions = _run_questions(run_id)
    connected = select(VolunteerConnection.volunteer_id).where(
        VolunteerConnection.disconnected_at.is_(None), VolunteerConnection.volunteer_id.in_(volunteers_of(run_id))
    )
    answered = select(Answer.volunteer_id).where(Answer.question_id.in_(questions))
    holding = select(Offer.volunteer_id).where(Offer.ended.is_(None), Offer.question_id.in_(questions))
    return sorted(session.scalars(union(connected, answered, holding)))


def people(session: Session, volunteer_ids: list[int]) -> list[StudyPerson]:
    """These volunteers in the order they joined: whether they are connected now, and the question each holds."""
    online = (
        select(VolunteerConnection.id)
        .where(VolunteerConnection.volunteer_id == Volunteer.id, VolunteerConnection.disconnected_at.is_(None))
        .exists()
    )
    holding = (
        select(func.max(Offer.question_id))
        .where(Offer.volunteer_id == Volunteer.id, Offer.ended.is_(None))
        .scalar_subquery()
    )
    rows = session.execute(
        select(
            Volunteer.id,
            Volunteer.anonymous_id,
            Volunteer.display_name,
            Volunteer.paused,
            Volunteer.invitation_id,
            online,
            holding,
        )
        .where(Volunteer.id.in_(volunteer_ids))
        .order_by(Volunteer.id)
    )
    return [StudyPerson(*row) for row in rows]


def answer_seconds(session: Session, run_id: str) -> defaultdict[int, list[float]]:
    """The seconds each volunteer took for each of their delivered answers to the run's questions, by volunteer id."""
    seconds: defaultdict[int, list[float]] = defaultdict(list)
    for volunteer_id, taken in session.execute(
        select(Answer.volunteer_id, Answer.seconds_to_answer).where(
            Answer.question_id.in_(_run_questions(run_id)), Answer.late.is_(False)
        )
    ):
        seconds[volunteer_id].append(taken)
    return seconds


def invitations(session: Session, invitation_ids: set[int]) -> list[Invitation]:
    return list(session.scalars(select(Invitation).where(Invitation.id.in_(invitation_ids)).order_by(Invitation.id)))


def waiting_and_average(session: Session, volunteer_id: int) -> tuple[int, float | None]:
    """What a volunteer's waiting screen says of their study (of every question, for one joined without a study that
    names runs): how many questions wait for an answer now, and the seconds a delivered answer to its questions took on
    average (None before the first)."""
    standing = standings(session, [volunteer_id]).get(volunteer_id)
    waiting = select(func.count(Question.id)).where(Question.status == "pending")
    average = select(func.avg(Answer.seconds_to_answer)).where(Answer.late.is_(False))
    if standing is not None and standing.runs:  # else every question: no join (with 10,000 waiting, 10 ms each)
        of_runs = select(Question.id).join(Episode, Episode.id == Question.episode_id)
        of_runs = of_runs.where(Episode.run_id.in_(standing.runs))
        waiting = waiting.where(Question.id.in_(of_runs.scalar_subquery()))
        average = average.where(Answer.question_id.in_(of_runs.scalar_subquery()))
    count, mean = session.scalar(waiting), session.scalar(average)
    return int(count or 0), None if mean is None else float(mean)
