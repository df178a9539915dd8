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
server raises ``LikelihoodUnsupportedError`` at once. How the prompt's own tokens are found in
the echo is ``llm_scoring``'s.

A call's request, record and errors are ``llm_calls``'; its messages' images and its reply's text ``llm_messages``'.
"""

from __future__ import annotations

import asyncio
import json
import os
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable, Coroutine, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any, TypeVar, Unpack, cast

from askloop.agents.endpoint import Endpoint
from askloop.agents.llm_calls import (
    CallRecord,
    ChatOptions,
    ChatRequest,
    CompletionsRequest,
    LLMCallError,
    LLMRefusedError,
)
from askloop.agents.llm_messages import finish_reason, recorded, reply_text
from askloop.agents.llm_scoring import prompt_tokens, unsupported
from askloop.sim.errors import AskloopError

if TYPE_CHECKING:  # the openai package takes a third of a second to import: a process that calls no model never does
    import openai
    from openai.types import Completion
    from openai.types.chat import ChatCompletionMessageParam

T = TypeVar("T")


class NotTheProtocolError(AskloopError):
    """A 200 whose body is not the protocol's: text (the ``openai`` package hands it back as a string), or JSON
    without ``choices``; retried, then reported as an ``LLMCallError``."""


@cache
def retryable(*, probing: bool = False) -> tuple[type[Exception], ...]:
    """The errors retried: rate limits, server errors, timeouts, dropped connections, and 200s whose body is not the
    protocol's JSON. ``probing``: an endpoint's first scoring call, whose refusal (a 500 from llama.cpp's server) says
    how it scores, is not retried."""
    import openai

    server_errors = () if probing else (openai.InternalServerError,)
    return (
        NotTheProtocolError,
        openai.RateLimitError,
        *server_errors,
        openai.APITimeoutError,
        openai.APIConnectionError,
        openai.APIResponseValidationError,
        json.JSONDecodeError,
    )


NO_KEY = "no-key"  # what local servers (vLLM, llama.cpp, Ollama) receive when no key variable is named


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
        import openai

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

    async def chat(self, messages: Sequence[ChatCompletionMessageParam], **options: Unpack[ChatOptions]) -> CallRecord:
        """One chat completion; the record's ``reply`` is the first choice's text ("" when there is none).

        A message's ``content`` is text, or a list of parts (``{"type": "text", ...}``, ``{"type": "image_url",
        "image_url": {"url": "data:image/png;base64,..."}}``); the record keeps each image by its ``stand_in``.
        """
        return await self._on_loop(self._chat(messages, self._chat_record(messages, **options)))

    async def prompt_logprobs(self, prompts: list[str]) -> tuple[list[list[tuple[int, float]]], CallRecord]:
        """For each prompt, its tokens' (text offset, log-probability), as the endpoint echoes them back."""
        return await self._on_loop(self._prompt_logprobs(prompts))

    # -- sync API (the Agent protocol) --------------------------------------------------------

    def chat_sync(self, messages: Sequence[ChatCompletionMessageParam], **options: Unpack[ChatOptions]) -> CallRecord:
        return self.run(self._chat(messages, self._chat_record(messages, **options)))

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

    async def _chat(self, messages: Sequence[ChatCompletionMessageParam], record: CallRecord) -> CallRecord:
        """Send the chat call ``record`` describes and fill in its reply."""
        request = cast(ChatRequest, record.request)
        response = await self._with_retries(
            record, lambda: self._openai.chat.completions.create(messages=messages, **request)
        )
        choices = getattr(response, "choices", None) or []
        record.reply = reply_text(getattr(choices[0], "message", None) if choices else None)
        record.finish_reason = finish_reason(choices)
        self._count_tokens(record, response)
        return record

    def _chat_record(
        self,
        messages: Sequence[ChatCompletionMessageParam],
        *,
        temperature: float = 0.0,
        seed: int | None = None,
        stop: Sequence[str] | None = None,
        max_tokens: int | None = None,
        role: str = "agent",
    ) -> CallRecord:
        """The record of a chat call about to be sent: its request and prompt, no reply yet."""
        request: ChatRequest = {"model": self.endpoint.model, "temperature": temperature}
        if seed is not None:
            request["seed"] = seed
        if stop:
            request["stop"] = list(stop)
        if max_tokens is not None:
            request["max_tokens"] = max_tokens
        return CallRecord(kind="chat", request=request, prompt=[recorded(m) for m in messages], role=role)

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
        retrying = retryable(probing=one_at_a_time is None)
        refused = ""
        if not one_at_a_time:
            try:
                response = await self._with_retries(record, self._completion(prompts, request), retrying)
            except LLMRefusedError as error:
                if one_at_a_time is not None or len(prompts) == 1:
                    raise unsupported(url, str(error)) from error
                refused = f"{error}; then "
            else:
                self._count_tokens(record, response)
                record.finish_reason = finish_reason(response.choices)
                by_index = {getattr(choice, "index", None): choice for choice in response.choices}
                scored = [prompt_tokens(url, prompt, by_index.get(i)) for i, prompt in enumerate(prompts)]
                if len(prompts) > 1:
                    _ONE_PROMPT_PER_REQUEST[url] = False
                return scored
        scored, record.tokens_in, record.tokens_out = [], 0, 0
        for prompt in prompts:
            try:
                response = await self._with_retries(record, self._completion(prompt, request), retrying)
            except LLMRefusedError as error:
                raise unsupported(url, f"{refused}{error}") from error
            scored.append(prompt_tokens(url, prompt, response.choices[0] if response.choices else None))
            _ONE_PROMPT_PER_REQUEST[url], retrying = True, retryable()
            usage = getattr(response, "usage", None)
            record.tokens_in += getattr(usage, "prompt_tokens", None) or 0
            record.tokens_out += getattr(usage, "completion_tokens", None) or 0
            record.finish_reason = finish_reason(response.choices)
        return scored

    def _completion(self, prompt: str | list[str], request: CompletionsRequest) -> Callable[[], Awaitable[Completion]]:
        return lambda: self._openai.completions.create(prompt=prompt, **request)

    async def _with_retries(
        self, record: CallRecord, send: Callable[[], Awaitable[T]], retrying: tuple[type[Exception], ...] | None = None
    ) -> T:
        import openai

        retrying = retrying or retryable()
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
                except retrying as error:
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

    async def _chat(self, messages: Sequence[ChatCompletionMessageParam], record: CallRecord) -> CallRecord:
        if not self._replies or record.role != "agent":
            return await super()._chat(messages, record)
        stored = self._replies.popleft()
        record.reply, record.finish_reason = stored.reply, stored.finish_reason
        return record


def _describe(error: Exception) -> str:
    status = getattr(error, "status_code", None)
    return f"{type(error).__name__}" + (f" {status}" if status else "") + f": {str(error)[:200]}"
