"""A real loopback HTTP server speaking OpenAI's chat-completions and completions wire protocol, with scripted replies.

Each request takes the next scripted reply. A reply is a string (the completion's text) or a dict:
``{"text": "...", "finish_reason": "length"}`` (a chat reply cut at ``max_tokens``; "stop" otherwise), ``{"status": 429}`` (an error status with an OpenAI error body), ``{"delay": 2.0, "text": "..."}``
(answer late, to trip a client timeout), ``{"raw": "..."}`` (a 200 whose body is exactly that, as JSON or as the ``content_type`` given),
``{"scores": [...], "generated": [...]}`` (for completions with echo: one log-probability per prompt, given to its
last word, and optionally one per prompt for each generated token; without ``scores`` the reply carries no
log-probabilities; a request of fewer prompts takes the first scores and leaves the rest for the next). Every request
is recorded: path, headers and body; ``most_in_flight`` is the most requests it was serving at once.

``manners`` are a real server's, as askloop met them (issue 24):

- ``"vllm"`` (the default): a completions request takes a list of prompts; ``max_tokens`` generated tokens follow
  the echo, none for ``max_tokens: 0`` with ``echo``; tokens are space-led words whose offsets are their places in
  the prompt, the first with no log-probability; ``prompt_logprobs: k`` adds each choice's ``prompt_logprobs``
  (vLLM's extra parameter: None for the first token, then ``{token id: {logprob, rank, decoded_token}}``).
- ``"llama.cpp"`` (llama-cpp-python's server, a SentencePiece model): a list of more than one prompt is a 500
  (its ``assert len(body.prompt) <= 1``), and takes no scripted reply; ``max_tokens: 0`` means no limit
  (``LLAMA_CPP_CONTEXT`` tokens are generated); the echo starts with the tokenizer's leading space, which the
  offsets count (each is one past its place in the prompt, the first token's aside), and the first token has a
  log-probability; chat replies start with a space.

``script_episode`` gives one episode its own replies, for episodes played at once: a prompt agent's
request takes the next reply of the episode whose first observation follows its prompt's
"Here is the task." (and whose agent seed it sends, when one is given); other requests take the
shared replies. ``follow_episode`` instead answers an episode's request by how far its prompt has
got: the n-th of its turns when the prompt shows n turns already (so an episode started again,
after its worker died, gets the same replies).
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

Reply = str | dict[str, Any]
MANNERS = ("vllm", "llama.cpp")
LLAMA_CPP_CONTEXT = 64  # the tokens llama.cpp's manners generate for max_tokens: 0 ("no limit": to the context's end)
GENERATED_WORD = " and"


class ScriptedOpenAI:
    """The scripted replies and the recorded requests of one server."""

    def __init__(self, manners: str = "vllm") -> None:
        if manners not in MANNERS:
            raise ValueError(f"manners are one of {MANNERS}")
        self.manners = manners
        self.replies: deque[Reply] = deque()
        self.episodes: dict[tuple[str, int | None], deque[Reply]] = {}
        self.followed: dict[tuple[str, int | None], tuple[list[str], float]] = {}
        self.requests: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        self.base_url = ""
        self.in_flight = 0
        self.most_in_flight = 0
        self.on_request: Callable[[], None] | None = None
        """Called as each request comes, while its client waits (a test looks at what the client holds meanwhile)."""

    def script(self, *replies: Reply) -> None:
        with self.lock:
            self.replies.extend(replies)

    def script_episode(self, first_observation: str, *replies: Reply, seed: int | None = None) -> None:
        with self.lock:
            self.episodes.setdefault((first_observation, seed), deque()).extend(replies)

    def follow_episode(
        self, first_observation: str, turns: list[str], *, seed: int | None = None, delay: float = 0.0
    ) -> None:
        with self.lock:
            self.followed[(first_observation, seed)] = (list(turns), delay)

    def next_reply(self, request: dict[str, Any]) -> Reply:
        if self.on_request is not None:
            self.on_request()
        with self.lock:
            self.requests.append(request)
            self.in_flight += 1
            self.most_in_flight = max(self.most_in_flight, self.in_flight)
            prompts = _prompts(request["body"])
            if self.manners == "llama.cpp" and len(prompts) > 1:
                return {"status": 500, "message": "AssertionError: assert len(body.prompt) <= 1"}
            followed = self._follow(request["body"])
            if followed is not None:
                return followed
            replies = self._episode_replies(request["body"]) or self.replies
            if not replies:
                return {"status": 500, "message": "the script ran out"}
            reply = replies.popleft()
            if isinstance(reply, dict) and "scores" in reply and 0 < len(prompts) < len(reply["scores"]):
                replies.appendleft({key: reply[key][len(prompts) :] for key in ("scores", "generated") if key in reply})
            return reply

    def _episode_replies(self, body: dict[str, Any]) -> deque[Reply] | None:
        return _find(self.episodes, body)

    def _follow(self, body: dict[str, Any]) -> Reply | None:
        found = _find(self.followed, body)
        if found is None:
            return None
        turns, delay = found
        played = _episode_text(body).count("\n> ")
        return {"delay": delay, "text": turns[played] if played < len(turns) else "think: the script ran out."}

    def prompts_text(self) -> str:
        """Everything the model was sent, as one string."""
        return "\n".join(json.dumps(r["body"]) for r in self.requests)


def _episode_text(body: dict[str, Any]) -> str:
    """The episode so far in a prompt agent's request (after "Here is the task."), or ""."""
    messages = body.get("messages") or [{}]
    _, task, episode = str(messages[-1].get("content", "")).rpartition("Here is the task.\n")
    return episode if task else ""


def _find(scripts: dict[tuple[str, int | None], Any], body: dict[str, Any]) -> Any:
    episode = _episode_text(body)
    for (first_observation, seed), script in scripts.items():
        if episode and episode.startswith(first_observation + "\n>") and seed in (None, body.get("seed")):
            return script
    return None


def _prompts(body: dict[str, Any]) -> list[str]:
    """A completions request's prompts ([] for a chat request)."""
    prompt = body.get("prompt", [])
    return prompt if isinstance(prompt, list) else [prompt]


def _chat_body(model: str, text: str, finish_reason: str) -> dict[str, Any]:
    return {
        "id": "chatcmpl-stub",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": model,
        "choices": [{"index": 0, "finish_reason": finish_reason, "message": {"role": "assistant", "content": text}}],
        "usage": {"prompt_tokens": 11, "completion_tokens": len(text.split()), "total_tokens": 11 + len(text.split())},
    }


def _completion_body(manners: str, body: dict[str, Any], reply: dict[str, Any]) -> dict[str, Any]:
    """Echoed prompts split into space-led word tokens, then the generated ones; each prompt's last token gets its
    score, its other tokens 0, each generated token the prompt's ``generated`` value (-1 without one)."""
    prompts = _prompts(body)
    scores = reply["scores"][: len(prompts)]
    generated = reply.get("generated", [-1.0] * len(scores))[: len(prompts)]
    max_tokens = int(body.get("max_tokens", 16))
    if max_tokens == 0:
        max_tokens = LLAMA_CPP_CONTEXT if manners == "llama.cpp" else 0 if body.get("echo") else 16
    choices = []
    for index, (prompt, score, after) in enumerate(zip(prompts, scores, generated, strict=True)):
        words = prompt.split(" ")
        tokens = [words[0]] + [" " + w for w in words[1:]]
        values: list[float | None] = [None] + [0.0] * (len(tokens) - 2) + [score]
        if manners == "llama.cpp":
            tokens[0], values[0] = " " + tokens[0], 0.0
        all_tokens = tokens + [GENERATED_WORD] * max_tokens
        all_values = values + [after] * max_tokens
        offsets = list(itertools.accumulate((len(t) for t in all_tokens[:-1]), initial=0))
        choice: dict[str, Any] = {
            "index": index,
            "text": prompt + GENERATED_WORD * max_tokens,
            "finish_reason": "length",
            "logprobs": {
                "tokens": all_tokens,
                "token_logprobs": all_values,
                "text_offset": offsets,
                "top_logprobs": None,
            },
        }
        if manners == "vllm" and body.get("prompt_logprobs") is not None:
            choice["prompt_logprobs"] = [None] + [
                {str(position): {"logprob": value, "rank": 1, "decoded_token": token}}
                for position, (token, value) in enumerate(zip(tokens[1:], values[1:], strict=True), start=1)
            ]
        choices.append(choice)
    tokens_in = sum(len(p.split(" ")) for p in prompts)
    return {
        "id": "cmpl-stub",
        "object": "text_completion",
        "created": int(time.time()),
        "model": body.get("model", "stub"),
        "choices": choices,
        "usage": {
            "prompt_tokens": tokens_in,
            "completion_tokens": max_tokens * len(prompts),
            "total_tokens": tokens_in + max_tokens * len(prompts),
        },
    }


def _handler(state: ScriptedOpenAI) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"
        disable_nagle_algorithm = True  # headers and body go out as separate writes; do not wait for ACKs

        def log_message(self, format: str, *args: Any) -> None:  # quiet
            pass

        def do_POST(self) -> None:
            length = int(self.headers.get("content-length", 0))
            body = json.loads(self.rfile.read(length) or b"{}")
            reply = state.next_reply({"path": self.path, "headers": dict(self.headers), "body": body})
            try:
                self._reply(body, reply)
            finally:
                with state.lock:
                    state.in_flight -= 1

        def _reply(self, body: dict[str, Any], reply: Reply) -> None:
            if isinstance(reply, str):
                reply = {"text": reply}
            if "delay" in reply:
                time.sleep(reply["delay"])
            if "status" in reply:
                payload = {"error": {"message": reply.get("message", "scripted error"), "type": "server_error"}}
                return self._send(reply["status"], json.dumps(payload).encode())
            if "raw" in reply:
                return self._send(200, reply["raw"].encode(), reply.get("content_type", "application/json"))
            model = body.get("model", "stub")
            if self.path.endswith("/chat/completions"):
                text = " " + reply["text"] if state.manners == "llama.cpp" else reply["text"]
                chat = _chat_body(model, text, reply.get("finish_reason", "stop"))
                return self._send(200, json.dumps(chat).encode())
            prompts = _prompts(body)
            if "scores" not in reply:
                payload = {
                    "id": "cmpl-stub",
                    "object": "text_completion",
                    "created": 0,
                    "model": model,
                    "choices": [
                        {"index": i, "text": "", "finish_reason": "length", "logprobs": None}
                        for i in range(len(prompts))
                    ],
                }
                return self._send(200, json.dumps(payload).encode())
            return self._send(200, json.dumps(_completion_body(state.manners, body, reply)).encode())

        def _send(self, status: int, payload: bytes, content_type: str = "application/json") -> None:
            try:
                self.send_response(status)
                self.send_header("content-type", content_type)
                self.send_header("content-length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)
            except (BrokenPipeError, ConnectionResetError):  # the client gave up (a timeout test)
                pass

    return Handler


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 128  # many concurrent clients connect at once


@contextmanager
def scripted_openai(manners: str = "vllm") -> Iterator[ScriptedOpenAI]:
    """Serve on 127.0.0.1 on a free port with a real server's ``manners``; yields the state, whose ``base_url`` ends
    in ``/v1``."""
    state = ScriptedOpenAI(manners)
    server = _Server(("127.0.0.1", 0), _handler(state))
    state.base_url = f"http://127.0.0.1:{server.server_address[1]}/v1"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield state
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)
