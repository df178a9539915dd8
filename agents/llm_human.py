"""The LLM human model (the paper's appendix A): a model answers the agent's questions from the privileged text.

It reads exactly what a volunteer reads, the privileged text, given as a string, and nothing else.
The prompt has the paper's form, Vicuna's chat as chat messages: a system sentence (the shipped
files' is ours; the paper used Vicuna's own), then each in-context example as "Read the following
paragraph and answer questions: <paragraph> [You are looking for mug 1.] The questions is:
<question>" and its answer, with later questions about the same paragraph as "Another question is:
<question>". A conversation keeps one episode's questions and answers; when the paragraph changes
(objects moved), the next question quotes it afresh.

An answer is one line: the call sends stop sequences where a reply would go on to play a turn or ask
the next question, and keeps only its answer's first line (``observation_line``; the whole reply stays
in the call's record), so it can never put a turn into the agent's transcript.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from askloop.agents.endpoint import Endpoint
from askloop.agents.llm_calls import CallRecord
from askloop.agents.llm_client import LLMClient
from askloop.agents.llm_messages import observation_line
from askloop.agents.prompt_examples import HUMAN_FORMAT, Examples, load_examples, packaged_name
from askloop.sim.core import Answerer
from askloop.sim.household.world import VARIANTS

if TYPE_CHECKING:
    from openai.types.chat import ChatCompletionMessageParam

# Where a reply that ran on would start a turn or the next question (the prompt's own forms).
STOP = ["\n>", "\nRead the following paragraph", "\nAnother question is:"]


def looking_for(wanted: list[str]) -> str:
    """The Ambiguous variant's sentence naming the wanted instances: ``You are looking for mug 1.``"""
    return f" You are looking for {', '.join(wanted)}." if wanted else ""


def _opening(text: str, question: str) -> str:
    return f"Read the following paragraph and answer questions: {text} The questions is: {question}"


def _follow_up(question: str) -> str:
    return f"Another question is: {question}"


class LLMHumanModel:
    """Answers questions from privileged text with a model, prompted with the paper's in-context examples."""

    def __init__(
        self,
        *,
        variant: str = "standard",
        k: int | None = None,
        examples: str | None = None,
        temperature: float = 0.0,
        seed: int | None = None,
        max_tokens: int = 120,
        client: LLMClient | None = None,
        **endpoint: Any,
    ) -> None:
        """``endpoint``: the ``Endpoint``'s options (``base_url``, ``model``, ``api_key_env``, ``timeout``, ...)."""
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
        self.client = client or LLMClient.shared(Endpoint.from_options(endpoint))
        self.variant = variant
        # Multiround asks the standard questions (the paper uses the same examples for both).
        file_variant = "ambiguous" if variant == "ambiguous" else "standard"
        self.examples: Examples = load_examples(
            examples, default=packaged_name("human", "alfworld", file_variant), expected_format=HUMAN_FORMAT
        )
        self.k = self.examples.default_k if k is None else k
        self.temperature, self.seed, self.max_tokens = temperature, seed, max_tokens
        self.prefix: list[ChatCompletionMessageParam] = [{"role": "system", "content": self.examples.data["system"]}]
        for example in self.examples.take(self.k):
            text = example["paragraph"] + looking_for(example.get("wanted") or [])
            for number, (question, answer) in enumerate(example["exchanges"]):
                asked = _opening(text, question) if number == 0 else _follow_up(question)
                self.prefix += [{"role": "user", "content": asked}, {"role": "assistant", "content": answer}]

    def config(self) -> dict[str, Any]:
        return {
            "name": "llm_model",
            "endpoint": self.client.endpoint.config(),
            "variant": self.variant,
            "k": self.k,
            "examples": self.examples.source,
            "examples_sha256": self.examples.sha256,
            "temperature": self.temperature,
            "seed": self.seed,
            "max_tokens": self.max_tokens,
        }

    def conversation(self) -> HumanConversation:
        """One episode's conversation: an ``Answerer`` for ``askloop.sim.make(..., answerer=...)``."""
        return HumanConversation(self)

    def answer(self, privileged_text: str, question: str) -> str:
        """A single answer, outside any conversation."""
        return self.conversation()(question, privileged_text)


class HumanConversation:
    """An ``Answerer`` (question, privileged text -> answer) for one episode; keeps its exchanges in the prompt."""

    def __init__(self, model: LLMHumanModel) -> None:
        self.model = model
        self.history: list[ChatCompletionMessageParam] = []
        self.quoted: str | None = None
        self.last_call: CallRecord | None = None

    def __call__(self, question: str, facts: str) -> str:
        asked = self._asked(question, facts)
        call = self.model.client.chat_sync(
            [*self.model.prefix, *self.history, {"role": "user", "content": asked}],
            temperature=self.model.temperature,
            seed=self.model.seed,
            stop=STOP,
            max_tokens=self.model.max_tokens,
            role="answerer",
        )
        self.last_call = call
        answer = observation_line(call.reply) or "I don't know."
        self._remember(asked, facts, answer)
        return answer

    def replaying(self, answers: Iterable[str]) -> Answerer:
        """An ``Answerer`` that gives the stored ``answers`` in order, kept in this conversation as if it had
        answered them, then asks the model (to rebuild an episode without asking its questions again)."""
        stored = iter(answers)

        def answer(question: str, facts: str) -> str:
            replayed = next(stored, None)
            if replayed is None:
                return self(question, facts)
            self._remember(self._asked(question, facts), facts, replayed)
            return replayed

        return answer

    def _asked(self, question: str, text: str) -> str:
        return _follow_up(question) if text == self.quoted else _opening(text, question)

    def _remember(self, asked: str, text: str, answer: str) -> None:
        self.quoted = text
        self.history += [{"role": "user", "content": asked}, {"role": "assistant", "content": answer}]
