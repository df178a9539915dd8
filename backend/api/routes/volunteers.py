"""Volunteers: the page, consent, and the socket on which questions reach them and answers come back."""

from __future__ import annotations

import asyncio
import base64
import binascii
import json
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib.resources import files
from typing import Any

from fastapi import APIRouter, Depends, HTTPException, Request, WebSocket, WebSocketDisconnect, status
from fastapi.responses import HTMLResponse

from askloop.backend.api.deps import SessionDep, errors, json_body
from askloop.backend.core.auth import is_researcher
from askloop.backend.schemas.volunteers import (
    CONSENT_VERSION,
    Consent,
    Observation,
    Observed,
    PhotoUpload,
    VolunteerJoin,
    VolunteerJoined,
)
from askloop.backend.services import invitations, screening, volunteers
from askloop.backend.services.photos import BadPhotoError, check_photo
from askloop.backend.services.question_routing import Connected
from askloop.backend.services.questions import QuestionDesk
from askloop.backend.services.screening import ScreeningGate
from askloop.backend.services.volunteer_answers import Photo, VolunteerRef
from askloop.backend.services.volunteer_messages import (
    AnswerSent,
    EndSent,
    QuestionOffered,
    Queue,
    QueueAsked,
    Refused,
    ServerMessage,
    SkipSent,
    Welcome,
    read_hello,
    read_page_message,
)

router = APIRouter(tags=["volunteers"])

CONSENT_TEXT = (
    "You are invited to answer questions from AI agents that are learning to ask before they act. "
    "Each question comes with the agent's task, the dialogue so far and the facts you need to answer it. "
    "What you type is stored with the episode, under a random id rather than your name, and may be published "
    "as part of research data sets. Do not type anything that identifies you or anyone else. "
    "You may skip any question and stop at any time by closing the page."
)
PAGE = files("askloop.frontend").joinpath("volunteer.html")


@router.get("/volunteer", response_class=HTMLResponse, include_in_schema=False)
def volunteer_page() -> HTMLResponse:
    return HTMLResponse(PAGE.read_text(encoding="utf-8"))


@router.get("/api/volunteers/consent", responses=errors(422, 500))
def consent_text() -> Consent:
    """The consent text a volunteer agrees to, and its version (anyone)."""
    return Consent(version=CONSENT_VERSION, text=CONSENT_TEXT)


@router.post(
    "/api/volunteers",
    status_code=status.HTTP_201_CREATED,
    dependencies=[Depends(json_body)],
    responses=errors(400, 403, 413, 415, 422, 500),
)
def join(body: VolunteerJoin, session: SessionDep, request: Request) -> VolunteerJoined:
    """Register a volunteer who agreed to the current consent text, with an invitation that has a use left."""
    if not body.consent:
        raise HTTPException(422, "consent must be true: volunteers take part only after agreeing to the consent text")
    if body.consent_version != CONSENT_VERSION:
        raise HTTPException(422, f"consent_version {body.consent_version!r} is not the current one ({CONSENT_VERSION})")
    invitation_id = None
    if not is_researcher(request):
        invitation_id = invitations.use(session, body.invite) if body.invite else None
        if invitation_id is None:
            session.rollback()
            detail = invitations.refusal(session, body.invite) if body.invite else "joining needs an invitation link"
            raise HTTPException(403, f"{detail}: ask the study's researcher for one (/volunteer?invite=...)")
    volunteer, secret = volunteers.join(
        session,
        display_name=body.display_name or None,
        consent_version=body.consent_version,
        invitation_id=invitation_id,
        external_ids=body.external_ids or None,
    )
    return VolunteerJoined(anonymous_id=volunteer.anonymous_id, session=secret, display_name=volunteer.display_name)


class PageSocket:
    """Sends to one volunteer's socket, one message at a time. What the desk pushes while the page's own message is
    being handled follows that message's replies: the page reads "answered" before the next question, whichever
    process thread offered it."""

    def __init__(self, websocket: WebSocket) -> None:
        self.websocket = websocket
        self._sending = asyncio.Lock()
        self._held: list[dict[str, Any]] | None = None

    async def send(self, message: dict[str, Any]) -> None:
        if self._held is not None:
            self._held.append(message)
            return
        await self.reply(message)

    async def reply(self, message: dict[str, Any]) -> None:
        async with self._sending:
            await self.websocket.send_json(message)

    @asynccontextmanager
    async def handling(self) -> AsyncIterator[None]:
        """While the page's message is handled (its replies sent with ``reply``), pushes wait; then they are sent."""
        self._held = []
        try:
            yield
        finally:
            held, self._held = self._held, None
            for message in held:
                await self.reply(message)


@router.websocket("/api/volunteers/socket")
async def volunteer_socket(websocket: WebSocket) -> None:
    """A volunteer's connection. First message ``{"type": "hello", "session": ..., "showing": question id or null}``
    (the question the page shows from before), within ``volunteer_hello_s`` (else it is closed, 4408); then questions
    arrive here, and the volunteer sends ``{"type": "answer", "question_id", "text"}`` or
    ``{"type": "skip", "question_id"}``, or ``{"type": "queue"}`` for the waiting screen's figures again."""
    desk: QuestionDesk = websocket.app.state.questions
    await websocket.accept()
    link = PageSocket(websocket)
    hello_s = websocket.app.state.settings.volunteer_hello_s
    try:
        try:
            hello = read_hello(await asyncio.wait_for(_receive(websocket), hello_s))
        except TimeoutError:
            await link.send(Refused(detail=f"no hello within {hello_s:g} s: connect again").wire())
            await websocket.close(code=4408)
            return
        volunteer = await desk.in_session(volunteers.by_secret, hello.session) if hello is not None else None
        if hello is None or volunteer is None:
            await link.send(Refused(detail="unknown session: join again").wire())
            await websocket.close(code=4401)
            return
        answered = await desk.in_session(screening.shown_answered, volunteer.id)
        waiting, average_s = await desk.in_session(volunteers.waiting_screen, volunteer.id)
        welcome = Welcome(
            anonymous_id=volunteer.anonymous_id,
            display_name=volunteer.display_name,
            answered=answered,
            reconnect_s=desk.grace.total_seconds(),
            waiting=waiting,
            average_s=average_s,
            queue_refresh_s=websocket.app.state.settings.volunteer_queue_refresh_s,
        )
        gate = ScreeningGate(desk, volunteer.id)  # the invitation's practice round and gold questions, if it has them
        opening = await gate.opening()
        # the question the page still shows, from before it reconnected: withdrawn unless it is theirs still (the
        # screening question given again here is not withdrawn first)
        given_again = {message.question_id for message in opening if isinstance(message, QuestionOffered)}
        showing = None if hello.showing in given_again else hello.showing
        connected = await desk.connect(volunteer.id, volunteer.anonymous_id, link, welcome, showing=showing)
    except (WebSocketDisconnect, ValueError, RuntimeError):
        return
    try:
        for message in opening:
            await link.send(message.wire())
        while True:
            received = await _receive(websocket)
            async with link.handling():
                for message in await _handle(desk, gate, connected, received):
                    await link.reply(message.wire())
    except (WebSocketDisconnect, RuntimeError):
        pass
    except ValueError:  # not JSON text: the page never sends that
        await websocket.close(code=4400)
    finally:
        await desk.disconnect(connected)


async def _receive(websocket: WebSocket) -> Any:
    """The next message, decoded from JSON text; ValueError for anything else (a binary frame, text not JSON)."""
    message = await websocket.receive()
    if message["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(message.get("code", 1000))
    if message.get("text") is None:
        raise ValueError("a binary frame")
    return json.loads(message["text"])


async def _handle(desk: QuestionDesk, gate: ScreeningGate, connected: Connected, raw: Any) -> list[ServerMessage]:
    message = read_page_message(raw)
    if (screened := await gate.take(message)) is not None:
        return screened
    if isinstance(message, EndSent):  # the open world: the holder ends the episode
        return [await desk.end_episode(connected, message.episode_id, message.done)]
    if isinstance(message, AnswerSent):
        await gate.answering(message.question_id)
        reply, following = await desk.answer_then_next(connected, message.question_id, message.text)
        return [*await gate.after(reply), *following]
    if isinstance(message, SkipSent):
        return [await desk.skip(connected, message.question_id)]
    if isinstance(message, QueueAsked):
        waiting, average_s = await desk.in_session(volunteers.waiting_screen, connected.volunteer_id)
        return [Queue(waiting=waiting, average_s=average_s)]
    return [message]


# -- the open world: what a volunteer sees after carrying out a step, with an optional photo --------


PHOTO_STATUSES = {"wrong type": 415, "too large": 413, "too many pixels": 422, "unreadable": 422}


@router.post(
    "/api/volunteers/observations",
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 409, 413, 415, 422, 500),
)
async def observe(body: Observation, request: Request) -> Observed:
    """What a volunteer sees now, once they carried out the agent's step (or looked around first), with a photo."""
    desk: QuestionDesk = request.app.state.questions
    volunteer = await desk.in_session(volunteers.by_secret, body.session)
    if volunteer is None:
        raise HTTPException(401, "unknown volunteer session: join again")
    photo = await _checked_photo(body.photo) if body.photo is not None else None
    outcome = await desk.answer(VolunteerRef(volunteer.id, volunteer.anonymous_id), body.question_id, body.text, photo)
    if isinstance(outcome, Refused):
        raise HTTPException(409, outcome.detail)
    return Observed(**outcome.wire())


async def _checked_photo(upload: PhotoUpload) -> Photo:
    try:
        data = base64.b64decode(upload.data, validate=True)
    except (binascii.Error, ValueError):
        raise HTTPException(422, "photo.data is not base64") from None
    try:
        media_type = await asyncio.to_thread(check_photo, data, upload.media_type)  # decoding takes up to a second
    except BadPhotoError as error:
        raise HTTPException(PHOTO_STATUSES[error.kind], str(error)) from None
    return Photo(media_type, data)
