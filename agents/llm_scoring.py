"""Likelihood scoring's arithmetic: a prompt's own tokens found in an endpoint's echo, and a continuation's score.

Prompt log-probabilities are asked as real servers answer them (``LLMClient.prompt_logprobs``): each request asks
for one generated token (``max_tokens: 0`` means "no limit" to llama.cpp's server; 1 is the smallest generation
every server honours), and the prompt's own tokens are found in the echo by their text and offsets, checked against
the prompt: a SentencePiece tokenizer's leading space is taken off, and every generated token is left out of the
score.
"""

from __future__ import annotations

import math

from askloop.agents.llm_calls import LikelihoodUnsupportedError


def unsupported(base_url: str, refusal: str) -> LikelihoodUnsupportedError:
    """The error of an endpoint that refused a scoring request."""
    return LikelihoodUnsupportedError(
        f"likelihood scoring needs the completions API with echo and logprobs at {base_url}: {refusal}"
    )


def prompt_tokens(base_url: str, prompt: str, choice: object) -> list[tuple[int, float]]:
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
