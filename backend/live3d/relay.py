"""The 3D view through the API's own port: ``/viser/{episode_id}/`` relayed to the episode's viser server.

* ``GET /viser/{id}/`` (and any file under it): viser's built web client (one ``index.html``), served from the
  viser package itself: opening the page starts nothing.
* ``WS /viser/{id}``: the websocket the client opens (viser's client connects to its page URL
  without the trailing slash); frames are relayed both ways, unchanged, to the layer's viser server, which
  runs only while someone watches that layer (``hub``, ``viewer``).
* ``/viser/{id}/researcher/`` and ``WS /viser/{id}/researcher``: the same for the researcher
  layer, which marks the privileged target.
* ``/viser/{id}/volunteer/?offer=...`` and ``WS /viser/{id}/volunteer``: the researcher layer (the target
  highlighted) for the volunteer who holds a question of that episode, and only while they hold it. The
  capability is per offer (``volunteer_view_url``: the offer's id, signed); the page request with it sets the
  ``askloop_view`` cookie (path ``/viser/{id}/volunteer``) for the client's websocket, which is closed when the
  lease ends. Without a valid capability: 401; with one whose lease has ended, or for another episode: 403.
* ``GET /api/live3d/{id}``: what the hub holds for the episode (mode, layers running, connections; never a port).

The public layer is for the episode's evaluator and researchers, the researcher layer for
researchers (``askloop.backend.core.auth``): a token as ``Authorization: Bearer``, as ``?token=``,
the review pages' researcher session cookie (the replay embedded in ``/review``), or the cookie
that a page request with a valid token sets (``askloop_viewer`` or
``askloop_researcher``: the evaluator key's id and an HMAC of it, the layer and the episode made with the
researcher token, HttpOnly, path ``/viser/{id}``), since the client's websocket URL drops the page's query
string. Without it: 401 (403 for an evaluator on the researcher layer), and no byte of the view is sent.
A revoked key's cookie is refused, and the sockets it opened close within a second of the revocation
(``services.key_revocation``). A researcher who comes by the review session gets no cookie of the view's own: the
session's cookie stands for them, and their sockets close within a second of signing out.

An id with no arm episode behind it (or another evaluator's) gets a 404 JSON answer (a
websocket is refused with 404).

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gzip
import hmac
import logging
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import viser
import websockets
from fastapi import APIRouter, Depends, HTTPException, Request, WebSocket
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, RedirectResponse, Response
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocketDisconnect

from askloop.backend.api.deps import EpisodeId, errors
from askloop.backend.core.auth import (
    EVALUATOR_SCHEME,
    RESEARCHER_SCHEME,
    EvaluatorDep,
    bearer_token,
    caller,
    is_researcher,
    key_stands,
    signed,
)
from askloop.backend.core.config import Settings
from askloop.backend.live3d.bridge import Layer
from askloop.backend.live3d.hub import Live3DHub
from askloop.backend.live3d.viewer import Viewer, ViewerClosedError
from askloop.backend.services import volunteers
from askloop.backend.services.episode_errors import EpisodeNotFoundError
from askloop.backend.services.key_revocation import until_revoked
from askloop.backend.services.question_routing import ScopedView

COOKIES: dict[Layer, str] = {"public": "askloop_viewer", "researcher": "askloop_researcher"}
VIEW_COOKIE = "askloop_view"
LEASE_CHECK_S = 1.0
CLIENT_BUILD = Path(viser.__file__).parent / "client" / "build"
MIME_TYPES = {".html": "text/html; charset=utf-8", ".js": "application/javascript", ".css": "text/css; charset=utf-8"}
log = logging.getLogger("askloop.live3d")

router = APIRouter(tags=["live3d"])


def _hub(connection: Request | WebSocket) -> Live3DHub:
    return connection.app.state.live3d


def _cookie_value(connection: HTTPConnection, layer: Layer, public_id: str, key_id: int | None) -> str:
    holder = "researcher" if key_id is None else str(key_id)
    credential = "the researcher token" if key_id is None else f"key {key_id}"
    return f"{holder}.{signed(connection.app.state.settings, f'askloop viser {layer} layer of episode {public_id} for {credential}')}"


def _cookie_holder(connection: HTTPConnection, layer: Layer, public_id: str) -> tuple[bool, int | None]:
    """Whether the layer's cookie is one this server made for this episode, and for which key (None: the researcher)."""
    cookie = connection.cookies.get(COOKIES[layer], "")
    holder = cookie.partition(".")[0]
    key_id = int(holder) if holder.isdigit() else None
    if key_id is None and holder != "researcher":
        return False, None
    return hmac.compare_digest(cookie, _cookie_value(connection, layer, public_id, key_id)), key_id


async def _row_id(connection: HTTPConnection, public_id: str, owner_key_id: int | None) -> int:
    def resolve() -> int:
        with connection.app.state.session_factory() as session:
            row_id: int = connection.app.state.episodes.resolve(session, public_id, owner_key_id)
            return row_id

    return await run_in_threadpool(resolve)


@dataclass(frozen=True)
class _Access:
    """Who may see a layer of an episode's view: the episode's row id, the evaluator key (None: the researcher), and
    whether the researcher came by the review session's cookie (which then stands for them: no cookie of the view's
    own is set, and their sockets close when the session ends)."""

    row_id: int
    key_id: int | None
    by_review_session: bool = False


async def _access(connection: HTTPConnection, public_id: str, layer: Layer) -> _Access | JSONResponse:
    """The episode and the caller's key if the caller may see this layer of its view, else the answer refusing it."""
    valid_cookie, key_id = _cookie_holder(connection, layer, public_id)
    token = connection.query_params.get("token")
    if valid_cookie and key_id is not None and not await run_in_threadpool(_key_stands, connection, key_id):
        if token is None and bearer_token(connection) is None:  # with a new key, the page sets a new cookie
            return _error(
                401, "this API key was revoked; ask the researcher for a new one", {"WWW-Authenticate": "Bearer"}
            )
        valid_cookie = False
    by_review_session = False
    if not valid_cookie:
        try:
            principal = await caller(connection, token)
        except HTTPException as error:
            return _error(error.status_code, str(error.detail), {"WWW-Authenticate": "Bearer"})
        if layer == "researcher" and not principal.researcher:
            return _error(403, "the researcher view needs the researcher token, not an evaluator API key")
        key_id = principal.key_id
        by_review_session = principal.researcher and token is None and bearer_token(connection) is None
    try:
        return _Access(await _row_id(connection, public_id, key_id), key_id, by_review_session)
    except EpisodeNotFoundError:
        return _not_found(public_id)


def _key_stands(connection: HTTPConnection, key_id: int) -> bool:
    with connection.app.state.session_factory() as session:
        return key_stands(session, key_id)


def _error(status: int, detail: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(status_code=status, content={"detail": detail, "errors": []}, headers=headers)


def _not_found(episode_id: str) -> JSONResponse:
    return _error(404, f"episode {episode_id} has no 3D view (no such arm episode)")


# -- the volunteer's view: the target highlighted, for the holder of a question's lease ---------------


def _offer_signature(settings: Settings, offer_id: int) -> str:
    return signed(settings, f"askloop volunteer view of offer {offer_id}")


def volunteer_view_url(settings: Settings) -> ScopedView:
    """For the question desk: an arm question's holder gets the URL of its highlighted view, signed for their offer."""

    def view(env: str, episode_id: str, offer_id: int) -> str | None:
        if env != "arm":
            return None
        return f"/viser/{episode_id}/volunteer/?offer={offer_id}.{_offer_signature(settings, offer_id)}"

    return view


def _capability(connection: HTTPConnection) -> str | None:
    return connection.query_params.get("offer") or connection.cookies.get(VIEW_COOKIE)


async def _volunteer_access(connection: HTTPConnection, public_id: str) -> tuple[int, int] | JSONResponse:
    """The episode's row id and the offer's id if the capability is a valid signature of an offer of this episode that
    is still held; else the refusal."""
    offer, _, signature = (_capability(connection) or "").partition(".")
    settings: Settings = connection.app.state.settings
    if not offer.isdigit() or not hmac.compare_digest(signature, _offer_signature(settings, int(offer))):
        return _error(401, "this view is for the volunteer a question is offered to (its link carries ?offer=)")
    try:
        row_id = await _row_id(connection, public_id, None)
    except EpisodeNotFoundError:
        return _not_found(public_id)
    if await _held_episode(connection, int(offer)) != row_id:
        return _error(403, "this view was for a question you no longer hold (or another episode)")
    return row_id, int(offer)


async def _held_episode(connection: HTTPConnection, offer_id: int) -> int | None:
    def read() -> int | None:
        with connection.app.state.session_factory() as session:
            return volunteers.held_offer_episode(session, offer_id)

    return await run_in_threadpool(read)


@router.get("/viser/{episode_id}/volunteer", include_in_schema=False)
async def volunteer_page_redirect(episode_id: EpisodeId, request: Request) -> Response:
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viser/{episode_id}/volunteer/{query}", status_code=307)


@router.get("/api/live3d/{episode_id}", responses=errors(401, 404, 422, 500))
async def live3d_status(caller: EvaluatorDep, episode_id: EpisodeId, request: Request) -> dict[str, Any]:
    """What the 3D hub holds for one's own episode (evaluator or researcher): its viewer's mode, public port and
    connections."""
    return _hub(request).status(await _row_id(request, episode_id, caller.key_id)) | {"episode_id": episode_id}


async def _page(request: Request, episode_id: str, path: str, layer: Layer) -> Response:
    access = await _access(request, episode_id, layer)
    if isinstance(access, JSONResponse):
        return access
    response = await _client_file(request, access.row_id, episode_id, path)
    if access.by_review_session:  # the session's cookie reaches the view's socket, and ends with the session
        return response
    cookie = _cookie_value(request, layer, episode_id, access.key_id)
    if response.status_code == 200 and request.cookies.get(COOKIES[layer]) != cookie:
        response.set_cookie(COOKIES[layer], cookie, path=f"/viser/{episode_id}", httponly=True, samesite="strict")
    return response


async def _client_file(request: Request, row_id: int, episode_id: str, path: str) -> Response:
    """A file of viser's web client, for an arm episode's view (no viewer is started: only its websocket does)."""
    if not await run_in_threadpool(_hub(request).has_view, row_id):
        return _not_found(episode_id)
    found = _client_files().get(path or "index.html")
    if found is None:
        return _error(404, f"the 3D view has no file {path!r}")
    media_type, plain, compressed = found
    if "gzip" in request.headers.get("accept-encoding", ""):
        return Response(compressed, media_type=media_type, headers={"content-encoding": "gzip"})
    return Response(plain, media_type=media_type)


@functools.cache
def _client_files() -> dict[str, tuple[str, bytes, bytes]]:
    """Every file of viser's built client by its path: its media type, its bytes and their gzip."""
    files = {}
    for file in CLIENT_BUILD.rglob("*"):
        if file.is_file():
            data = file.read_bytes()
            media_type = MIME_TYPES.get(file.suffix, "application/octet-stream")
            files[file.relative_to(CLIENT_BUILD).as_posix()] = (media_type, data, gzip.compress(data))
    return files


@router.get("/viser/{episode_id}", include_in_schema=False)
async def viewer_page_redirect(episode_id: EpisodeId, request: Request) -> Response:
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viser/{episode_id}/{query}", status_code=307)


@router.get("/viser/{episode_id}/researcher", include_in_schema=False)
async def researcher_page_redirect(episode_id: EpisodeId, request: Request) -> Response:
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viser/{episode_id}/researcher/{query}", status_code=307)


_PAGE: dict[int | str, dict[str, Any]] = {200: {"description": "A file of viser's web client.", "content": {"*/*": {}}}}


@router.get(
    "/viser/{episode_id}/researcher/{path:path}",
    dependencies=[Depends(RESEARCHER_SCHEME)],  # states the role; checked by _access, which takes ?token= too
    responses={**_PAGE, **errors(401, 403, 404, 422, 500, 503)},
)
async def researcher_page(episode_id: EpisodeId, path: str, request: Request) -> Response:
    """The researcher layer of an episode's 3D view (researcher only)."""
    return await _page(request, episode_id, path, "researcher")


@router.get(
    "/viser/{episode_id}/volunteer/{path:path}",
    responses={**_PAGE, **errors(401, 403, 404, 422, 500, 503)},
)
async def volunteer_view_page(episode_id: EpisodeId, path: str, request: Request) -> Response:
    """The 3D view with the target highlighted, for the volunteer holding a question of this episode (``?offer=``)."""
    access = await _volunteer_access(request, episode_id)
    if isinstance(access, JSONResponse):
        return access
    response = await _client_file(request, access[0], episode_id, path)
    if response.status_code == 200 and (capability := request.query_params.get("offer")):
        path_scope = f"/viser/{episode_id}/volunteer"
        response.set_cookie(VIEW_COOKIE, capability, path=path_scope, httponly=True, samesite="strict")
    return response


@router.get(
    "/viser/{episode_id}/{path:path}",
    dependencies=[Depends(EVALUATOR_SCHEME)],
    responses={**_PAGE, **errors(401, 404, 422, 500, 503)},
)
async def viewer_page(episode_id: EpisodeId, path: str, request: Request) -> Response:
    """One's own episode's live 3D view (or the replay of a finished one), viser's web client (evaluator or
    researcher)."""
    return await _page(request, episode_id, path, "public")


@router.websocket("/viser/{episode_id}/researcher")
async def researcher_socket(websocket: WebSocket, episode_id: EpisodeId) -> None:
    await _relay(websocket, episode_id, "researcher")


@router.websocket("/viser/{episode_id}/volunteer")
async def volunteer_view_socket(websocket: WebSocket, episode_id: EpisodeId) -> None:
    access = await _volunteer_access(websocket, episode_id)
    if isinstance(access, JSONResponse):
        await _refuse(websocket, access)
        return
    row_id, offer_id = access

    async def lease_ended() -> None:
        while await _held_episode(websocket, offer_id) == row_id:
            await asyncio.sleep(LEASE_CHECK_S)

    await _relay_to(websocket, row_id, episode_id, "researcher", until=lease_ended)


@router.websocket("/viser/{episode_id}")
async def viewer_socket(websocket: WebSocket, episode_id: EpisodeId) -> None:
    await _relay(websocket, episode_id, "public")


async def _refuse(websocket: WebSocket, response: JSONResponse) -> None:
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        await websocket.send_denial_response(response)
    else:
        await websocket.close(code=1008)


async def _relay(websocket: WebSocket, episode_id: str, layer: Layer) -> None:
    access = await _access(websocket, episode_id, layer)
    if isinstance(access, JSONResponse):
        await _refuse(websocket, access)
        return
    key_id = access.key_id
    if access.by_review_session:

        async def signed_out() -> None:
            while await run_in_threadpool(is_researcher, websocket):
                await asyncio.sleep(LEASE_CHECK_S)

        await _relay_to(websocket, access.row_id, episode_id, layer, until=signed_out)
        return
    if key_id is None:
        await _relay_to(websocket, access.row_id, episode_id, layer)
        return
    notifier, sessions = websocket.app.state.notifier, websocket.app.state.session_factory
    await _relay_to(
        websocket, access.row_id, episode_id, layer, until=lambda: until_revoked(notifier, sessions, key_id)
    )


async def _relay_to(
    websocket: WebSocket,
    row_id: int,
    episode_id: str,
    layer: Layer,
    until: Callable[[], Coroutine[Any, Any, None]] | None = None,
) -> None:
    """Relay the layer's socket to the client until either side closes (or ``until`` returns)."""
    viewer = await run_in_threadpool(_hub(websocket).viewer, row_id)
    if viewer is None:
        await _refuse(websocket, _not_found(episode_id))
        return
    try:
        viewer.watch(layer)  # quick, and undone in ``finally`` even if this task is cancelled
    except ViewerClosedError:  # it closed meanwhile (its episode finished): the client retries and gets the replay
        await websocket.close(code=1012)
        return
    try:
        try:
            # The layer's server starts (or is kept at the latest pose) before its first messages.
            port = await run_in_threadpool(viewer.port, layer)
            upstream = await websockets.connect(
                f"ws://127.0.0.1:{port}",
                subprotocols=websocket.scope.get("subprotocols") or None,
                max_size=None,
                compression=None,
                open_timeout=5,
            )
        except (OSError, ViewerClosedError, websockets.InvalidHandshake, TimeoutError):
            await websocket.close(code=1012)
            return
        try:
            await websocket.accept(subprotocol=upstream.subprotocol)
            await _pump(websocket, upstream, viewer, until)
        finally:
            await upstream.close()
    finally:
        viewer.unwatch(layer)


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
