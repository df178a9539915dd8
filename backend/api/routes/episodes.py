"""Episodes over REST: create, step, read, list (an evaluator sees only its own, as its agent saw them)."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, HTTPException, Path, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool

from askloop.backend.api.deps import (
    EpisodeId,
    EpisodesDep,
    IdempotencyDep,
    IdempotencyKey,
    SessionDep,
    SessionFactoryDep,
    SettingsDep,
    errors,
    found_or_404,
    json_body,
    stored_response,
)
from askloop.backend.api.routes.questions import PENDING_ANSWERS, DeskDep, QuestionPending, Wait, answer_or_pending
from askloop.backend.core.auth import EvaluatorDep, Principal, ResearcherDep, refuse_key_variables
from askloop.backend.models import Episode
from askloop.backend.schemas.episodes import (
    EpisodeCreated,
    EpisodePage,
    EpisodePublic,
    EpisodeSummary,
    StepRequest,
    StepResult,
    TurnPublic,
)
from askloop.backend.schemas.llm_calls import LLMCallPublic, TurnLLMCalls
from askloop.backend.schemas.worlds import EpisodeCreate
from askloop.backend.services import endpoints, episode_records, quotas
from askloop.backend.services.answer_types import PendingQuestion
from askloop.backend.services.idempotency import Reply, RequestKey, request_key
from askloop.backend.services.questions import QuestionDesk
from askloop.backend.services.steps import EvaluatorStep, StepTaker

router = APIRouter(prefix="/api/episodes", tags=["episodes"])


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=EpisodeCreated,
    dependencies=[Depends(json_body)],
    responses={
        **errors(400, 401, 403, 409, 413, 415, 422, 429, 500),
        202: {"model": QuestionPending, "description": "An open episode waiting for a volunteer's first look."},
    },
)
async def create_episode(
    caller: EvaluatorDep,
    body: Annotated[EpisodeCreate, Body()],
    sessions: SessionFactoryDep,
    episodes: EpisodesDep,
    desk: DeskDep,
    idempotency: IdempotencyDep,
    settings: SettingsDep,
    idempotency_key: IdempotencyKey = None,
    wait: Wait = 30.0,
) -> Response:
    """Start an episode and return its first observation.

    Evaluator or researcher; an evaluator's episode is its own (no other evaluator reads it). An open episode's first
    observation is what a volunteer sees: this waits up to ``wait`` seconds for it, else answers 202 with the
    ``episode_id`` and the ``question_id`` to wait on (``GET /api/questions/{question_id}``). With an
    ``Idempotency-Key``, a retry gets this reply again (an open episode's look as it stands), never a second episode.
    """
    refuse_key_variables(caller, body)
    endpoints.refuse_direct_endpoints(caller, body)
    request = request_key(caller.key_id, idempotency_key, "POST", "/api/episodes", body)

    def created_of(episode: Episode, info: dict[str, Any]) -> EpisodeCreated:
        return EpisodeCreated(
            id=episode.public_id,
            env=episode.env,
            seed=visible_seed(episode, caller),
            task=episode.task,
            observation=episode.observation,
            admissible_commands=info.get("admissible_commands", []),
        )

    def create() -> tuple[EpisodeCreated, int, int | None]:
        with sessions() as session:
            quotas.check_new_episode(session, settings, caller.key_id, body.env, hold=False)
            episode, info = episodes.create(
                session,
                endpoints.resolved(session, body),
                owner_key_id=caller.key_id,
                reply=None if request is None else partial(created_reply, request, created_of),
                guard=lambda session: quotas.check_new_episode(session, settings, caller.key_id, body.env),
            )
            look = episode_records.pending_question_id(session, episode.id) if episode.env == "open" else None
            return created_of(episode, info), episode.id, look

    async def carried_out() -> Response:
        created, row_id, look = await run_in_threadpool(create)
        if look is None:
            return Response(created.model_dump_json(), status_code=201, media_type="application/json")
        desk.announce([row_id], asked=True)
        desk.poke()
        return await answer_or_pending(desk, look, wait, answered=201, just_asked=True)

    return await idempotency.once(request, carried_out, partial(replayed, desk, wait=wait, answered=201))


def created_reply(
    request: RequestKey,
    created_of: Callable[[Episode, dict[str, Any]], EpisodeCreated],
    episode: Episode,
    info: dict[str, Any],
    look: int | None,
) -> Reply:
    """A new episode's reply to store: 201 with it, or for an open episode the pending look (202)."""
    if look is not None:
        return Reply(request, 202, question_id=look)
    return Reply(request, 201, created_of(episode, info).model_dump_json())


async def replayed(desk: QuestionDesk, reply: Reply, *, wait: float, answered: int = 200) -> Response:
    """A stored reply sent again; one that reports a volunteer's question, the question as it stands now."""
    if reply.question_id is None:
        return stored_response(reply)
    response = await answer_or_pending(desk, reply.question_id, wait, answered=answered)
    response.headers["Idempotent-Replayed"] = "true"
    return response


async def get_steps(request: Request) -> StepTaker:
    return request.app.state.steps


StepsDep = Annotated[StepTaker, Depends(get_steps)]


@router.post(
    "/{episode_id}/steps",
    response_model=StepResult,
    dependencies=[Depends(json_body)],
    responses={**errors(400, 401, 404, 413, 415, 422, 500, 502), **PENDING_ANSWERS},
)
async def step_episode(
    caller: EvaluatorDep,
    episode_id: EpisodeId,
    body: StepRequest,
    steps: StepsDep,
    desk: DeskDep,
    idempotency: IdempotencyDep,
    idempotency_key: IdempotencyKey = None,
    wait: Wait = 30.0,
) -> Response:
    """Take one turn of one's own episode (evaluator or researcher); it is stored before this returns.

    A question in a volunteer-answered episode waits up to ``wait`` seconds for its answer (200 with it as the
    observation), else answers 202 with the ``question_id`` to wait on (``GET /api/questions/{question_id}``).
    ``llm_calls`` (the agent's model calls behind ``text``) are stored with the turn. When the LLM human
    model's endpoint fails, the answer is 502 and nothing is stored: send the step again. With an
    ``Idempotency-Key``, its reply is stored with the turn: a retry gets it again (a question's, as it stands), never
    a second turn.
    """
    request = request_key(caller.key_id, idempotency_key, "POST", f"/api/episodes/{episode_id}/steps", body)

    async def carried_out() -> Response:
        # The hot path: one hop to a worker thread for the whole step (a sync route with a session dependency takes
        # three), shared with the quick steps that come with it, and the result serialized once (a validated model).
        step = EvaluatorStep(caller.key_id, episode_id, body.text, body.llm_calls, request)
        result, ended = await steps.take(step)
        if ended is not None:  # an open episode's last turn was the agent's own: its holder is told it is over
            await desk.tell([ended])
        if isinstance(result, PendingQuestion):
            desk.poke()
            return await answer_or_pending(desk, result.question_id, wait, just_asked=True)
        return Response(result.model_dump_json(), media_type="application/json")

    return await idempotency.once(request, carried_out, partial(replayed, desk, wait=wait))


@router.get("/{episode_id}", responses=errors(401, 404, 422, 500))
def read_episode(
    caller: EvaluatorDep, episode_id: EpisodeId, session: SessionDep, episodes: EpisodesDep
) -> EpisodePublic:
    """The episode with every turn in order: for its evaluator as the agent saw it; for researchers all of it."""
    episode = episodes.get(session, episodes.resolve(session, episode_id, caller.key_id))
    return public_episode(episode, caller)


@router.get("/{episode_id}/turns/{index}/llm", responses=errors(401, 404, 422, 500))
def read_turn_llm_calls(
    episode_id: EpisodeId,
    index: Annotated[int, Path(ge=0, le=2**31 - 1, description="The turn's index, from 0.")],
    session: SessionDep,
    episodes: EpisodesDep,
    _researcher: ResearcherDep,
) -> TurnLLMCalls:
    """The model calls behind a turn: the exact prompts and replies, tokens in and out, latency and retries."""
    calls = found_or_404(
        episode_records.llm_calls_of_turn(session, episodes.resolve(session, episode_id), index),
        f"episode {episode_id} has no turn {index}",
    )
    return TurnLLMCalls(
        index=index,
        calls=[LLMCallPublic.model_validate(call) for call in calls],
        tokens_in=sum(call.tokens_in or 0 for call in calls),
        tokens_out=sum(call.tokens_out or 0 for call in calls),
        latency_s=sum(call.latency_s for call in calls),
        retries=sum(call.retries for call in calls),
    )


TurnIndex = Annotated[int, Path(ge=-1, le=2**31 - 1, description="The turn's index; -1 for the first observation.")]


@router.get(
    "/{episode_id}/turns/{index}/photo",
    response_class=Response,
    responses={
        200: {"description": "The photo, as sent.", "content": {"image/jpeg": {}, "image/png": {}}},
        **errors(401, 404, 422, 500),
    },
)
def read_photo(
    caller: EvaluatorDep, episode_id: EpisodeId, index: TurnIndex, session: SessionDep, episodes: EpisodesDep
) -> Response:
    """The photo a volunteer sent with the observation of this turn of one's own open episode."""
    photos = episode_records.photos_of_turn(session, episodes.resolve(session, episode_id, caller.key_id), index)
    if not photos:
        raise HTTPException(404, f"turn {index} of episode {episode_id} has no photo")
    photo = photos[-1]
    return Response(photo.data, media_type=photo.media_type, headers={"Cache-Control": "private, max-age=3600"})


@router.get("", responses=errors(401, 422, 500))
def list_episodes(
    caller: EvaluatorDep,
    session: SessionDep,
    episodes: EpisodesDep,
    env: Literal["alfworld", "arm", "open"] | None = None,
    status: Literal["running", "finished"] | None = None,
    agent: Annotated[str | None, Query(max_length=64, description="Only the episodes of this agent.")] = None,
    run: Annotated[str | None, Query(max_length=32, description="Only the episodes of this evaluation run.")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
) -> EpisodePage:
    """A page of episodes, newest first: an evaluator's own, or for researchers everyone's."""
    items, total = episodes.page(
        session,
        env=env,
        status=status,
        agent=agent,
        run_id=run,
        owner_key_id=caller.key_id,
        limit=limit,
        offset=offset,
    )
    return EpisodePage(items=[summary(e, caller) for e in items], total=total, limit=limit, offset=offset)


def visible_seed(episode: Episode, caller: Principal) -> int | None:
    """The seed, unless the server chose it and the caller is not a researcher: with it, the hidden facts are rebuilt."""
    return episode.seed if caller.researcher or episode.seed_chosen else None


def summary(episode: Episode, caller: Principal) -> EpisodeSummary:
    return EpisodeSummary.model_validate(episode).model_copy(update={"seed": visible_seed(episode, caller)})


def public_episode(episode: Episode, caller: Principal) -> EpisodePublic:
    turns = [TurnPublic.model_validate(t) for t in episode.turns]
    if not caller.researcher:
        turns = [turn.model_copy(update={"facts": None}) for turn in turns]
    return EpisodePublic(
        **summary(episode, caller).model_dump(),
        observation=episode.observation,
        settings=episode.public_settings if caller.researcher else endpoints.unaddressed(episode.public_settings),
        config=episode.config if caller.researcher else None,
        agent_config=episode.agent_config if caller.researcher else endpoints.unaddressed(episode.agent_config),
        task_type=episode.task_type,
        turns=turns,
    )
