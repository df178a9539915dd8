"""Evaluation runs over REST: start one, follow its progress, cancel it, read its results."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Path, Request, Response, status
from sqlalchemy.orm import Session

from askloop.backend.api.deps import (
    IdempotencyDep,
    IdempotencyKey,
    SessionDep,
    SettingsDep,
    errors,
    json_body,
    stored_response,
)
from askloop.backend.core.auth import EvaluatorDep, Principal, refuse_key_variables
from askloop.backend.models import Run
from askloop.backend.schemas.runs import RunCreate, RunCreated, RunPublic
from askloop.backend.services import endpoints, quotas, runs
from askloop.backend.services.idempotency import request_key

router = APIRouter(prefix="/api/runs", tags=["runs"])
RunId = Annotated[str, Path(min_length=1, max_length=32, pattern="^[0-9a-zA-Z_-]+$", description="The run's id.")]


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=RunCreated,
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 403, 409, 413, 415, 422, 429, 500),
)
def create_run(
    caller: EvaluatorDep,
    body: Annotated[RunCreate, Body()],
    session: SessionDep,
    request: Request,
    idempotency: IdempotencyDep,
    settings: SettingsDep,
    idempotency_key: IdempotencyKey = None,
) -> Response:
    """Start a run: the agent on every room under every seed; its episodes are played by the workers.

    Evaluator or researcher; an evaluator's run and its episodes are its own. With an ``Idempotency-Key``, a retry gets
    this reply again, never a second run."""
    refuse_key_variables(caller, body)
    endpoints.refuse_direct_endpoints(caller, body)
    key = request_key(caller.key_id, idempotency_key, "POST", "/api/runs", body)

    def start() -> Response:
        quotas.check_new_run(session, settings, caller.key_id, len(body.room_list()) * len(body.seeds))
        run = runs.create(session, endpoints.resolved(session, body), owner_key_id=caller.key_id, request=key)
        worker = request.app.state.run_worker
        if worker is not None:
            worker.poke()
        return Response(runs.created(run).model_dump_json(), status_code=202, media_type="application/json")

    return idempotency.once_in_thread(key, start, stored_response)


@router.get("/{run_id}", responses=errors(401, 404, 422, 500))
def read_run(caller: EvaluatorDep, run_id: RunId, session: SessionDep) -> RunPublic:
    """The run: its status (queued, running, done, failed, cancelled), progress, and its results once it has ended."""
    return _public(caller, session, runs.get(session, run_id, caller.key_id))


@router.post("/{run_id}/cancel", responses=errors(401, 404, 409, 422, 500))
def cancel_run(caller: EvaluatorDep, run_id: RunId, session: SessionDep, request: Request) -> RunPublic:
    """Cancel the run: nothing more is claimed, the episodes in play stop at their next turn, and the questions they
    wait on are withdrawn from the volunteers holding them at once (they are free for other work)."""
    runs.get(session, run_id, caller.key_id)  # another evaluator's run is not found
    run = runs.cancel(session, run_id)
    request.app.state.notifier.publish("questions")  # every process's desk ends its offers of them
    return _public(caller, session, run)


@router.post("/{run_id}/pause", responses=errors(401, 404, 409, 422, 500))
def pause_run(caller: EvaluatorDep, run_id: RunId, session: SessionDep) -> RunPublic:
    """Pause the run: it starts no new episode; episodes waiting for people wait on, and their answers still count."""
    runs.get(session, run_id, caller.key_id)
    return _public(caller, session, runs.pause(session, run_id))


@router.post("/{run_id}/resume", responses=errors(401, 404, 409, 422, 429, 500))
def resume_run(
    caller: EvaluatorDep, run_id: RunId, session: SessionDep, request: Request, settings: SettingsDep
) -> RunPublic:
    """Play a paused run again, or a failed or cancelled one: its unfinished episodes are played again, its finished
    ones kept (a run that is done, or still playing, is a 409). A failed or cancelled run counts in the key's quotas
    again, as a new run would (over one: a 429)."""
    runs.get(session, run_id, caller.key_id)
    run = runs.resume(
        session, run_id, lambda episodes: quotas.check_new_run(session, settings, caller.key_id, episodes)
    )
    if (worker := request.app.state.run_worker) is not None:
        worker.poke()
    return _public(caller, session, run)


def _public(caller: Principal, session: Session, run: Run) -> RunPublic:
    """The run as ``caller`` reads it: an evaluator is not told where its model endpoints are, or how one failed."""
    public = runs.public(session, run)
    if caller.researcher:
        return public
    return public.model_copy(
        update={"error": endpoints.told(public.error), "agent": endpoints.unaddressed(public.agent)}
    )


@router.get("/{run_id}/results", responses=errors(401, 404, 422, 500))
def run_results(caller: EvaluatorDep, run_id: RunId, session: SessionDep) -> dict[str, Any]:
    """The run's results over the episodes played so far."""
    runs.get(session, run_id, caller.key_id)
    return runs.results(session, run_id)
