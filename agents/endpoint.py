"""The one spec of a model endpoint, ``Endpoint``: an LLM agent's, the LLM human model's (``answerer_llm``) and a
captioner's. It holds the *name* of the key's environment variable, never the key; ``llm_client`` calls it.
"""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, Strict, ValidationError


def _integral(value: object) -> object:
    # JSON has one kind of number: 7.0 is the integer 7, as the OpenAPI document (JSON Schema) says.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


JsonInt = Annotated[int, BeforeValidator(_integral), Strict()]
"""An integer as JSON has it: ``7`` or ``7.0``; never ``7.5``, ``"7"`` or ``true``."""


BaseUrl = Annotated[
    str, Field(max_length=2000, pattern=r"^https?://[^\s\x00]+$", description="The OpenAI-compatible API.")
]
ModelName = Annotated[str, Field(min_length=1, max_length=200, pattern="^[^\x00]*$")]
KeyVariable = Annotated[
    str,
    Field(
        max_length=128,
        pattern="^[A-Za-z_][A-Za-z0-9_]*$",
        description="The environment variable holding the API key (never the key itself).",
    ),
]

EndpointName = Annotated[
    str,
    Field(
        min_length=1,
        max_length=64,
        pattern="^[A-Za-z0-9][A-Za-z0-9_.-]*$",
        description="An endpoint the researcher registered, by its name (askloop endpoints list).",
    ),
]


class Calls(BaseModel):
    """How a model is called: ``concurrency`` caps the requests in flight to its base URL from the whole process (the
    first client built for a base URL sets it); ``timeout`` is bounded so that a turn waits minutes at most for an
    endpoint that never answers."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    timeout: float = Field(60.0, gt=0, le=120, description="Seconds per request.")
    max_retries: JsonInt = Field(4, ge=0, le=6)
    backoff: float = Field(0.5, ge=0, le=10, description="Seconds before the first retry; doubled each time.")
    concurrency: JsonInt = Field(8, ge=1, le=256, description="Requests at once to this base URL.")


class Endpoint(Calls):
    """Where a model is (its key by its variable's name), and how it is called."""

    base_url: BaseUrl
    model: ModelName
    api_key_env: KeyVariable | None = None

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> Endpoint:
        """The endpoint an LLM agent's or the human model's keyword options name; any other option is refused."""
        unknown = sorted(set(options) - set(cls.model_fields))
        if unknown:
            raise ValueError(f"got an unexpected keyword argument {unknown[0]!r}")
        return validated(cls, options)

    @classmethod
    def of(cls, spec: BaseModel) -> Endpoint:
        """The endpoint part of a spec that extends this one (``answerer_llm``, a captioner)."""
        return cls.model_validate(spec.model_dump(include=set(cls.model_fields)))

    def config(self) -> dict[str, Any]:
        return self.model_dump()


Spec = TypeVar("Spec", bound=BaseModel)


def validated(spec: type[Spec], options: dict[str, Any]) -> Spec:
    """``spec`` built from ``options``, its errors as one ``ValueError`` line (``timeout: Input should be ...``)."""
    try:
        return spec.model_validate(options)
    except ValidationError as error:
        problems = [f"{'.'.join(map(str, e['loc'])) or 'options'}: {e['msg']}" for e in error.errors()]
        raise ValueError("; ".join(problems)) from None
