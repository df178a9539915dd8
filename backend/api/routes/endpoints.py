"""The model endpoints the server may call for evaluators, registered by the researcher; evaluators list their names."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, status

from askloop.agents.endpoint import EndpointName
from askloop.backend.api.deps import SessionDep, errors, found_or_404, json_body
from askloop.backend.core.auth import EvaluatorDep, ResearcherDep
from askloop.backend.schemas.endpoints import EndpointCreate, EndpointNamed, EndpointPublic
from askloop.backend.services import endpoints

router = APIRouter(prefix="/api/endpoints", tags=["endpoints"])
Name = Annotated[EndpointName, Path(description="The endpoint's name.")]


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    dependencies=[Depends(json_body)],
    responses=errors(400, 401, 403, 409, 413, 415, 422, 500),
)
def register_endpoint(_caller: ResearcherDep, body: EndpointCreate, session: SessionDep) -> EndpointPublic:
    """Register a model endpoint by name: evaluators' runs, LLM human models and captioners may then name it
    (``"endpoint": NAME``), and the server calls no other for them (researcher only)."""
    return EndpointPublic.model_validate(endpoints.register(session, body))


@router.get("", response_model=list[EndpointPublic] | list[EndpointNamed], responses=errors(401, 422, 500))
def list_endpoints(caller: EvaluatorDep, session: SessionDep) -> list[EndpointPublic] | list[EndpointNamed]:
    """Every registered model endpoint: for the researcher all of it; for an evaluator its name and model, the names
    its requests may give (``"endpoint": NAME``), and not its address, which would tell it about the server's
    network."""
    rows = endpoints.all_endpoints(session)
    if caller.researcher:
        return [EndpointPublic.model_validate(row) for row in rows]
    return [EndpointNamed.model_validate(row) for row in rows]


@router.delete("/{name}", responses=errors(401, 403, 404, 422, 500))
def remove_endpoint(_caller: ResearcherDep, name: Name, session: SessionDep) -> EndpointPublic:
    """Remove a registered endpoint: no new request may name it; runs started with it keep it (researcher only)."""
    return EndpointPublic.model_validate(
        found_or_404(endpoints.remove(session, name), f"no endpoint is named {name!r}")
    )
