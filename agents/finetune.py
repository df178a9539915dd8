"""ABA-FT (paper section 3.2.2, appendix E): LoRA fine-tuning of a Hugging Face causal LM on D_QA and D_pi.

Each record becomes the chat the ``aba`` agent sends with no in-context examples (``k=0``): the variant's
instruction as the system message, ``Here is the task.``, the trajectory so far and ``>`` as the user's, and the
record's output as the reply (a D_QA record's question follows its trajectory, and its answer is the reply). A tokenizer
without a chat template gets the text the agent's likelihood scoring sends: the instruction, a blank line, the user's.

The loss is the paper's: ``-log p(y | x)`` of the reply's tokens only (the prompt's are masked), summed over D_QA and
over the D_pi records that are not noise (its indicator ``1[n_i = 0]``). A noisy action still stands in the inputs of
the records after it, so the model learns to recover from one, never to make one. LoRA of rank 16 on every linear
layer and a learning rate of 1e-5 are the paper's; one record a step, in an order shuffled by the seed each epoch.

torch, transformers and peft (the ``[train]`` extra) are imported when training starts, so the rest of askloop runs
without them.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from askloop.agents.prompt_agents import TASK_HEADING, user_message
from askloop.agents.prompt_examples import AGENT_FORMAT, load_examples, packaged_name
from askloop.sim.errors import AskloopError

TRAIN_EXTRA = "pip install 'askloop[train]'"
DATA_FILES = ("d_qa.jsonl", "d_pi.jsonl")
SUMMARY = "finetune.json"
MERGED = "merged"
"""The folder under ``--out`` of the base model with the adapter merged in, which a server loads as any model."""


class TrainExtraMissingError(AskloopError, ImportError):
    """torch, transformers or peft is not installed: the message names the extra to install."""


class TrainingDataError(AskloopError, ValueError):
    """A data folder without D_QA and D_pi, or a record without the fields ``askloop dataset`` writes."""


@dataclass(frozen=True)
class Example:
    """One training chat: the messages before the reply, and the reply whose tokens are trained."""

    messages: list[dict[str, str]]
    reply: str


@dataclass
class Summary:
    """What ``finetune`` did, written to ``finetune.json`` beside the adapter."""

    base: str
    rank: int
    epochs: int
    lr: float
    seed: int
    variant: str
    max_length: int
    records: dict[str, int]
    """Records read from each file, and ``d_pi_noise``: those masked out."""
    steps: int = 0
    losses: list[float] = field(default_factory=list)
    """The loss of each step, in order."""
    merged: str | None = None


def examples(data: Path, variant: str = "standard") -> tuple[list[Example], dict[str, int]]:
    """The training chats of ``data``'s d_qa.jsonl and d_pi.jsonl (noisy policy records left out), and the counts."""
    missing = [name for name in DATA_FILES if not (data / name).is_file()]
    if missing:
        raise TrainingDataError(f"{data} has no {' or '.join(missing)} (askloop dataset --out {data} writes them)")
    instruction = load_examples(None, default=packaged_name("aba", "alfworld", variant), expected_format=AGENT_FORMAT)
    system = {"role": "system", "content": instruction.data["instruction"]}
    chats: list[Example] = []
    counts = {"d_qa": 0, "d_pi": 0, "d_pi_noise": 0}
    for record in _records(data / "d_qa.jsonl", ("input", "question", "answer")):
        counts["d_qa"] += 1
        user = f"{TASK_HEADING}{record['input']}\n{record['question']}"
        chats.append(Example([system, {"role": "user", "content": user}], record["answer"]))
    for record in _records(data / "d_pi.jsonl", ("input", "output", "noise")):
        counts["d_pi"] += 1
        if record["noise"]:
            counts["d_pi_noise"] += 1
            continue
        chats.append(Example([system, {"role": "user", "content": user_message(record["input"])}], record["output"]))
    return chats, counts


def _records(path: Path, fields: tuple[str, ...]) -> list[dict[str, Any]]:
    records = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            raise TrainingDataError(f"{path}:{number}: not JSON ({error.msg})") from None
        if not isinstance(record, dict) or any(name not in record for name in fields):
            raise TrainingDataError(f"{path}:{number}: a record needs {', '.join(fields)}")
        records.append(record)
    return records


def finetune(
    *,
    base: str,
    data: Path,
    out: Path,
    rank: int = 16,
    epochs: int = 1,
    lr: float = 1e-5,
    max_steps: int | None = None,
    seed: int = 0,
    variant: str = "standard",
    max_length: int = 2048,
    merge: bool = False,
) -> Summary:
    """Train a LoRA adapter of ``rank`` on ``base`` (a local folder or a hub name), save it and the tokenizer to
    ``out`` with ``finetune.json``, and with ``merge`` the merged model to ``out/merged``; the same arguments give
    the same weights."""
    chats, counts = examples(data, variant)
    if not chats:
        raise TrainingDataError(f"{data}: no record to train on (every policy record is noise, and D_QA is empty)")
    try:
        import torch
        from peft import LoraConfig, get_peft_model
        from transformers import AutoModelForCausalLM, AutoTokenizer
    except ImportError as error:
        raise TrainExtraMissingError(
            f"{error.name} is not installed: it comes with the train extra, {TRAIN_EXTRA}"
        ) from None

    torch.manual_seed(seed)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    tokenizer = AutoTokenizer.from_pretrained(base)
    pretrained = AutoModelForCausalLM.from_pretrained(base, device_map=device)
    lora = LoraConfig(
        r=rank, lora_alpha=2 * rank, lora_dropout=0.05, target_modules="all-linear", task_type="CAUSAL_LM"
    )
    model = get_peft_model(pretrained, lora)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr)
    encoded = [_encode(tokenizer, chat, max_length) for chat in chats]
    summary = Summary(base, rank, epochs, lr, seed, variant, max_length, counts)
    order = np.random.default_rng(seed)
    model.train()
    for _ in range(epochs):
        for index in order.permutation(len(encoded)):
            if max_steps is not None and summary.steps >= max_steps:
                break
            ids, labels = (torch.tensor([part], device=device) for part in encoded[index])
            loss = model(input_ids=ids, labels=labels).loss
            loss.backward()
            optimizer.step()
            optimizer.zero_grad()
            summary.steps += 1
            summary.losses.append(round(loss.item(), 6))
    out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(str(out))
    tokenizer.save_pretrained(out)
    if merge:
        merged = out / MERGED
        # peft hands merge_and_unload on from its LoRA model through __getattr__, which its types say is a tensor
        cast(Any, model).merge_and_unload().save_pretrained(merged)
        tokenizer.save_pretrained(merged)
        summary.merged = str(merged)
    (out / SUMMARY).write_text(json.dumps(asdict(summary), indent=2) + "\n")
    return summary


def _encode(tokenizer: Any, chat: Example, max_length: int) -> tuple[list[int], list[int]]:
    """The chat's token ids and labels: the reply's own ids and the end of sequence, -100 (not trained) before them.
    A chat longer than ``max_length`` loses the start of its prompt, never its reply."""
    if tokenizer.chat_template:
        text = tokenizer.apply_chat_template(chat.messages, tokenize=False, add_generation_prompt=True)
        prompt = tokenizer(text, add_special_tokens=False)["input_ids"]
    else:
        prompt = tokenizer("\n\n".join(message["content"] for message in chat.messages))["input_ids"]
    reply = [*tokenizer(chat.reply, add_special_tokens=False)["input_ids"], tokenizer.eos_token_id][:max_length]
    prompt = prompt[len(prompt) + len(reply) - max_length :] if len(prompt) + len(reply) > max_length else prompt
    return [*prompt, *reply], [-100] * len(prompt) + reply
