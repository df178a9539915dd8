"""The model endpoints a researcher registers, and the requests that name them.

The server calls a model for an evaluator only on a registered endpoint: a request names one by
``"endpoint": NAME`` in ``answerer_llm``, in a run's ``agent`` or in its ``agent.captioner``, and
``resolved`` puts the endpoint's ``base_url``, ``model`` and ``api_key_env`` in its place before
anything is built or stored (a run keeps the endpoint as it was when it started). Only the researcher
gives a ``base_url`` there directly (``refuse_direct_endpoints``).
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from askloop.backend.core.auth import Principal
from askloop.backend.models import ModelEndpoint
from askloop.backend.schemas.endpoints import EndpointCreate
from askloop.backend.schemas.runs import AgentSpec
from askloop.backend.schemas.worlds import AnswererLLM, NamedAnswererLLM
from askloop.backend.store import endpoints as endpoint_store
from askloop.sim.errors import AskloopError

ENDPOINT_FIELDS = ("base_url", "model", "api_key_env")
ENDPOINT_FAILURES = ("LLMCallError", "LLMRefusedError", "LikelihoodUnsupportedError")
"""``agents.llm_calls``' errors of an endpoint that failed, as a run's episode's error names them."""
EPISODE_FAILED = "an episode failed: "
Body = TypeVar("Body", bound=BaseModel)


class UnknownEndpointError(AskloopError, LookupError):
    status = 422

    def __init__(self, where: str, name: str) -> None:
        super().__init__(
            f"{where}.endpoint: no endpoint is registered as {name!r} (the researcher registers them: askloop "
            "endpoints add, POST /api/endpoints)"
        )


class EndpointGivenTwiceError(AskloopError, ValueError):
    status = 422

    def __init__(self, where: str, fields: list[str]) -> None:
        super().__init__(f"{where}: give endpoint (a registered one) or {', '.join(fields)}, not both")


class DirectEndpointError(AskloopError, PermissionError):
    status = 403

    def __init__(self, where: str) -> None:
        super().__init__(
            f"{where}.base_url: only the researcher may give a model endpoint's address; name one the researcher "
            f'registered instead ("endpoint": NAME)'
        )


class EndpointNameTakenError(AskloopError, ValueError):
    status = 409

    def __init__(self, name: str) -> None:
        super().__init__(f"an endpoint is registered as {name!r} already: remove it first, or choose another name")


def register(session: Session, body: EndpointCreate) -> ModelEndpoint:
    try:
        return endpoint_store.add(session, ModelEndpoint(**body.model_dump()))
    except IntegrityError:
        session.rollback()
        raise EndpointNameTakenError(body.name) from None


def all_endpoints(session: Session) -> list[ModelEndpoint]:
    return endpoint_store.all_endpoints(session)


def remove(session: Session, name: str) -> ModelEndpoint | None:
    """Remove a registered endpoint (the runs that use it keep it as they started); None if there is none."""
    return endpoint_store.remove(session, name)


def _specs(body: BaseModel) -> list[tuple[str, dict[str, Any]]]:
    """The endpoints a request has the server call, each where it is and as given: ``answerer_llm``, ``agent`` and
    ``agent.captioner``."""
    specs = []
    llm = getattr(body, "answerer_llm", None)
    if llm is not None:
        specs.append(("answerer_llm", llm.model_dump(exclude_unset=True)))
    agent = getattr(body, "agent", None)
    if isinstance(agent, AgentSpec):
        options = agent.options()
        specs.append(("agent", options))
        if isinstance(options.get("captioner"), dict):
            specs.append(("agent.captioner", options["captioner"]))
    return specs


def refuse_direct_endpoints(caller: Principal, body: BaseModel) -> None:
    """``DirectEndpointError`` if an evaluator's request gives an endpoint's ``base_url`` itself."""
    if caller.researcher:
        return
    for where, spec in _specs(body):
        if "base_url" in spec:
            raise DirectEndpointError(where)


def resolved(session: Session, body: Body) -> Body:
    """The request with each endpoint it names by ``endpoint`` replaced by the registered one's ``base_url``,
    ``model`` and ``api_key_env``; ``UnknownEndpointError`` for a name nobody registered."""
    update: dict[str, Any] = {}
    llm = getattr(body, "answerer_llm", None)
    if isinstance(llm, NamedAnswererLLM):
        update["answerer_llm"] = AnswererLLM.model_validate(_looked_up(session, "answerer_llm", llm.model_dump()))
    agent = getattr(body, "agent", None)
    if isinstance(agent, AgentSpec):
        options = _looked_up(session, "agent", agent.options())
        if isinstance(options.get("captioner"), dict):
            options["captioner"] = _looked_up(session, "agent.captioner", options["captioner"])
        if options != agent.options():
            update["agent"] = AgentSpec.model_validate({"name": agent.name, **options})
    return body.model_copy(update=update) if update else body


def _looked_up(session: Session, where: str, spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` with its ``endpoint`` (a name) replaced by the endpoint's fields; as it is if it names none."""
    name = spec.get("endpoint")
    if not isinstance(name, str):
        return dict(spec)
    if given := [field for field in ENDPOINT_FIELDS if field in spec]:
        raise EndpointGivenTwiceError(where, given)
    registered = registered_fields(session, name)
    if registered is None:
        raise UnknownEndpointError(where, name)
    return {key: value for key, value in spec.items() if key != "endpoint"} | registered


def registered_fields(session: Session, name: str) -> dict[str, str] | None:
    """The ``base_url``, ``model`` and (if it has one) ``api_key_env`` of the endpoint registered as ``name``; None if
    nobody registered it."""
    row = endpoint_store.by_name(session, name)
    if row is None:
        return None
    return {"base_url": row.base_url, "model": row.model} | (
        {"api_key_env": row.api_key_env} if row.api_key_env else {}
    )


def told(run_error: str | None) -> str | None:
    """A run's error as an evaluator is told it: an episode's model endpoint failing, without how (its address, the
    connection's error, its status), which would tell the evaluator about hosts it cannot reach itself."""
    failure = (run_error or "").removeprefix(EPISODE_FAILED)
    if failure.startswith(tuple(f"{name}: " for name in ENDPOINT_FAILURES)):
        return f"{EPISODE_FAILED}its model endpoint failed (the researcher can read why in the server's log)"
    return run_error
