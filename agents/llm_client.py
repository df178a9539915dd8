"""One client for every model call: any OpenAI-compatible endpoint, through the official ``openai`` package.

The client runs the package's async client on one background event-loop thread that every client
shares. Async callers ``await`` its methods from any event loop; sync callers (the ``Agent``
protocol) use the ``*_sync`` twins, which submit the same coroutines to that thread. Each endpoint
(base URL) gets one concurrency limit, however many clients point at it.

Retries: a 429, a 5xx, a timeout, a dropped connection or a 200 whose body is not the protocol's JSON (text, or
JSON without ``choices``) is retried with exponential backoff; any other error (a 4xx) is raised at once, as
``LLMCallError``, and so is the last failure when retries run out. A well-formed reply with no text is returned as
an empty reply. The API key is read from a named environment variable when the client is built and is never stored
on the client's public state, logged or returned.

Prompt log-probabilities (likelihood scoring) are asked as real servers answer them. vLLM takes a list of prompts in
one request; llama.cpp's server answers a list with a 500 and takes one prompt per request: the first scoring call
to an endpoint sends the list, and after a refusal one prompt at a time, which the endpoint keeps for every later
call. That first call retries no refusal (a server without prompt log-probabilities answers a 500 as well), so such a
server raises ``LikelihoodUnsupportedError`` at once. Each request asks for one generated token (``max_tokens: 0``
means "no limit" to llama.cpp's server; 1 is the smallest generation every server honours), and the prompt's own
tokens are found in the echo by their text and offsets, checked against the prompt: a SentencePiece tokenizer's
leading space is taken off, and every generated token is left out of the score.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import hashlib
import json
import math
import os
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable, Coroutine, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import asdict, dataclass, field
from typing import Any, Required, TypedDict, TypeVar, cast

import openai
from openai.types import Completion
from openai.types.chat import ChatCompletionContentPartImageParam, ChatCompletionMessageParam

from askloop.agents.endpoint import Endpoint
from askloop.sim.errors import AskloopError

T = TypeVar("T")


class NotTheProtocolError(AskloopError):
    """A 200 whose body is not the protocol's: text (the ``openai`` package hands it back as a string), or JSON
    without ``choices``; retried, then reported as an ``LLMCallError``."""


# Retried: rate limits, server errors, timeouts, dropped connections, and 200s whose body is not the protocol's JSON.
RETRYABLE = (
    NotTheProtocolError,
    openai.RateLimitError,
    openai.InternalServerError,
    openai.APITimeoutError,
    openai.APIConnectionError,
    openai.APIResponseValidationError,
    json.JSONDecodeError,
)
# Retried on an endpoint's first scoring call, whose refusal (a 500 from llama.cpp's server) says how it scores.
RETRYABLE_WHILE_PROBING = tuple(error for error in RETRYABLE if error is not openai.InternalServerError)
NO_KEY = "no-key"  # what local servers (vLLM, llama.cpp, Ollama) receive when no key variable is named


class LLMCallError(AskloopError, RuntimeError):
    """The endpoint failed for good: a non-retryable error, or retries ran out; ``record`` is the failed call."""

    def __init__(self, message: str, record: CallRecord | None = None) -> None:
        super().__init__(message)
        self.record = record


class LLMRefusedError(LLMCallError):
    """The endpoint answered the request with a client error (4xx other than 429): retrying cannot help."""


class LikelihoodUnsupportedError(LLMCallError):
    """The endpoint does not return prompt log-probabilities, so likelihood scoring cannot run."""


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


class _LoopThread:
    """The one background event loop that runs every client's coroutines."""

    _lock = threading.Lock()
    _loop: asyncio.AbstractEventLoop | None = None
    thread: threading.Thread | None = None

    @classmethod
    def loop(cls) -> asyncio.AbstractEventLoop:
        with cls._lock:
            if cls._loop is None:
                loop = asyncio.new_event_loop()
                cls.thread = threading.Thread(target=loop.run_forever, name="askloop-llm", daemon=True)
                cls.thread.start()
                cls._loop = loop
            return cls._loop


_SEMAPHORES: dict[str, asyncio.Semaphore] = {}  # per base URL; touched only on the loop thread
_ONE_PROMPT_PER_REQUEST: dict[str, bool] = {}  # per base URL, once its first scoring call has told; on the loop thread
_SHARED: dict[Endpoint, LLMClient] = {}
_SHARED_LOCK = threading.Lock()


class LLMClient:
    """Chat completions and completion log-probabilities against one endpoint, with retries and a concurrency cap."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        api_key = NO_KEY
        if endpoint.api_key_env:
            api_key = os.environ.get(endpoint.api_key_env, "")
            if not api_key:
                raise ValueError(f"the environment variable {endpoint.api_key_env!r} (api_key_env) is not set")
        self._loop = _LoopThread.loop()
        self._openai: openai.AsyncOpenAI = self.run(self._build(api_key))

    async def _build(self, api_key: str) -> openai.AsyncOpenAI:
        _SEMAPHORES.setdefault(self.endpoint.base_url, asyncio.Semaphore(self.endpoint.concurrency))
        return openai.AsyncOpenAI(
            base_url=self.endpoint.base_url, api_key=api_key, timeout=self.endpoint.timeout, max_retries=0
        )

    @classmethod
    def shared(cls, endpoint: Endpoint) -> LLMClient:
        """The one client for this endpoint configuration in this process (one connection pool)."""
        with _SHARED_LOCK:
            if endpoint not in _SHARED:
                _SHARED[endpoint] = cls(endpoint)
            return _SHARED[endpoint]

    def __repr__(self) -> str:
        return f"LLMClient({self.endpoint!r})"

    # -- async API (any event loop) -----------------------------------------------------------

    async def chat(
        self,
        messages: Sequence[ChatCompletionMessageParam],
        *,
        temperature: float = 0.0,
        seed: int | None = None,
        stop: Sequence[str] | None = None,
        max_tokens: int | None = None,
        role: str = "agent",
    ) -> CallRecord:
        """One chat completion; the record's ``reply`` is the first choice's text ("" when there is none).

        A message's ``content`` is text, or a list of parts (``{"type": "text", ...}``, ``{"type": "image_url",
        "image_url": {"url": "data:image/png;base64,..."}}``); the record keeps each image by its ``stand_in``.
        """
        return await self._on_loop(self._chat(messages, temperature, seed, stop, max_tokens, role))

    async def prompt_logprobs(self, prompts: list[str]) -> tuple[list[list[tuple[int, float]]], CallRecord]:
        """For each prompt, its tokens' (text offset, log-probability), as the endpoint echoes them back."""
        return await self._on_loop(self._prompt_logprobs(prompts))

    # -- sync API (the Agent protocol) --------------------------------------------------------

    def chat_sync(
        self,
        messages: Sequence[ChatCompletionMessageParam],
        *,
        temperature: float = 0.0,
        seed: int | None = None,
        stop: Sequence[str] | None = None,
        max_tokens: int | None = None,
        role: str = "agent",
    ) -> CallRecord:
        return self.run(self._chat(messages, temperature, seed, stop, max_tokens, role))

    def prompt_logprobs_sync(self, prompts: list[str]) -> tuple[list[list[tuple[int, float]]], CallRecord]:
        return self.run(self._prompt_logprobs(prompts))

    def run(self, coroutine: Coroutine[Any, Any, T]) -> T:
        """Run a coroutine on the client's loop thread and wait for its result (for sync callers)."""
        if threading.current_thread() is _LoopThread.thread:
            coroutine.close()
            raise RuntimeError("a sync LLM call from the client's own event loop would block it; await the async API")
        future: Future[T] = asyncio.run_coroutine_threadsafe(coroutine, self._loop)
        return future.result()

    # -- internals (on the loop thread) -------------------------------------------------------

    async def _on_loop(self, coroutine: Coroutine[Any, Any, T]) -> T:
        if asyncio.get_running_loop() is self._loop:
            return await coroutine
        return await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(coroutine, self._loop))

    async def _chat(
        self,
        messages: Sequence[ChatCompletionMessageParam],
        temperature: float,
        seed: int | None,
        stop: Sequence[str] | None,
        max_tokens: int | None,
        role: str,
    ) -> CallRecord:
        record = self._chat_record(messages, temperature, seed, stop, max_tokens, role)
        request = cast(ChatRequest, record.request)
        response = await self._with_retries(
            record, lambda: self._openai.chat.completions.create(messages=messages, **request)
        )
        choices = getattr(response, "choices", None) or []
        record.reply = _reply_text(getattr(choices[0], "message", None) if choices else None)
        record.finish_reason = _finish_reason(choices)
        self._count_tokens(record, response)
        return record

    def _chat_record(
        self,
        messages: Sequence[ChatCompletionMessageParam],
        temperature: float,
        seed: int | None,
        stop: Sequence[str] | None,
        max_tokens: int | None,
        role: str,
    ) -> CallRecord:
        """The record of a chat call about to be sent: its request and prompt, no reply yet."""
        request: ChatRequest = {"model": self.endpoint.model, "temperature": temperature}
        if seed is not None:
            request["seed"] = seed
        if stop:
            request["stop"] = list(stop)
        if max_tokens is not None:
            request["max_tokens"] = max_tokens
        return CallRecord(kind="chat", request=request, prompt=[_recorded(m) for m in messages], role=role)

    async def _prompt_logprobs(self, prompts: list[str]) -> tuple[list[list[tuple[int, float]]], CallRecord]:
        request: CompletionsRequest = {
            "model": self.endpoint.model,
            "echo": True,
            "logprobs": 0,
            "max_tokens": 1,
            "temperature": 0.0,
        }
        record = CallRecord(kind="completions", request=request, prompt=list(prompts))
        started = time.perf_counter()
        try:
            return await self._scored(record, prompts), record
        finally:
            record.latency_s = time.perf_counter() - started

    async def _scored(self, record: CallRecord, prompts: list[str]) -> list[list[tuple[int, float]]]:
        """Each prompt's own tokens, from one request for the list, or one request per prompt where the endpoint
        refuses lists (learned from its first scoring call, whose refusals are not retried)."""
        request, url = cast(CompletionsRequest, record.request), self.endpoint.base_url
        one_at_a_time = _ONE_PROMPT_PER_REQUEST.get(url)
        retryable = RETRYABLE if one_at_a_time is not None else RETRYABLE_WHILE_PROBING
        refused = ""
        if not one_at_a_time:
            try:
                response = await self._with_retries(record, self._completion(prompts, request), retryable)
            except LLMRefusedError as error:
                if one_at_a_time is not None or len(prompts) == 1:
                    raise _unsupported(url, str(error)) from error
                refused = f"{error}; then "
            else:
                self._count_tokens(record, response)
                record.finish_reason = _finish_reason(response.choices)
                by_index = {getattr(choice, "index", None): choice for choice in response.choices}
                scored = [_prompt_tokens(url, prompt, by_index.get(i)) for i, prompt in enumerate(prompts)]
                if len(prompts) > 1:
                    _ONE_PROMPT_PER_REQUEST[url] = False
                return scored
        scored, record.tokens_in, record.tokens_out = [], 0, 0
        for prompt in prompts:
            try:
                response = await self._with_retries(record, self._completion(prompt, request), retryable)
            except LLMRefusedError as error:
                raise _unsupported(url, f"{refused}{error}") from error
            scored.append(_prompt_tokens(url, prompt, response.choices[0] if response.choices else None))
            _ONE_PROMPT_PER_REQUEST[url], retryable = True, RETRYABLE
            usage = getattr(response, "usage", None)
            record.tokens_in += getattr(usage, "prompt_tokens", None) or 0
            record.tokens_out += getattr(usage, "completion_tokens", None) or 0
            record.finish_reason = _finish_reason(response.choices)
        return scored

    def _completion(self, prompt: str | list[str], request: CompletionsRequest) -> Callable[[], Awaitable[Completion]]:
        return lambda: self._openai.completions.create(prompt=prompt, **request)

    async def _with_retries(
        self, record: CallRecord, send: Callable[[], Awaitable[T]], retryable: tuple[type[Exception], ...] = RETRYABLE
    ) -> T:
        semaphore = _SEMAPHORES[self.endpoint.base_url]
        started = time.perf_counter()
        try:
            for attempt in range(self.endpoint.max_retries + 1):
                try:
                    async with semaphore:
                        response = await send()
                    if not isinstance(getattr(response, "choices", None), list):
                        raise NotTheProtocolError(f"a 200 with no choices: {str(response)[:120]!r}")
                    return response
                except retryable as error:
                    record.errors.append(_describe(error))
                    if attempt == self.endpoint.max_retries:
                        raise LLMCallError(
                            f"{self.endpoint.base_url} failed {attempt + 1} times; last: {_describe(error)}"
                            f" (before: {'; '.join(record.errors[:-1]) or 'nothing'})",
                            record,
                        ) from None
                    record.retries += 1
                    await asyncio.sleep(self.endpoint.backoff * 2**attempt)
                except openai.APIStatusError as error:
                    record.errors.append(_describe(error))
                    raise LLMRefusedError(
                        f"{self.endpoint.base_url} refused the request: {_describe(error)}", record
                    ) from None
            raise AssertionError("unreachable")
        finally:
            record.latency_s = time.perf_counter() - started

    @staticmethod
    def _count_tokens(record: CallRecord, response: object) -> None:
        usage = getattr(response, "usage", None)
        record.tokens_in = getattr(usage, "prompt_tokens", None)
        record.tokens_out = getattr(usage, "completion_tokens", None)


def image_part(media_type: str, data: bytes) -> ChatCompletionContentPartImageParam:
    """A chat message's image part, in the OpenAI wire format (a ``data:`` URL)."""
    return {"type": "image_url", "image_url": {"url": f"data:{media_type};base64,{base64.b64encode(data).decode()}"}}


def stand_in(url: str) -> str:
    """What a call's record keeps of an image sent as a ``data:`` URL: its type, size and SHA-256 (the photo itself is
    stored once, with its observation); any other URL as it is."""
    head, comma, encoded = url.partition(",")
    if not (url.startswith("data:") and comma and head.endswith(";base64")):
        return url
    try:
        data = base64.b64decode(encoded, validate=True)
    except binascii.Error:
        return f"{head[5:-7]} image (not base64)"
    return f"{head[5:-7]} image, {len(data)} bytes, sha256 {hashlib.sha256(data).hexdigest()}"


@dataclass(frozen=True)
class StoredReply:
    """A chat reply an agent was given before, as stored with its turn."""

    reply: str
    finish_reason: str | None = None


class ReplayingClient(LLMClient):
    """The client of an agent rebuilt from an episode's stored turns: its chat calls get the stored replies, in order,
    then go to the endpoint (``real``'s connection). A run's worker carrying on an episode that a killed worker left
    replays the agent's turns so, without asking the model again: the agent is in the same state, whatever the model
    would say now. Likelihood scoring (whose scores are not stored) always asks the endpoint."""

    def __init__(self, real: LLMClient, replies: Sequence[StoredReply]) -> None:  # real's connection, not a new one
        self.endpoint, self._loop, self._openai = real.endpoint, real._loop, real._openai
        self._replies = deque(replies)

    async def _chat(
        self,
        messages: Sequence[ChatCompletionMessageParam],
        temperature: float,
        seed: int | None,
        stop: Sequence[str] | None,
        max_tokens: int | None,
        role: str,
    ) -> CallRecord:
        if not self._replies or role != "agent":
            return await super()._chat(messages, temperature, seed, stop, max_tokens, role)
        stored = self._replies.popleft()
        record = self._chat_record(messages, temperature, seed, stop, max_tokens, role)
        record.reply, record.finish_reason = stored.reply, stored.finish_reason
        return record


def _reply_text(message: object) -> str:
    """A chat reply's text: "" when there is none (or it is not text), and no NUL, which PostgreSQL's text cannot hold
    (the world answers what is left as any other command)."""
    content = getattr(message, "content", None)
    return content.replace("\x00", "\ufffd") if isinstance(content, str) else ""


def observation_line(reply: str) -> str:
    """Model text as it becomes an observation: its first line that holds any text, spaces collapsed, never a turn
    (no leading ``>``), so a reply that runs on cannot add lines, or a turn, to the agent's transcript ("" when it
    holds no text)."""
    for line in reply.splitlines():
        if kept := " ".join(line.split()).lstrip("> "):
            return kept
    return ""


def _finish_reason(choices: Sequence[object]) -> str | None:
    """Why the first choice ended, as the server says (None when it says nothing that is text)."""
    reason = getattr(choices[0], "finish_reason", None) if choices else None
    return reason[:32] if isinstance(reason, str) else None


def _recorded(message: Mapping[str, Any]) -> dict[str, Any]:
    """A message as its call's record keeps it: a copy, each image by its stand-in."""
    content = message.get("content")
    if not isinstance(content, list):
        return dict(message)
    parts = [
        {"type": "image_url", "image_url": {"url": stand_in(part["image_url"]["url"])}}
        if part.get("type") == "image_url"
        else dict(part)
        for part in content
    ]
    return {**message, "content": parts}


def _describe(error: Exception) -> str:
    status = getattr(error, "status_code", None)
    return f"{type(error).__name__}" + (f" {status}" if status else "") + f": {str(error)[:200]}"


def _unsupported(base_url: str, refusal: str) -> LikelihoodUnsupportedError:
    return LikelihoodUnsupportedError(
        f"likelihood scoring needs the completions API with echo and logprobs at {base_url}: {refusal}"
    )


def _prompt_tokens(base_url: str, prompt: str, choice: object) -> list[tuple[int, float]]:
    """The prompt's own tokens in an echoed choice, as (offset in the prompt, log-probability).

    The echoed tokens must spell the prompt, after at most a leading space (a SentencePiece tokenizer's, which
    llama.cpp's server echoes and counts in its offsets), and each offset must be its token's place in that text:
    the prompt ends where the tokens reach its length, and the generated tokens after it are left out. A choice
    with no log-probabilities, or one that fails the check, raises ``LikelihoodUnsupportedError``."""
    logprobs = getattr(choice, "logprobs", None)
    tokens = getattr(logprobs, "tokens", None) or []
    offsets = getattr(logprobs, "text_offset", None) or []
    values = getattr(logprobs, "token_logprobs", None) or []
    if not tokens or not len(tokens) == len(offsets) == len(values):
        raise LikelihoodUnsupportedError(
            f"the endpoint at {base_url} returned no prompt log-probabilities "
            "(completions with echo=true, logprobs=0); use the default scoring instead"
        )
    echoed = "".join(tokens)
    lead = next((len(space) for space in ("", " ") if echoed.startswith(space + prompt)), None)
    end = len(prompt) + (lead or 0)
    scored: list[tuple[int, float]] = []
    position = 0
    for token, offset, value in zip(tokens, offsets, values, strict=True):
        if lead is None or position >= end or offset - offsets[0] != position:
            break
        scored.append((max(position - lead, 0), value if value is not None else 0.0))
        position += len(token)
    if position != end:
        raise LikelihoodUnsupportedError(
            f"the endpoint at {base_url} echoed tokens and offsets that do not spell the prompt "
            f"(they read {echoed[: end + 20]!r}); its scores cannot be placed"
        )
    return scored


def continuation_logprob(tokens: list[tuple[int, float]], start: int) -> float:
    """Sum of the log-probabilities of the tokens that begin at or after character ``start``."""
    picked = [value for offset, value in tokens if offset >= start]
    return sum(picked) if picked else -math.inf
