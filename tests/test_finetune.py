"""``askloop finetune`` (ABA-FT) end to end on the CPU: a tiny causal LM made here, D_QA and D_pi from
``askloop dataset``, LoRA trained by the real console command, the merged model served by ``transformers serve``
(the OpenAI-compatible server of the train extra), and an ``aba`` episode played against it by ``askloop eval``.

The model is random and tiny: its turns are nonsense the world answers "Nothing happens." to, so the episode runs to
its turn limit; the tests check that training trains what the paper's loss says and that the served result plays.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from safetensors.numpy import load_file

from tests.support.serving import free_port, wait_until_served
from tests.support.tiny_causal_lm import make_tiny_causal_lm

pytestmark = [pytest.mark.train, pytest.mark.slow]
# No hub (the models are local folders), and torch on one thread: two threads on a loaded two-core machine spin
# against each other, and a step of the tiny model took 20 times as long.
OFFLINE = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
ASKLOOP = [sys.executable, "-m", "askloop.backend"]


def askloop(*argv: str | Path, cwd: Path, env: dict[str, str] = OFFLINE) -> str:
    """The real ``askloop`` command in a process of its own; its standard output."""
    done = subprocess.run([*ASKLOOP, *map(str, argv)], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


TRAINING = ("--epochs", "2", "--lr", "1e-2", "--max-length", "512", "--seed", "0")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """D_QA and D_pi of two short noisy rooms, the tiny base model (its tokenizer trained on their text), and the
    LoRA adapter ``askloop finetune`` trained on them, merged."""
    root = tmp_path_factory.mktemp("finetune")
    data, base, out = root / "data", root / "base", root / "out"
    askloop("dataset", "--out", data, "--episodes", "2", "--seed", "3", "--max-steps", "8", "--noise", "0.5", cwd=root)
    records = [*_lines(data / "d_qa.jsonl"), *_lines(data / "d_pi.jsonl")]
    make_tiny_causal_lm(base, [str(value) for record in records for value in record.values()])
    started = time.perf_counter()
    printed = askloop("finetune", "--base", base, "--data", data, "--out", out, *TRAINING, "--merge", cwd=root)
    print(f"askloop finetune: {time.perf_counter() - started:.1f} s; {printed.strip()}")
    return data, base, out


def _lines(path: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_finetune_trains_lora_on_the_qa_and_the_non_noisy_policy_records(trained: tuple[Path, Path, Path]) -> None:
    data, base, out = trained
    summary = json.loads((out / "finetune.json").read_text())
    policy = _lines(data / "d_pi.jsonl")
    noisy = sum(bool(record["noise"]) for record in policy)
    assert noisy > 0  # the rooms' noise is there to be masked
    assert summary["records"] == {"d_qa": len(_lines(data / "d_qa.jsonl")), "d_pi": len(policy), "d_pi_noise": noisy}
    per_epoch = summary["records"]["d_qa"] + len(policy) - noisy
    assert summary["rank"] == 16 and summary["steps"] == 2 * per_epoch == len(summary["losses"])
    first, last = summary["losses"][:per_epoch], summary["losses"][per_epoch:]
    assert sum(last) / len(last) < sum(first) / len(first)  # the same records, in another order, fit better
    adapter = load_file(str(out / "adapter_model.safetensors"))
    lora_b = [weights for name, weights in adapter.items() if "lora_B" in name]
    assert lora_b and all(weights.any() for weights in lora_b)  # LoRA's B starts at zero
    merged, original = load_file(str(out / "merged" / "model.safetensors")), load_file(str(base / "model.safetensors"))
    assert merged.keys() == original.keys()
    query = "model.layers.0.self_attn.q_proj.weight"
    assert (merged[query] != original[query]).any()


def test_a_record_trains_its_replys_tokens_only_and_a_long_one_loses_its_prompts_start(
    trained: tuple[Path, Path, Path],
) -> None:
    from transformers import AutoTokenizer

    from askloop.agents.finetune import Example, _encode

    tokenizer = AutoTokenizer.from_pretrained(trained[1])
    chat = Example([{"role": "user", "content": "Here is the task.\nYou are in the middle of a room.\n>"}], "look")
    reply = [*tokenizer("look", add_special_tokens=False)["input_ids"], tokenizer.eos_token_id]
    ids, labels = _encode(tokenizer, chat, max_length=2048)
    prompt = len(ids) - len(reply)
    assert ids[prompt:] == reply and labels == [-100] * prompt + reply
    short_ids, short_labels = _encode(tokenizer, chat, max_length=len(reply) + 3)
    assert short_ids == ids[-len(reply) - 3 :] and short_labels == labels[-len(reply) - 3 :]


def test_the_same_seed_trains_the_same_adapter(trained: tuple[Path, Path, Path], tmp_path: Path) -> None:
    data, base, out = trained
    askloop("finetune", "--base", base, "--data", data, "--out", tmp_path, *TRAINING, cwd=tmp_path)
    again = json.loads((tmp_path / "finetune.json").read_text())
    assert again["losses"] == json.loads((out / "finetune.json").read_text())["losses"]
    assert (tmp_path / "adapter_model.safetensors").read_bytes() == (out / "adapter_model.safetensors").read_bytes()


@contextmanager
def transformers_serve(model: Path, log: Path) -> Iterator[str]:
    """``transformers serve`` pinned to the local ``model`` on a free loopback port, offline; its base URL."""
    port = free_port()
    command = [shutil.which("transformers", path=Path(sys.executable).parent) or "transformers", "serve", str(model)]
    with log.open("w") as output:
        process = subprocess.Popen(
            [*command, "--host", "127.0.0.1", "--port", str(port), "--device", "cpu", "--enable-log-requests"],
            env=OFFLINE,
            stdout=output,
            stderr=subprocess.STDOUT,
        )
    base = f"http://127.0.0.1:{port}/v1"
    try:
        wait_until_served(f"{base}/models", process, 120, lambda: log.read_text()[-3000:], poll_s=0.2)
        yield base
    finally:
        process.terminate()
        process.wait(timeout=20)


def test_the_merged_model_plays_an_aba_episode_through_transformers_serve(
    trained: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    _, _, out = trained
    merged, log = out / "merged", tmp_path / "serve.log"
    with transformers_serve(merged, log) as base_url:
        options = [f"base_url={base_url}", f"model={merged}", "k=0", "max_tokens=12", "timeout=120", "max_retries=1"]
        printed = askloop(
            "eval", "--agent", "aba", *(arg for option in options for arg in ("--agent-option", option)),
            "--episodes", "1", "--seed", "5", "--max-steps", "3", "--quiet",
            cwd=tmp_path, env={**OFFLINE, "ASKLOOP_DATABASE_URL": f"sqlite:///{tmp_path / 'eval.db'}"},
        )  # fmt: skip
    assert printed.startswith("aba on alfworld: success 0.0% (0/1)")
    served = log.read_text().count('"POST /v1/chat/completions HTTP/1.1" 200')
    with sqlite3.connect(tmp_path / "eval.db") as db:
        turns = db.execute("SELECT text, reply FROM turns ORDER BY id").fetchall()
        calls = db.execute("SELECT request, tokens_in, tokens_out FROM llm_calls WHERE role = 'agent'").fetchall()
    assert len(turns) == 3 and served == len(calls) == 3  # every turn asked the server, once
    for request, tokens_in, tokens_out in calls:
        assert json.loads(request)["model"] == str(merged) and tokens_in > 0 and 0 < tokens_out <= 12
    print(f"aba against the fine-tuned tiny model: {turns}")
