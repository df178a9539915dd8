"""The 3D view through the API's own port: ``/viser/{episode_id}/`` relayed to the episode's viser server.

* ``GET /viser/{id}/`` (and any file under it): proxied to the viewer's public viser server
  (viser's built client is one ``index.html``).
* ``WS /viser/{id}``: the websocket the client opens (viser's client connects to its page URL
  without the trailing slash); frames are relayed both ways, unchanged.
* ``/viser/{id}/researcher/`` and ``WS /viser/{id}/researcher``: the same for the researcher
  layer, which marks the privileged target. Both need the researcher token, as ``?token=``, an
  ``Authorization: Bearer`` header, or the ``askloop_researcher`` cookie that a page request
  with a valid token sets (an HMAC of the token, HttpOnly, path ``/viser``), since the client's
  websocket URL drops the page's query string, or the review pages' researcher session cookie
  (the replay embedded in ``/review``). Without any: 401, and no privileged byte is sent.
* ``/viser/{id}/volunteer/?offer=...`` and ``WS /viser/{id}/volunteer``: the researcher layer (the target
  highlighted) for the volunteer who holds a question of that episode, and only while they hold it. The
  capability is per offer (``volunteer_view_url``: the offer's id, signed); the page request with it sets the
  ``askloop_view`` cookie (path ``/viser/{id}/volunteer``) for the client's websocket, which is closed when the
  lease ends. Without a valid capability: 401; with one whose lease has ended, or for another episode: 403.
* ``GET /api/live3d/{id}``: what the hub holds for the episode (mode, public port, connections).

An id with no arm episode behind it gets a 404 JSON answer (a websocket is refused with 404).

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
from collections.abc import Callable, Coroutine
from typing import Any
from urllib.parse import quote

import httpx
import websockets
from fastapi import APIRouter, Request, WebSocket
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, RedirectResponse, Response
from sqlalchemy.orm import Session
from starlette.websockets import WebSocketDisconnect

from askloop.backend.api.deps import EpisodeId, errors
from askloop.backend.core.auth import is_researcher
from askloop.backend.core.config import Settings
from askloop.backend.live3d.bridge import Layer
from askloop.backend.live3d.hub import Live3DHub
from askloop.backend.live3d.viewer import Viewer, ViewerClosedError
from askloop.backend.services import question_store, store
from askloop.backend.services.question_store import OfferRow, QuestionRow
from askloop.backend.services.questions import ScopedView

COOKIE = "askloop_researcher"
VIEW_COOKIE = "askloop_view"
LEASE_CHECK_S = 1.0
log = logging.getLogger("askloop.live3d")

router = APIRouter(tags=["live3d"])
_HOP_HEADERS = ("content-type", "content-encoding", "content-length", "cache-control", "last-modified", "etag")


def _hub(connection: Request | WebSocket) -> Live3DHub:
    return connection.app.state.live3d


def _cookie_value(token: str) -> str:
    return hmac.new(token.encode(), b"askloop viser researcher layer", hashlib.sha256).hexdigest()


def _authorized(connection: Request | WebSocket) -> bool:
    token: str = connection.app.state.settings.researcher_token
    offered = connection.query_params.get("token")
    if offered is None and connection.headers.get("authorization", "").lower().startswith("bearer "):
        offered = connection.headers["authorization"][7:].strip()
    if offered is not None:
        return hmac.compare_digest(offered.encode(), token.encode())
    cookie = connection.cookies.get(COOKIE)
    if cookie is not None and hmac.compare_digest(cookie.encode(), _cookie_value(token).encode()):
        return True
    return is_researcher(connection)  # signed in on the review pages


def _not_found(episode_id: int) -> JSONResponse:
    return JSONResponse(
        status_code=404, content={"detail": f"episode {episode_id} has no 3D view (no such arm episode)"}
    )


def _unauthorized() -> JSONResponse:
    return JSONResponse(
        status_code=401,
        content={"detail": "the researcher view needs the researcher token (?token=... or Authorization: Bearer)"},
        headers={"WWW-Authenticate": "Bearer"},
    )


# -- the volunteer's view: the target highlighted, for the holder of a question's lease ---------------


def _offer_signature(settings: Settings, offer_id: int) -> str:
    message = f"askloop volunteer view of offer {offer_id}".encode()
    return hmac.new(settings.researcher_token.encode(), message, hashlib.sha256).hexdigest()


def volunteer_view_url(settings: Settings) -> ScopedView:
    """For the question desk: an arm question's holder gets the URL of its highlighted view, signed for their offer."""

    def view(session: Session, question: QuestionRow, offer: OfferRow) -> str | None:
        if store.episode_env(session, question.episode_id) != "arm":
            return None
        return f"/viser/{question.episode_id}/volunteer/?offer={offer.id}.{_offer_signature(settings, offer.id)}"

    return view


def _capability(connection: Request | WebSocket) -> str | None:
    return connection.query_params.get("offer") or connection.cookies.get(VIEW_COOKIE)


async def _view_refusal(connection: Request | WebSocket, episode_id: int) -> JSONResponse | None:
    """None if the capability is a valid signature of an offer of this episode that is still held; else the refusal."""
    offer, _, signature = (_capability(connection) or "").partition(".")
    settings: Settings = connection.app.state.settings
    if not offer.isdigit() or not hmac.compare_digest(signature, _offer_signature(settings, int(offer))):
        return JSONResponse(
            status_code=401,
            content={"detail": "this view is for the volunteer a question is offered to (its link carries ?offer=)"},
        )
    if await _held_episode(connection, int(offer)) != episode_id:
        return JSONResponse(
            status_code=403, content={"detail": "this view was for a question you no longer hold (or another episode)"}
        )
    return None


async def _held_episode(connection: Request | WebSocket, offer_id: int) -> int | None:
    def read() -> int | None:
        with connection.app.state.session_factory() as session:
            return question_store.held_offer_episode(session, offer_id)

    return await run_in_threadpool(read)


@router.get("/viser/{episode_id}/volunteer", include_in_schema=False)
async def volunteer_page_redirect(episode_id: EpisodeId, request: Request) -> Response:
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viser/{episode_id}/volunteer/{query}", status_code=307)


@router.get("/api/live3d/{episode_id}", responses=errors(422, 500))
async def live3d_status(episode_id: EpisodeId, request: Request) -> dict[str, Any]:
    """What the 3D hub holds for an episode: its viewer's mode, public port and connections."""
    return _hub(request).status(episode_id)


async def _proxy(request: Request, episode_id: int, path: str, layer: Layer) -> Response:
    hub = _hub(request)
    for _ in range(2):  # a viewer may close between lookup and request; the second lookup rebuilds it
        viewer = await run_in_threadpool(hub.viewer, episode_id)
        if viewer is None:
            return _not_found(episode_id)
        try:
            port = await run_in_threadpool(viewer.port, layer)
            headers = {"accept-encoding": request.headers.get("accept-encoding", "identity")}
            url = f"http://127.0.0.1:{port}/{quote(path)}"
            async with httpx.AsyncClient() as client, client.stream("GET", url, headers=headers) as upstream:
                if upstream.status_code == 404:
                    return JSONResponse(status_code=404, content={"detail": f"the 3D view has no file {path!r}"})
                body = b"".join([chunk async for chunk in upstream.aiter_raw()])
                kept = {k: v for k, v in upstream.headers.items() if k.lower() in _HOP_HEADERS}
                return Response(body, status_code=upstream.status_code, headers=kept)
        except (httpx.TransportError, ViewerClosedError):
            continue
    return JSONResponse(status_code=503, content={"detail": f"the 3D viewer of episode {episode_id} is restarting"})


@router.get("/viser/{episode_id}", include_in_schema=False)
async def viewer_page_redirect(episode_id: EpisodeId, request: Request) -> Response:
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viser/{episode_id}/{query}", status_code=307)


@router.get("/viser/{episode_id}/researcher", include_in_schema=False)
async def researcher_page_redirect(episode_id: EpisodeId, request: Request) -> Response:
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viser/{episode_id}/researcher/{query}", status_code=307)


_PAGE: dict[int | str, dict[str, Any]] = {200: {"description": "A file of viser's web client.", "content": {"*/*": {}}}}


@router.get("/viser/{episode_id}/researcher/{path:path}", responses={**_PAGE, **errors(401, 404, 422, 500, 503)})
async def researcher_page(episode_id: EpisodeId, path: str, request: Request) -> Response:
    """The researcher layer of an episode's 3D view (needs the researcher token)."""
    if not _authorized(request):
        return _unauthorized()
    response = await _proxy(request, episode_id, path, "researcher")
    if response.status_code == 200:
        token = request.app.state.settings.researcher_token
        response.set_cookie(COOKIE, _cookie_value(token), path="/viser", httponly=True, samesite="strict")
    return response


@router.get(
    "/viser/{episode_id}/volunteer/{path:path}",
    responses={**_PAGE, **errors(401, 403, 404, 422, 500, 503)},
)
async def volunteer_view_page(episode_id: EpisodeId, path: str, request: Request) -> Response:
    """The 3D view with the target highlighted, for the volunteer holding a question of this episode (``?offer=``)."""
    if (refusal := await _view_refusal(request, episode_id)) is not None:
        return refusal
    response = await _proxy(request, episode_id, path, "researcher")
    if response.status_code == 200 and (capability := request.query_params.get("offer")):
        path_scope = f"/viser/{episode_id}/volunteer"
        response.set_cookie(VIEW_COOKIE, capability, path=path_scope, httponly=True, samesite="strict")
    return response


@router.get("/viser/{episode_id}/{path:path}", responses={**_PAGE, **errors(404, 422, 500, 503)})
async def viewer_page(episode_id: EpisodeId, path: str, request: Request) -> Response:
    """An episode's live 3D view (or the replay of a finished one): viser's web client."""
    return await _proxy(request, episode_id, path, "public")


@router.websocket("/viser/{episode_id}/researcher")
async def researcher_socket(websocket: WebSocket, episode_id: EpisodeId) -> None:
    if not _authorized(websocket):
        await _refuse(websocket, _unauthorized())
        return
    await _relay(websocket, episode_id, "researcher")


@router.websocket("/viser/{episode_id}/volunteer")
async def volunteer_view_socket(websocket: WebSocket, episode_id: EpisodeId) -> None:
    if (refusal := await _view_refusal(websocket, episode_id)) is not None:
        await _refuse(websocket, refusal)
        return
    offer_id = int((_capability(websocket) or "").partition(".")[0])

    async def lease_ended() -> None:
        while await _held_episode(websocket, offer_id) == episode_id:
            await asyncio.sleep(LEASE_CHECK_S)

    await _relay(websocket, episode_id, "researcher", until=lease_ended)


@router.websocket("/viser/{episode_id}")
async def viewer_socket(websocket: WebSocket, episode_id: EpisodeId) -> None:
    await _relay(websocket, episode_id, "public")


async def _refuse(websocket: WebSocket, response: JSONResponse) -> None:
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(response)
    else:
        await websocket.close(code=1008)


async def _relay(
    websocket: WebSocket, episode_id: int, layer: Layer, until: Callable[[], Coroutine[Any, Any, None]] | None = None
) -> None:
    """Relay the layer's socket to the client until either side closes (or ``until`` returns)."""
    hub = _hub(websocket)
    viewer = await run_in_threadpool(hub.viewer, episode_id)
    if viewer is None:
        await _refuse(websocket, _not_found(episode_id))
        return
    hub.connected(viewer)  # before the upstream connection, whose first messages are the scene as it is
    try:
        try:
            port = await run_in_threadpool(viewer.port, layer)
            upstream = await websockets.connect(
                f"ws://127.0.0.1:{port}",
                subprotocols=websocket.scope.get("subprotocols") or None,
                max_size=None,
                compression=None,
                open_timeout=5,
            )
        except (OSError, ViewerClosedError, websockets.InvalidHandshake, TimeoutError):
            # the viewer closed meanwhile (its episode finished); the client retries and gets the replay
            await websocket.close(code=1012)
            return
        try:
            await websocket.accept(subprotocol=upstream.subprotocol)
            await _pump(websocket, upstream, viewer, until)
        finally:
            await upstream.close()
    finally:
        hub.disconnected(viewer)


async def _pump(
    websocket: WebSocket,
    upstream: websockets.ClientConnection,
    viewer: Viewer,
    until: Callable[[], Coroutine[Any, Any, None]] | None = None,
) -> None:
    async def down() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await websocket.send_bytes(message)
            else:
                await websocket.send_text(message)

    async def up() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                await upstream.send(message["bytes"])
            elif message.get("text") is not None:
                await upstream.send(message["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    if until is not None:
        tasks.append(asyncio.create_task(until()))
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(
                asyncio.CancelledError, WebSocketDisconnect, websockets.ConnectionClosed, RuntimeError, OSError
            ):
                await task
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):  # the client may be gone already
            await websocket.close(code=1012 if viewer.closed else 1000)
