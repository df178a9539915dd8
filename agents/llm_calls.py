"""What one model call is: the request it sends, the record stored with its turn, and the errors that end it.

Nothing here loads the ``openai`` package: the agents' protocol and the server's schemas name these types without
it. ``llm_client.LLMClient`` makes the calls.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Required, TypedDict

from askloop.sim.errors import AskloopError


class LLMCallError(AskloopError, RuntimeError):
    """The endpoint failed for good: a non-retryable error, or retries ran out; ``record`` is the failed call."""

    def __init__(self, message: str, record: CallRecord | None = None) -> None:
        super().__init__(message)
        self.record = record


class LLMRefusedError(LLMCallError):
    """The endpoint answered the request with a client error (4xx other than 429): retrying cannot help."""


class LikelihoodUnsupportedError(LLMCallError):
    """The endpoint does not return prompt log-probabilities, so likelihood scoring cannot run."""


class ChatOptions(TypedDict, total=False):
    """What a caller may set on a chat call besides its messages (``LLMClient.chat``); each has a default."""

    temperature: float  # 0.0
    seed: int | None
    stop: Sequence[str] | None
    max_tokens: int | None
    role: str  # "agent"


class ChatRequest(TypedDict, total=False):
    """What a chat completion sends besides its messages."""

    model: Required[str]
    temperature: Required[float]
    seed: int
    stop: list[str]
    max_tokens: int


class CompletionsRequest(TypedDict):
    """What a prompt log-probability call sends besides its prompts."""

    model: str
    echo: bool
    logprobs: int
    max_tokens: int
    temperature: float


@dataclass
class CallRecord:
    """What one model call sent and got back, to be stored with the turn it produced."""

    kind: str  # "chat" or "completions"
    request: ChatRequest | CompletionsRequest  # everything sent except the prompt
    prompt: list[dict[str, Any]] | list[str]  # chat messages (a photo by its stand-in), or completion prompts
    reply: str = ""
    finish_reason: str | None = None  # the first choice's: "stop", or "length" for a reply cut at max_tokens
    tokens_in: int | None = None
    tokens_out: int | None = None
    latency_s: float = 0.0
    retries: int = 0
    errors: list[str] = field(default_factory=list)  # the failures, in order (the last one too, if it failed)
    role: str = "agent"  # whose call: the agent's own, its captioner's, or the LLM human model's ("answerer")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
