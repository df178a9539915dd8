"""A caption endpoint: a vision model that turns a photo into text for an agent that reads text only, as in the
paper's real-world study (InstructBLIP captioned, GPT-4 decided).

Its spec is an ``Endpoint`` with the caption's prompt and sampling. Each caption is one chat call with the
photo as an image part, recorded with ``role: "captioner"`` among the calls behind the agent's turn (so it is
stored with the turn); only its reply's first line is kept, never a turn (``observation_line``); a call that
fails for good is recorded with its errors, and the photo goes undescribed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import Field

from askloop.agents.base import Photo
from askloop.agents.endpoint import Endpoint, JsonInt, validated
from askloop.agents.llm_calls import CallRecord, LLMCallError
from askloop.agents.llm_client import LLMClient
from askloop.agents.llm_messages import image_part, observation_line

if TYPE_CHECKING:
    from openai.types.chat import ChatCompletionContentPartParam

DEFAULT_PROMPT = (
    "Describe this photo for someone who cannot see it: the objects in it, where they are and what they look like. "
    "One paragraph."
)


class CaptionerSpec(Endpoint):
    """The caption endpoint and how it is asked (``"captioner": {...}`` among an LLM agent's options)."""

    prompt: str = Field(DEFAULT_PROMPT, min_length=1, max_length=2000, description="What the model is asked.")
    temperature: float = Field(0.0, ge=0, le=2)
    max_tokens: JsonInt = Field(200, ge=1, le=4096)


class Captioner:
    """Captions photos on its own endpoint (one shared client per endpoint, like every model call)."""

    def __init__(self, options: dict[str, Any]) -> None:
        self.spec = validated(CaptionerSpec, options)
        self.client = LLMClient.shared(Endpoint.of(self.spec))

    def config(self) -> dict[str, Any]:
        return {
            "endpoint": self.client.endpoint.config(),
            "prompt": self.spec.prompt,
            "temperature": self.spec.temperature,
            "max_tokens": self.spec.max_tokens,
        }

    async def caption(self, photo: Photo) -> tuple[str | None, CallRecord]:
        """The photo's caption: the reply's first line, as any model text that becomes an observation (None if the
        endpoint failed or said nothing), and the call behind it, with the whole reply."""
        content: list[ChatCompletionContentPartParam] = [
            {"type": "text", "text": self.spec.prompt},
            image_part(photo.media_type, photo.data),
        ]
        try:
            call = await self.client.chat(
                [{"role": "user", "content": content}],
                temperature=self.spec.temperature,
                max_tokens=self.spec.max_tokens,
                role="captioner",
            )
        except LLMCallError as error:
            assert error.record is not None  # the client's failures carry their call
            return None, error.record
        return observation_line(call.reply) or None, call
