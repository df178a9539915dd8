"""The paper's prompt agents: ``aba`` (Asking Before Acting, section 3.2) and ``react`` (its baseline).

Both prompt a model with K in-context examples and the episode so far, in ReAct's transcript form::

    <instruction>
    Here are 2 examples.
    <first observation>
    > think: I need a mug, and I have not seen one here, so I will ask where it is.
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
know, then ask; ReAct's never ask. The household examples are written in the paper's dialect; in an
episode of the ``alfworld-0.4`` dialect they are shown as that world says them (``move O to R``,
``You arrive at R.``), so that they hold the commands the episode takes. An empty or unparsable reply is passed on as it came, and the
world answers it as any bad command.

The K examples are drawn from the file at each ``reset``: those of the episode's task type first (read
from its first observation), then the others, each part shuffled by the agent's ``seed`` (in the
file's order without one), so a run's seeds change the examples drawn as the paper's did, even at
temperature 0 (the paper names no temperature). ``config()`` records the draw for every task type.

With ``scoring="likelihood"`` an action is chosen as the paper's equation 1 does: among the
admissible commands, the one whose tokens the model rates most likely after the prompt (through
the completions API's echoed log-probabilities); thoughts and questions are still generated.

In the open world an observation may come with photos. With ``vision=True`` the agent's own
endpoint sees them: the user message becomes a list of parts, each photo an image part right
after the observation it came with. With ``captioner={...}`` (a ``CaptionerSpec``) a caption
endpoint describes each photo first, and the caption joins the observation's text:
``<observation> [Photo: <caption>]``. Without either, photos are not looked at.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

from askloop.agents.base import Photo, register
from askloop.agents.captioner import Captioner
from askloop.agents.endpoint import Endpoint, JsonInt, validated
from askloop.agents.household import task_in
from askloop.agents.llm_calls import CallRecord
from askloop.agents.llm_client import LLMClient
from askloop.agents.llm_messages import image_part
from askloop.agents.llm_scoring import continuation_logprob
from askloop.agents.prompt_examples import AGENT_FORMAT, Examples, draw, load_examples, packaged_name
from askloop.sim.core import classify
from askloop.sim.household.layout import TASK_TYPES
from askloop.sim.household.text import DIALECTS
from askloop.sim.household.world import VARIANTS

if TYPE_CHECKING:
    from openai.types.chat import ChatCompletionContentPartParam

ENVS = ("alfworld", "arm", "open")
WITHOUT_COMMANDS = ("arm", "open")  # worlds with no admissible commands to rank
SCORINGS = ("generate", "likelihood")
PROMPT_END = "\n>"
TASK_HEADING = "Here is the task.\n"
_LABEL = re.compile(r"^(?:>\s*|act(?:ion)?\s*\d*\s*:\s*)+", re.IGNORECASE)


ANY_TASK = "any"
"""The draw's key for an episode whose task type is not known (every arm and open-world episode)."""

EMPTY_REPLY = "(empty reply)"
"""The turn of a reply with no text in it: one line, as every turn over REST must be; the world answers it as a bad
command."""


class Sampling(BaseModel):
    """How the agent samples its turns: checked when it is made, not refused by the endpoint at every turn."""

    model_config = ConfigDict(strict=True)

    temperature: float = Field(ge=0, le=2)
    seed: JsonInt | None
    stop: Annotated[list[str], Field(max_length=4)]
    max_tokens: JsonInt = Field(ge=1)
    max_steps: JsonInt = Field(ge=1)


def parse_turn(reply: str) -> str:
    """The turn in a model's reply: its first non-empty line without a leading ``>`` or ``Act n:``; ``EMPTY_REPLY``
    if it has none (the world answers a reply that is not a turn as a bad command)."""
    for line in reply.splitlines():
        turn = _LABEL.sub("", line.strip()).strip()
        if turn:
            return turn
    return reply.strip() or EMPTY_REPLY


def with_captions(observation: str, captions: Sequence[str | None]) -> str:
    """The observation's text with its photos' captions: ``<observation> [Photo: <caption>]`` each."""
    described = (caption or "the photo could not be described" for caption in captions)
    return " ".join([observation, *(f"[Photo: {caption}]" for caption in described)])


def transcript(first_observation: str, steps: Sequence[Sequence[str]]) -> str:
    lines = [first_observation]
    for turn, observation in steps:
        lines += [f"> {turn}", observation]
    return "\n".join(lines)


def user_message(episode: str, preamble: str = "") -> str:
    """The user message of a turn: the in-context examples' ``preamble``, then the episode so far (``transcript``),
    ending where the next turn goes (what ``askloop finetune`` trains on too, with no examples)."""
    return f"{preamble}{TASK_HEADING}{episode}{PROMPT_END}"


class PromptAgent:
    """An LLM agent prompted with in-context examples; ``aba`` and ``react`` differ in their examples only."""

    name = "prompt"
    keyword_options = tuple(Endpoint.model_fields)
    """What ``**endpoint`` takes, listed with the named options when an unknown one is refused (``make_agent``)."""

    def __init__(
        self,
        *,
        env: str = "alfworld",
        variant: str = "standard",
        dialect: str = "paper",
        k: int | None = None,
        examples: str | None = None,
        temperature: float = 0.0,
        seed: int | None = None,
        stop: Sequence[str] = ("\n",),
        max_tokens: int = 150,
        max_steps: int = 50,
        scoring: str = "generate",
        vision: bool = False,
        captioner: dict[str, Any] | None = None,
        client: LLMClient | None = None,
        **endpoint: Any,
    ) -> None:
        """``endpoint``: the ``Endpoint``'s options (``base_url``, ``model``, ``api_key_env``, ``timeout``, ...)."""
        if env not in ENVS:
            raise ValueError(f"unknown env {env!r}; expected one of {', '.join(ENVS)}")
        if variant not in VARIANTS or (env != "alfworld" and variant != "standard"):
            raise ValueError(f"unknown variant {variant!r} for {env}")
        if dialect not in DIALECTS or (env != "alfworld" and dialect != "paper"):
            raise ValueError(f"unknown dialect {dialect!r} for {env}; the household's are {', '.join(DIALECTS)}")
        if scoring not in SCORINGS:
            raise ValueError(f"unknown scoring {scoring!r}; expected one of {', '.join(SCORINGS)}")
        if scoring == "likelihood" and env in WITHOUT_COMMANDS:
            raise ValueError(f"likelihood scoring ranks admissible commands, and the {env} world has none")
        if vision and captioner is not None:
            raise ValueError("give vision (the agent's endpoint sees the photos) or a captioner, not both")
        if (vision or captioner is not None) and env != "open":
            raise ValueError("photos come with observations in the open world only (env open)")
        sampling = {"temperature": temperature, "seed": seed, "stop": list(stop) if isinstance(stop, tuple) else stop}
        validated(Sampling, {**sampling, "max_tokens": max_tokens, "max_steps": max_steps})
        self.client = client or LLMClient.shared(Endpoint.from_options(endpoint))
        self.captioner = Captioner(captioner) if captioner is not None else None
        self.vision = vision
        self.sees_photos = vision or self.captioner is not None
        self.env, self.variant, self.scoring = env, variant, scoring
        self.dialect = DIALECTS[dialect]
        self.chooses_among_commands = scoring == "likelihood"
        self.temperature, self.seed, self.stop, self.max_tokens = temperature, seed, tuple(stop), max_tokens
        self.max_steps = max_steps
        self.examples: Examples = load_examples(
            examples, default=packaged_name(self.name, env, variant), expected_format=AGENT_FORMAT
        )
        self.k = self.examples.default_k if k is None else k
        self.examples.take(self.k)  # refuses a k larger than the file
        groups = [self._task_type(example["first_observation"], example) for example in self.examples.data["examples"]]
        keys: tuple[str | None, ...] = (*TASK_TYPES, None) if env == "alfworld" else (None,)
        self.draws = {key or ANY_TASK: draw(groups, self.k, key, seed) for key in keys}
        """The examples (indices in the file) a prompt holds, by the episode's task type."""
        self.drawn = self.draws[ANY_TASK]
        self.preamble = self._preamble(self._examples(self.drawn))
        self.first_observation = ""
        self.steps: list[list[str]] = []
        self.photos: dict[int, list[Photo]] = {}
        """With ``vision``: the photos seen so far, by observation (0: the first, n: the reply to the n-th turn)."""
        self.pending: str | None = None
        self.last_calls: list[CallRecord] = []
        self.last_reply = ""

    @property
    def example_sources(self) -> list[dict[str, Any]]:
        """Where each example its prompt may hold was played (its ``source``), for those that say: any of the file's, as
        some seed and task type may draw it."""
        return [
            example["source"] for example in self.examples.data["examples"] if isinstance(example.get("source"), dict)
        ]

    def _task_type(self, observation: str, example: dict[str, Any] | None = None) -> str | None:
        """The task type an observation (or an example starting with it) poses: the household's goal, the arm
        example's task; None in the open world and for an arm episode (its first observation does not say)."""
        if self.env == "alfworld":
            try:
                task = task_in(observation)
            except ValueError:  # a task the household's goal templates do not know (a researcher's own room)
                return None
            return task.type if task is not None else None
        source = (example or {}).get("source")
        return source.get("task") if self.env == "arm" and isinstance(source, dict) else None

    def _examples(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        examples: list[dict[str, Any]] = self.examples.data["examples"]
        return [examples[index] for index in indices]

    def config(self) -> dict[str, Any]:
        """Everything that determines this agent's turns, minus secrets (the key's variable name only)."""
        return {
            "name": self.name,
            "endpoint": self.client.endpoint.config(),
            "env": self.env,
            "variant": self.variant,
            "dialect": self.dialect.name,
            "k": self.k,
            "examples": self.examples.source,
            "examples_sha256": self.examples.sha256,
            "examples_drawn": {key: list(indices) for key, indices in self.draws.items()},
            "temperature": self.temperature,
            "seed": self.seed,
            "stop": list(self.stop),
            "max_tokens": self.max_tokens,
            "max_steps": self.max_steps,
            "scoring": self.scoring,
            "vision": self.vision,
            "captioner": self.captioner.config() if self.captioner is not None else None,
        }

    @property
    def last_call(self) -> CallRecord | None:
        """The call that generated the last turn (its prompt, reply, tokens, latency and retries)."""
        return next((call for call in self.last_calls if call.role == "agent"), None)

    def reset(self, observation: str) -> None:
        self.drawn = self.draws[self._task_type(observation) or ANY_TASK]
        self.preamble = self._preamble(self._examples(self.drawn))
        self.first_observation, self.steps, self.photos, self.pending = observation, [], {}, None
        self.last_calls, self.last_reply = [], ""

    def act(
        self, observation: str, admissible_commands: Sequence[str] | None = None, photos: Sequence[Photo] = ()
    ) -> str:
        return self.client.run(self.act_async(observation, admissible_commands, photos))

    async def act_async(
        self, observation: str, admissible_commands: Sequence[str] | None = None, photos: Sequence[Photo] = ()
    ) -> str:
        """``act`` for async callers: the same turn, awaiting the client instead of blocking."""
        calls: list[CallRecord] = []
        latest = self.first_observation if self.pending is None else observation  # what ``photos`` came with
        if photos and self.captioner is not None:
            captions = []
            for photo in photos:
                caption, call = await self.captioner.caption(photo)
                captions.append(caption)
                calls.append(call)
            latest = with_captions(latest, captions)
        first = latest if self.pending is None else self.first_observation
        steps = self.steps if self.pending is None else [*self.steps, [self.pending, latest]]
        seen = {**self.photos, len(steps): list(photos)} if photos and self.vision else self.photos
        user = self.user_prompt(steps, first)
        chat = await self.client.chat(
            [
                {"role": "system", "content": self.examples.data["instruction"]},
                {"role": "user", "content": self._with_photos(first, steps, seen) if seen else user},
            ],
            temperature=self.temperature,
            seed=self.seed,
            stop=self.stop,
            max_tokens=self.max_tokens,
        )
        calls.append(chat)
        turn = parse_turn(chat.reply)
        if self.scoring == "likelihood" and classify(turn)[0] == "act":
            turn = await self._most_likely(user, admissible_commands, calls)
        # Only a turn that was produced moves the episode on; a failed call can be retried with the same observation.
        self.first_observation, self.steps, self.photos, self.pending = first, steps, seen, turn
        self.last_calls, self.last_reply = calls, chat.reply
        return turn

    def user_prompt(self, steps: Sequence[Sequence[str]] | None = None, first_observation: str | None = None) -> str:
        """The user message: the examples, then this episode so far, ending where the next turn goes."""
        first = self.first_observation if first_observation is None else first_observation
        return user_message(transcript(first, self.steps if steps is None else steps), self.preamble)

    def _with_photos(
        self, first: str, steps: Sequence[Sequence[str]], photos: dict[int, list[Photo]]
    ) -> list[ChatCompletionContentPartParam]:
        """The user message as parts: ``user_prompt``'s text, each observation's photos right after it."""
        pieces = [first, *(f"> {turn}\n{observation}" for turn, observation in steps)]
        parts: list[ChatCompletionContentPartParam] = []
        text = f"{self.preamble}{TASK_HEADING}"
        for number, piece in enumerate(pieces):
            text += piece if number == 0 else f"\n{piece}"
            if number in photos:
                parts.append({"type": "text", "text": text})
                parts += [image_part(photo.media_type, photo.data) for photo in photos[number]]
                text = ""
        parts.append({"type": "text", "text": text + PROMPT_END})
        return parts

    async def _most_likely(self, user: str, admissible_commands: Sequence[str] | None, calls: list[CallRecord]) -> str:
        if not admissible_commands:
            raise ValueError("likelihood scoring needs the admissible commands: act(observation, admissible_commands)")
        prefix = f"{self.examples.data['instruction']}\n\n{user}"
        commands = list(admissible_commands)
        scores, call = await self.client.prompt_logprobs([f"{prefix} {command}" for command in commands])
        calls.append(call)
        ranked = [continuation_logprob(tokens, len(prefix)) for tokens in scores]
        return commands[max(range(len(commands)), key=ranked.__getitem__)]

    def _preamble(self, examples: list[dict[str, Any]]) -> str:
        if not examples:
            return ""
        heading = "Here is an example.\n" if len(examples) == 1 else f"Here are {len(examples)} examples.\n"
        bodies = [self._in_dialect(e["first_observation"], e["steps"]) for e in examples]
        return heading + "\n\n".join(bodies) + "\n\n"

    def _in_dialect(self, first_observation: str, steps: Sequence[Sequence[str]]) -> str:
        """An example's transcript (written in the paper's dialect) as the episode's world speaks."""
        first = self.dialect.first_from_paper(first_observation)
        return transcript(first, [self.dialect.step_from_paper(turn, observation) for turn, observation in steps])


@register("aba", worlds=ENVS)
class ABAAgent(PromptAgent):
    """Asking Before Acting: its examples think about what is needed and unknown, then ask."""

    name = "aba"


@register("react", worlds=ENVS)
class ReActAgent(PromptAgent):
    """ReAct: its examples think and act, and never ask."""

    name = "react"
