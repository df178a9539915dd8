"""Researchers review volunteers: their figures, pausing and erasure, and judging their answers."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Path, Query

from askloop.backend.api.deps import SessionDep, errors, found_or_404, json_body
from askloop.backend.core.auth import Principal, ResearcherDep
from askloop.backend.schemas.judging import (
    AnswerPublic,
    ErasurePublic,
    HumanModelTablePublic,
    JudgementPublic,
    JudgementRequest,
    PauseRequest,
    RoomPublic,
    VolunteerPublic,
)
from askloop.backend.services import volunteer_review

router = APIRouter(prefix="/api/review", tags=["review"])

ANONYMOUS_ID = "^[A-Za-z0-9_-]+$"
VolunteerId = Annotated[str, Path(max_length=32, pattern=ANONYMOUS_ID, description="The volunteer's anonymous id.")]
AnswerId = Annotated[int, Path(ge=1, le=2**31 - 1, description="The answer's id.")]


def _by(principal: Principal) -> str:
    return principal.role if principal.key_id is None else f"{principal.role} key {principal.key_id}"


@router.get("/volunteers", responses=errors(401, 422, 500))
def list_volunteers(session: SessionDep, _researcher: ResearcherDep) -> list[VolunteerPublic]:
    """Every volunteer with their figures, in the order they joined."""
    return [VolunteerPublic.model_validate(v) for v in volunteer_review.volunteer_stats(session)]


@router.post(
    "/volunteers/{volunteer_id}/pause",
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 404, 413, 415, 422, 500),
)
def pause_volunteer(
    volunteer_id: VolunteerId, body: PauseRequest, session: SessionDep, _researcher: ResearcherDep
) -> VolunteerPublic:
    """Pause a volunteer (no question is offered to them; a question they hold stays theirs) or resume them."""
    stats = found_or_404(
        volunteer_review.set_paused(session, volunteer_id, body.paused), f"no volunteer {volunteer_id!r}"
    )
    return VolunteerPublic.model_validate(stats)


@router.post("/volunteers/{volunteer_id}/erase", responses=errors(401, 404, 422, 500))
def erase_volunteer(volunteer_id: VolunteerId, session: SessionDep, researcher: ResearcherDep) -> ErasurePublic:
    """Erase a volunteer's data on request: their answers' text becomes a marker, the episodes' structure stays."""
    erased = found_or_404(
        volunteer_review.erase(session, volunteer_id, by=_by(researcher)), f"no volunteer {volunteer_id!r}"
    )
    return ErasurePublic.model_validate(erased)


@router.get("/erasures", responses=errors(401, 422, 500))
def list_erasures(session: SessionDep, _researcher: ResearcherDep) -> list[ErasurePublic]:
    """The log of erasures: whose, by whom, when, and how many answers and turns."""
    return [ErasurePublic.model_validate(e) for e in volunteer_review.erasures(session)]


@router.get("/answers", responses=errors(401, 422, 500))
def list_answers(
    session: SessionDep,
    _researcher: ResearcherDep,
    volunteer: Annotated[
        str | None, Query(max_length=32, pattern=ANONYMOUS_ID, description="Only this volunteer's answers.")
    ] = None,
    episode: Annotated[
        str | None, Query(max_length=32, pattern="^[A-Za-z0-9_-]+$", description="Only the answers in this episode.")
    ] = None,
) -> list[AnswerPublic]:
    """Volunteers' answers, oldest first, each with its automatic score and a researcher's mark."""
    rows = volunteer_review.answers(session, volunteer=volunteer, episode=episode)
    return [AnswerPublic.model_validate(row) for row in rows]


@router.post(
    "/answers/{answer_id}/judgement",
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 404, 413, 415, 422, 500),
)
def judge_answer(
    answer_id: AnswerId, body: JudgementRequest, session: SessionDep, researcher: ResearcherDep
) -> JudgementPublic:
    """Mark an answer correct, wrong or unclear, with a note (a new mark replaces the old)."""
    judged = found_or_404(
        volunteer_review.judge(session, answer_id, verdict=body.verdict, note=body.note, by=_by(researcher)),
        f"no answer {answer_id}",
    )
    assert judged.marked_by is not None and judged.marked_at is not None, "the mark was just stored"
    return JudgementPublic(
        answer_id=judged.id,
        verdict=body.verdict,
        note=judged.note,
        auto=judged.auto,
        marked_by=judged.marked_by,
        marked_at=judged.marked_at,
    )


@router.get("/human-model", responses=errors(401, 422, 500))
def human_model_accuracy(
    session: SessionDep,
    _researcher: ResearcherDep,
    env: Literal["alfworld", "arm"] = "alfworld",
    rooms: Annotated[int, Query(ge=1, le=1000, description="Rooms (episodes), at most.")] = 8,
    questions: Annotated[int, Query(ge=1, le=1000, description="Questions per room, at most.")] = 5,
) -> HumanModelTablePublic:
    """The human model's accuracy on the questions people were asked, by the researchers' marks of their answers."""
    table = volunteer_review.human_model_table(session, env=env, rooms=rooms, questions=questions)
    return HumanModelTablePublic(
        env=table.env,
        questions=table.questions,
        rooms=[
            RoomPublic(episode_id=r.episode_id, right=r.right, asked=r.asked, accuracy=r.accuracy) for r in table.rooms
        ],
        mean=table.mean,
        std=table.std,
        line=table.line(),
    )
