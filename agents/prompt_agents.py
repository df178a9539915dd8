"""The paper's prompt agents: ``aba`` (Asking Before Acting, section 3.2) and ``react`` (its baseline).

Both prompt a model with K in-context examples and the episode so far, in ReAct's transcript form::

    <instruction>
    Here are 2 examples.
    <first observation>
    > think: To solve the task, I need to find and take a mug first. ...
    OK.
    > ask: Where is the mug?
    mug 1 is in diningtable 1.
    ...
    Here is the task.
    <this episode's first observation>
    > <turn>
    <observation>
    >

and take the reply's first non-empty line as the next turn (``think: ...``, ``ask: ...`` or an
action). The two agents differ only in their examples: ABA's think about what they need and do not
know, then ask; ReAct's never ask. An empty or unparseable reply is passed on as it came, and the
world answers it as any bad command.

With ``scoring="likelihood"`` an action is chosen as the paper's equation 1 does: among the
admissible commands, the one whose tokens the model rates most likely after the prompt (through
the completions API's echoed log-probabilities); thoughts and questions are still generated.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from askloop.agents.base import register
from askloop.agents.llm_client import CallRecord, Endpoint, LLMClient, continuation_logprob
from askloop.agents.prompt_examples import AGENT_FORMAT, Examples, load_examples, packaged_name
from askloop.sim.core import classify
from askloop.sim.household.world import VARIANTS

ENVS = ("alfworld", "arm")
SCORINGS = ("generate", "likelihood")
PROMPT_END = "\n>"
_LABEL = re.compile(r"^(?:>\s*|act(?:ion)?\s*\d*\s*:\s*)+", re.IGNORECASE)


def parse_turn(reply: str) -> str:
    """The turn in a model's reply: its first non-empty line without a leading ``>`` or ``Act n:``.

    A reply with no such line is returned as it came (the world then answers it as a bad command).
    """
    for line in reply.splitlines():
        turn = _LABEL.sub("", line.strip()).strip()
        if turn:
            return turn
    return reply


def transcript(first_observation: str, steps: Sequence[Sequence[str]]) -> str:
    lines = [first_observation]
    for turn, observation in steps:
        lines += [f"> {turn}", observation]
    return "\n".join(lines)


class PromptAgent:
    """An LLM agent prompted with in-context examples; ``aba`` and ``react`` differ in their examples only."""

    name = "prompt"

    def __init__(
        self,
        *,
        base_url: str,
        model: str,
        api_key_env: str | None = None,
        timeout: float = 60.0,
        max_retries: int = 4,
        backoff: float = 0.5,
        concurrency: int = 8,
        env: str = "alfworld",
        variant: str = "standard",
        k: int | None = None,
        examples: str | None = None,
        temperature: float = 0.0,
        seed: int | None = None,
        stop: Sequence[str] = ("\n",),
        max_tokens: int = 150,
        max_steps: int = 50,
        scoring: str = "generate",
        client: LLMClient | None = None,
    ) -> None:
        if env not in ENVS:
            raise ValueError(f"unknown env {env!r}; expected one of {', '.join(ENVS)}")
        if variant not in VARIANTS or (env == "arm" and variant != "standard"):
            raise ValueError(f"unknown variant {variant!r} for {env}")
        if scoring not in SCORINGS:
            raise ValueError(f"unknown scoring {scoring!r}; expected one of {', '.join(SCORINGS)}")
        if scoring == "likelihood" and env == "arm":
            raise ValueError("likelihood scoring ranks admissible commands, and the arm world has none")
        endpoint = Endpoint(
            base_url=base_url,
            model=model,
            api_key_env=api_key_env,
            timeout=timeout,
            max_retries=max_retries,
            backoff=backoff,
            concurrency=concurrency,
        )
        self.client = client or LLMClient.shared(endpoint)
        self.env, self.variant, self.scoring = env, variant, scoring
        self.chooses_among_commands = scoring == "likelihood"
        self.temperature, self.seed, self.stop, self.max_tokens = temperature, seed, tuple(stop), max_tokens
        self.max_steps = max_steps
        self.examples: Examples = load_examples(
            examples, default=packaged_name(self.name, env, variant), expected_format=AGENT_FORMAT
        )
        self.k = self.examples.default_k if k is None else k
        self.preamble = self._preamble(self.examples.take(self.k))
        self.first_observation = ""
        self.steps: list[list[str]] = []
        self.pending: str | None = None
        self.last_calls: list[CallRecord] = []
        self.last_reply = ""

    def config(self) -> dict[str, Any]:
        """Everything that determines this agent's turns, minus secrets (the key's variable name only)."""
        return {
            "name": self.name,
            "endpoint": self.client.endpoint.config(),
            "env": self.env,
            "variant": self.variant,
            "k": self.k,
            "examples": self.examples.source,
            "examples_sha256": self.examples.sha256,
            "temperature": self.temperature,
            "seed": self.seed,
            "stop": list(self.stop),
            "max_tokens": self.max_tokens,
            "max_steps": self.max_steps,
            "scoring": self.scoring,
        }

    @property
    def last_call(self) -> CallRecord | None:
        """The call that generated the last turn (its prompt, reply, tokens, latency and retries)."""
        return self.last_calls[0] if self.last_calls else None

    def reset(self, observation: str) -> None:
        self.first_observation, self.steps, self.pending = observation, [], None
        self.last_calls, self.last_reply = [], ""

    def act(self, observation: str, admissible_commands: Sequence[str] | None = None) -> str:
        return self.client.run(self.act_async(observation, admissible_commands))

    async def act_async(self, observation: str, admissible_commands: Sequence[str] | None = None) -> str:
        """``act`` for async callers: the same turn, awaiting the client instead of blocking."""
        steps = self.steps if self.pending is None else [*self.steps, [self.pending, observation]]
        user = self.user_prompt(steps)
        calls = [
            await self.client.chat(
                [{"role": "system", "content": self.examples.data["instruction"]}, {"role": "user", "content": user}],
                temperature=self.temperature,
                seed=self.seed,
                stop=self.stop,
                max_tokens=self.max_tokens,
            )
        ]
        turn = parse_turn(calls[0].reply)
        if self.scoring == "likelihood" and classify(turn)[0] == "act":
            turn = await self._most_likely(user, admissible_commands, calls)
        # Only a turn that was produced moves the episode on; a failed call can be retried with the same observation.
        self.steps, self.pending, self.last_calls, self.last_reply = steps, turn, calls, calls[0].reply
        return turn

    def user_prompt(self, steps: Sequence[Sequence[str]] | None = None) -> str:
        """The user message: the examples, then this episode so far, ending where the next turn goes."""
        episode = transcript(self.first_observation, self.steps if steps is None else steps)
        return f"{self.preamble}Here is the task.\n{episode}{PROMPT_END}"

    async def _most_likely(self, user: str, admissible_commands: Sequence[str] | None, calls: list[CallRecord]) -> str:
        if not admissible_commands:
            raise ValueError("likelihood scoring needs the admissible commands: act(observation, admissible_commands)")
        prefix = f"{self.examples.data['instruction']}\n\n{user}"
        commands = list(admissible_commands)
        scores, call = await self.client.prompt_logprobs([f"{prefix} {command}" for command in commands])
        calls.append(call)
        ranked = [continuation_logprob(tokens, len(prefix)) for tokens in scores]
        return commands[max(range(len(commands)), key=ranked.__getitem__)]

    @staticmethod
    def _preamble(examples: list[dict[str, Any]]) -> str:
        if not examples:
            return ""
        heading = "Here is an example.\n" if len(examples) == 1 else f"Here are {len(examples)} examples.\n"
        bodies = [transcript(e["first_observation"], e["steps"]) for e in examples]
        return heading + "\n\n".join(bodies) + "\n\n"


@register("aba", worlds=("alfworld", "arm"))
class ABAAgent(PromptAgent):
    """Asking Before Acting: its examples think about what is needed and unknown, then ask."""

    name = "aba"


@register("react", worlds=("alfworld", "arm"))
class ReActAgent(PromptAgent):
    """ReAct: its examples think and act, and never ask."""

    name = "react"
