"""A tiny Llama for llama.cpp's server, made locally: 2 layers 64 wide, its SentencePiece tokenizer trained on the
shipped examples' transcripts; randomly initialised from a fixed seed (it need only speak the protocol, not sense).

Run by setup.sh in the cache's own environment: ``python make_tiny_model.py OUT_DIR`` (a Hugging Face model folder,
which llama.cpp's ``convert_hf_to_gguf.py`` turns into a GGUF file)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import sentencepiece
import torch
from transformers import LlamaConfig, LlamaForCausalLM

EXAMPLES = Path(__file__).resolve().parents[2] / "agents" / "examples"


def example_lines() -> list[str]:
    """Every string in the shipped examples, one line each: the text the agents' prompts are made of."""
    lines: list[str] = []

    def walk(value: object) -> None:
        if isinstance(value, str):
            lines.extend(line for line in value.splitlines() if line.strip())
        elif isinstance(value, dict):
            for item in value.values():
                walk(item)
        elif isinstance(value, list):
            for item in value:
                walk(item)

    for path in sorted(EXAMPLES.glob("*.json")):
        walk(json.loads(path.read_text()))
    return lines


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    corpus = out / "corpus.txt"
    corpus.write_text("\n".join(example_lines()) + "\n")
    sentencepiece.SentencePieceTrainer.train(
        input=str(corpus),
        model_prefix=str(out / "tokenizer"),
        vocab_size=1000,
        model_type="bpe",
        byte_fallback=True,
        bos_id=1,
        eos_id=2,
        unk_id=0,
        pad_id=-1,
    )
    # The vocabulary's size from SentencePiece itself: transformers 5's LlamaTokenizer(vocab_file=...) ignores the
    # file and has 3 tokens, and a model of 3 rows gets a GGUF without the <0xXX> byte tokens that llama.cpp needs.
    vocab_size = sentencepiece.SentencePieceProcessor(model_file=str(out / "tokenizer.model")).vocab_size()
    torch.manual_seed(0)
    config = LlamaConfig(
        vocab_size=vocab_size,
        hidden_size=64,
        intermediate_size=128,
        num_hidden_layers=2,
        num_attention_heads=4,
        num_key_value_heads=4,
        max_position_embeddings=4096,
        bos_token_id=1,
        eos_token_id=2,
    )
    LlamaForCausalLM(config).save_pretrained(out, safe_serialization=True)
    # What llama.cpp's converter reads beside tokenizer.model: the special tokens, and a BOS before every prompt.
    special = {"bos_token": "<s>", "eos_token": "</s>", "unk_token": "<unk>", "add_bos_token": True}
    (out / "tokenizer_config.json").write_text(json.dumps(special, indent=2) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
