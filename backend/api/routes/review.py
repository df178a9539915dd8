"""The researcher's review pages: sign-in, the episodes table, one episode, and the arm's replay from a turn.

``/review`` is one page (``frontend/review.*``); it signs the researcher in with the token and
then reads ``/api/review/...`` with the session cookie. Every route here but the sign-in is the
researcher's.
"""

from __future__ import annotations

import hmac
from importlib.resources import files
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse
from sqlalchemy.orm import Session

from askloop.backend.api.deps import EpisodeId, EpisodesDep, SessionDep, errors, found_or_404, json_body
from askloop.backend.core.auth import (
    SESSION_COOKIE,
    SESSION_TTL_S,
    ResearcherDep,
    end_review_session,
    start_review_session,
)
from askloop.backend.core.config import Settings
from askloop.backend.live3d import Live3DHub
from askloop.backend.schemas.filters import EpisodeFilters
from askloop.backend.schemas.review import (
    EpisodeTable,
    ReplayControl,
    ReplayState,
    ReviewEpisode,
    ReviewPhoto,
    SignedIn,
    SignIn,
)
from askloop.backend.services import episode_records, photos, review

router = APIRouter(tags=["review"])
PAGE = files("askloop.frontend").joinpath("review.html")


@router.get("/review", response_class=HTMLResponse, include_in_schema=False)
def review_page() -> HTMLResponse:
    """The page (its Content-Security-Policy added with every page's, ``askloop.backend.api.guards``)."""
    return HTMLResponse(PAGE.read_text(encoding="utf-8"))


# -- signing in ---------------------------------------------------------------------------------


def _over_tls(request: Request) -> bool:
    """The request came over https, directly or through a proxy that terminated TLS (``X-Forwarded-Proto``)."""
    forwarded = request.headers.get("x-forwarded-proto", "").split(",")[0].strip().lower()
    return request.url.scheme == "https" or forwarded == "https"


@router.post(
    "/api/review/session",
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 413, 415, 422, 429, 500),
)
def sign_in(body: SignIn, request: Request, response: Response, session: SessionDep) -> SignedIn:
    """Sign the researcher in: the token gets a session cookie (HttpOnly, SameSite=Strict, Secure over https). An
    address may try ``sign_in_attempts_per_minute`` times a minute (429 with Retry-After beyond)."""
    settings: Settings = request.app.state.settings
    wait_s = request.app.state.sign_ins.wait_s(request.client.host if request.client else "")
    if wait_s:
        raise HTTPException(
            429,
            f"too many sign-in attempts from this address: at most {settings.sign_in_attempts_per_minute} a minute; "
            f"try again in {wait_s} s",
            headers={"Retry-After": str(wait_s)},
        )
    if not hmac.compare_digest(body.token.encode(), settings.researcher_token.encode()):
        raise HTTPException(401, "that is not the researcher token")
    cookie, expires_at = start_review_session(session)
    response.set_cookie(
        SESSION_COOKIE,
        cookie,
        max_age=SESSION_TTL_S,
        path="/",
        httponly=True,
        samesite="strict",
        secure=_over_tls(request),
    )
    return SignedIn(expires_at=expires_at)


@router.get("/api/review/session", responses=errors(401, 422, 500))
def session_state(_researcher: ResearcherDep) -> dict[str, bool]:
    """Whether the caller is signed in as the researcher (401 if not)."""
    return {"researcher": True}


@router.delete("/api/review/session", status_code=status.HTTP_204_NO_CONTENT, responses=errors(403, 422, 500))
def sign_out(request: Request, session: SessionDep) -> Response:
    """Sign out: the session ends on the server (its cookie is refused from now on) and the cookie is cleared."""
    if cookie := request.cookies.get(SESSION_COOKIE):
        end_review_session(session, cookie)
    response = Response(status_code=status.HTTP_204_NO_CONTENT)
    response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict", secure=_over_tls(request))
    return response


# -- the episodes table -------------------------------------------------------------------------


@router.get("/api/review/episodes", responses=errors(401, 422, 500))
def episode_table(
    _researcher: ResearcherDep,
    session: SessionDep,
    filters: Annotated[EpisodeFilters, Query()],
    sort: review.Sort = "created",
    order: Literal["asc", "desc"] = "desc",
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
    cursor: Annotated[
        str | None,
        Query(
            max_length=1000,
            pattern="^[A-Za-z0-9_-]+$",
            description="Where the page starts: a page's ``next`` or ``previous`` (none: the first).",
        ),
    ] = None,
) -> EpisodeTable:
    """A page of the episodes the filters select, sorted (ties by time created, then id, in the same direction)."""
    descending = order == "desc"
    try:
        start = None if cursor is None else review.Cursor.read(cursor, sort, descending)
    except review.BadCursor as error:
        raise HTTPException(422, f"cursor: {error}") from error
    page = review.episodes_page(session, filters, sort=sort, descending=descending, limit=limit, cursor=start)
    return EpisodeTable(
        items=page.rows,
        next=None if page.next is None else page.next.token(),
        previous=None if page.previous is None else page.previous.token(),
        limit=limit,
    )


# -- one episode --------------------------------------------------------------------------------


@router.get("/api/review/episodes/{episode_id}", responses=errors(401, 404, 422, 500))
def episode_review(
    episode_id: EpisodeId, _researcher: ResearcherDep, session: SessionDep, episodes: EpisodesDep
) -> ReviewEpisode:
    """One episode as a researcher reviews it: seed and settings, and beside each question the facts and answers."""
    found = found_or_404(
        review.review_episode(session, episodes.resolve(session, episode_id)), f"no episode {episode_id}"
    )
    episode = found.episode
    return ReviewEpisode(
        id=episode.public_id,
        env=episode.env,
        seed=episode.seed,
        task=episode.task,
        observation=episode.observation,
        config=episode.config,
        answerer=episode.answerer,
        agent=episode.agent,
        status=episode.status,
        outcome=episode.outcome,
        total_reward=episode.total_reward,
        created_at=episode.created_at,
        ended_at=episode.ended_at,
        turns=found.turns,
        pending_question=found.pending,
        pending_text=found.pending_text,
        photos=_photos(session, found),
        llm_turns=episode_records.turns_with_llm_calls(session, episode.id),
    )


def _photos(session: Session, found: review.ReviewEpisode) -> list[ReviewPhoto]:
    episode = found.episode
    typed = {-1: episode.observation} | {turn.index: turn.reply for turn in found.turns}
    return [
        ReviewPhoto(index=index, url=photos.photo_url(episode.public_id, index), caption=typed.get(index, ""))
        for index in episode_records.photo_indexes(session, episode.id)
    ]


@router.get("/api/review/episodes/{episode_id}/replay", responses=errors(401, 404, 409, 422, 500))
async def replay_state(episode_id: EpisodeId, request: Request, _researcher: ResearcherDep) -> ReplayState:
    """Where a finished arm episode's 3D replay (``/viser/{id}/``) is: its turn, and whether it plays."""
    return await run_in_threadpool(_control_replay, request, episode_id, ReplayControl())


@router.post(
    "/api/review/episodes/{episode_id}/replay",
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 404, 409, 413, 415, 422, 500),
)
async def control_replay(
    episode_id: EpisodeId, body: ReplayControl, request: Request, _researcher: ResearcherDep
) -> ReplayState:
    """Jump a finished arm episode's 3D replay to a turn, pause it or play it on, for every watcher; it stops at the end."""
    return await run_in_threadpool(_control_replay, request, episode_id, body)


def _control_replay(request: Request, episode_id: str, body: ReplayControl) -> ReplayState:
    hub: Live3DHub = request.app.state.live3d
    with request.app.state.session_factory() as session:
        player = hub.replay_player(request.app.state.episodes.resolve(session, episode_id))
    if player is None:
        raise HTTPException(404, f"episode {episode_id} has no 3D replay (no such arm episode)")
    turns = player.state().turns
    if body.turn is not None and body.turn >= turns:
        raise HTTPException(422, f"turn: episode {episode_id} has {turns} turns, from 0 to {turns - 1}")
    if body.turn is not None:
        player.seek(body.turn)
    if body.playing is False:
        player.pause()
    elif body.playing:
        player.play()
    state = player.state()
    return ReplayState(turn=state.turn, turns=state.turns, playing=state.playing, ended=state.ended)
