"""The model calls behind a turn: as an evaluator sends them with a step, and as the API gives them back."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from askloop.backend.core.numbers import INTEGRAL
from askloop.backend.schemas.worlds import secret_key

MAX_CALLS_PER_TURN = 16
MAX_PROMPT_ITEMS = 2_000
MAX_PROMPT_TEXT = 2_000_000


class TextPart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    type: Literal["text"]
    text: Annotated[str, Field(max_length=MAX_PROMPT_TEXT)]


class ImageURL(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    url: str = Field(
        max_length=2000,
        description="The photo's stand-in (type, size and SHA-256; the photo is stored with its observation), "
        "never the photo's bytes.",
    )

    @field_validator("url")
    @classmethod
    def _no_bytes(cls, url: str) -> str:
        if url.startswith("data:"):
            raise ValueError("a photo is recorded by its stand-in (llm_messages.stand_in), not as a data: URL")
        return url


class ImagePart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    type: Literal["image_url"]
    image_url: ImageURL


class ChatMessage(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    role: Annotated[str, Field(min_length=1, max_length=32, pattern="^[a-z_]+$")]
    content: (
        Annotated[str, Field(max_length=MAX_PROMPT_TEXT)]
        | Annotated[list[Annotated[TextPart | ImagePart, Field(discriminator="type")]], Field(max_length=64)]
    ) = Field(description="Text, or parts: text and images (an open world's photos, sent to a vision model).")


class LLMCallIn(BaseModel):
    """One model call behind a turn, as the agent's client recorded it (``CallRecord.as_dict()``)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    kind: Literal["chat", "completions"]
    role: Literal["agent", "captioner"] = Field(
        "agent", description="The agent's own call, or its captioner's (a photo's caption, in the open world)."
    )
    request: dict[str, Any] = Field(description="Everything sent but the prompt: model, temperature, seed, stop...")
    prompt: (
        Annotated[list[ChatMessage], Field(max_length=MAX_PROMPT_ITEMS)]
        | Annotated[list[Annotated[str, Field(max_length=MAX_PROMPT_TEXT)]], Field(max_length=MAX_PROMPT_ITEMS)]
    ) = Field(description="Exactly what the model was given: chat messages, or completion prompts.")
    reply: Annotated[str, Field(max_length=MAX_PROMPT_TEXT)] = ""
    finish_reason: Annotated[str, Field(max_length=32)] | None = Field(
        None, description="Why the reply ended, as the server said: ``stop``, or ``length`` (cut at ``max_tokens``)."
    )
    tokens_in: Annotated[int, Field(ge=0, le=2**31 - 1), *INTEGRAL] | None = None
    tokens_out: Annotated[int, Field(ge=0, le=2**31 - 1), *INTEGRAL] | None = None
    latency_s: Annotated[float, Field(ge=0, le=86_400)] = 0.0
    retries: Annotated[int, Field(ge=0, le=1_000), *INTEGRAL] = 0
    errors: Annotated[list[Annotated[str, Field(max_length=2_000)]], Field(max_length=100)] = []

    @field_validator("request")
    @classmethod
    def _no_secrets(cls, request: dict[str, Any]) -> dict[str, Any]:
        secret = secret_key(request)
        if secret is not None:
            raise ValueError(f"the request holds {secret!r}: an API key is never stored")
        return request

    def as_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")


class LLMCallPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    number: int = Field(description="The call's place among the turn's calls, from 0.")
    role: Literal["agent", "captioner", "answerer"] = Field(
        description="The agent's call, its captioner's (a photo's caption), or the LLM human model's."
    )
    kind: str = Field(description="``chat`` or ``completions`` (likelihood scoring).")
    request: dict[str, Any]
    prompt: list[Any] = Field(description="Exactly what the model was given: chat messages, or completion prompts.")
    reply: str
    finish_reason: str | None = Field(
        description="Why the reply ended, as the server said: ``stop``, or ``length`` when it was cut at "
        "``max_tokens`` (a chat reply so cut is marked on the review page); none for calls stored before it was kept."
    )
    tokens_in: int | None
    tokens_out: int | None
    latency_s: float
    retries: int
    errors: list[str] = Field(description="The failures that were retried, in order.")
    created_at: datetime


class TurnLLMCalls(BaseModel):
    """The model calls behind one turn: its exact prompts and replies, tokens, latency and retries."""

    index: int
    calls: list[LLMCallPublic]
    tokens_in: int = Field(description="Over the turn's calls (those that report it).")
    tokens_out: int
    latency_s: float
    retries: int
