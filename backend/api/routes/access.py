"""The researcher's keys to the API: evaluator API keys and volunteers' invitations (researcher only)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Request, status
from sqlalchemy.orm import Session

from askloop.backend.api.deps import SessionDep, SettingsDep, errors, found_or_404, json_body
from askloop.backend.core import auth
from askloop.backend.core.auth import ResearcherDep
from askloop.backend.schemas.access import (
    InvitationCreate,
    InvitationCreated,
    InvitationPublic,
    KeyCreate,
    KeyCreated,
    KeyPublic,
    KeyUpdate,
)
from askloop.backend.services import invitations, key_revocation, quotas, screening
from askloop.backend.services.questions import QuestionDesk

router = APIRouter(tags=["access"])
KeyId = Annotated[int, Path(ge=1, le=2**31 - 1, description="The key's id.")]
InvitationId = Annotated[int, Path(ge=1, le=2**31 - 1, description="The invitation's id.")]


def invitation_link(code: str) -> str:
    return f"/volunteer?invite={code}"


@router.post(
    "/api/keys",
    status_code=status.HTTP_201_CREATED,
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 403, 413, 415, 422, 500),
)
def create_key(_caller: ResearcherDep, body: KeyCreate, session: SessionDep, settings: SettingsDep) -> KeyCreated:
    """Create an evaluator API key, with its own quotas if given (researcher only); the key is in this answer and
    nowhere else."""
    row, key = auth.create_key(session, body.name, quotas.updated(None, body.quotas))
    return KeyCreated(**quotas.key_public(row, settings).model_dump(), key=key)


@router.get("/api/keys", responses=errors(401, 403, 422, 500))
def list_keys(_caller: ResearcherDep, session: SessionDep, settings: SettingsDep) -> list[KeyPublic]:
    """Every evaluator API key with its quotas, revoked ones included, without the keys themselves (researcher
    only)."""
    return [quotas.key_public(row, settings) for row in auth.list_keys(session)]


@router.patch(
    "/api/keys/{key_id}",
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 403, 404, 409, 413, 415, 422, 500),
)
def update_key(
    _caller: ResearcherDep, key_id: KeyId, body: KeyUpdate, session: SessionDep, settings: SettingsDep
) -> KeyPublic:
    """Set an evaluator API key's quotas: each one given replaces the key's, null gives it the server's again; they
    count from its next request (researcher only; a revoked key's are not set, 409)."""
    row = found_or_404(quotas.set_key_quotas(session, key_id, body.quotas), f"there is no API key {key_id}")
    return quotas.key_public(row, settings)


@router.delete("/api/keys/{key_id}", responses=errors(401, 403, 404, 422, 500))
def revoke_key(
    _caller: ResearcherDep, key_id: KeyId, session: SessionDep, request: Request, settings: SettingsDep
) -> KeyPublic:
    """Revoke an evaluator API key: it is refused from now on, by every server process, and the sockets and 3D views
    it opened close within a second (researcher only)."""
    revoked = key_revocation.revoke_key(session, request.app.state.notifier, key_id)
    return quotas.key_public(found_or_404(revoked, f"there is no API key {key_id}"), settings)


@router.post(
    "/api/invitations",
    status_code=status.HTTP_201_CREATED,
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 403, 413, 415, 422, 500),
)
def create_invitation(_caller: ResearcherDep, body: InvitationCreate, session: SessionDep) -> InvitationCreated:
    """Create a study's invitation for volunteers: its runs, limit of uses, expiry, quota, links, practice round and
    gold questions (researcher only)."""
    invitation, code = invitations.create(session, body)
    practice = (body.practice.questions, body.practice.pass_share) if body.practice else None
    screening.configure(
        session, invitation.id, practice=practice, gold_rate=body.gold_rate, pause_below=body.pause_below
    )
    (public,) = _with_screening(session, [invitation])
    return InvitationCreated(**public.model_dump(), code=code, link=invitation_link(code))


@router.get("/api/invitations", responses=errors(401, 403, 422, 500))
def list_invitations(_caller: ResearcherDep, session: SessionDep) -> list[InvitationPublic]:
    """Every invitation with its runs, uses, expiry, screening and whether it was revoked, without the codes
    (researcher only)."""
    return _with_screening(session, invitations.all_invitations(session))


@router.delete("/api/invitations/{invitation_id}", responses=errors(401, 403, 404, 422, 500))
async def revoke_invitation(_caller: ResearcherDep, invitation_id: InvitationId, request: Request) -> InvitationPublic:
    """Revoke an invitation: nobody joins with it again, and its volunteers are offered nothing more (a question one of
    them holds goes to someone else); researcher only."""
    desk: QuestionDesk = request.app.state.questions
    revoked, ended = await desk.in_session(invitations.revoke, invitation_id)
    found = found_or_404(revoked, f"there is no invitation {invitation_id}")
    await desk.withdraw(ended)
    (public,) = await desk.in_session(_with_screening, [found])
    return public


def _with_screening(session: Session, rows: list[invitations.StudyInvitation]) -> list[InvitationPublic]:
    """The invitations as the API shows them, with how each screens its volunteers."""
    screened = screening.settings(session, [row.id for row in rows])
    return [
        InvitationPublic.model_validate(
            {**InvitationPublic.model_validate(row).model_dump(), **screened.get(row.id, {})}
        )
        for row in rows
    ]
