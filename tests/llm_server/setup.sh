#!/usr/bin/env bash
# llama.cpp's OpenAI-compatible server (llama-cpp-python[server], built from its source on PyPI: about 20 minutes of
# two cores the first time) and a tiny Llama made here, in a cache outside the clone that later runs reuse.
# Prints the model's path last. Nothing is downloaded but the packages.
set -euo pipefail
CACHE="${ASKLOOP_LLAMA_CACHE:-$HOME/.cache/askloop-llama}"
VERSION="${LLAMA_CPP_PYTHON_VERSION:-0.3.38}"
HERE="$(cd "$(dirname "$0")" && pwd)"
VENV="$CACHE/venv-$VERSION"
mkdir -p "$CACHE"
if [ ! -x "$VENV/bin/python" ] || [ ! -f "$VENV/.built" ]; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet --upgrade pip
    "$VENV/bin/pip" download --quiet --no-deps --no-binary :all: --dest "$CACHE/sdist" "llama-cpp-python==$VERSION"
    rm -rf "$CACHE/src-$VERSION" && mkdir -p "$CACHE/src-$VERSION"
    tar -xzf "$CACHE/sdist/llama_cpp_python-$VERSION.tar.gz" -C "$CACHE/src-$VERSION" --strip-components=1
    echo "building llama-cpp-python $VERSION from source (about 20 minutes the first time)" >&2
    CMAKE_BUILD_PARALLEL_LEVEL=2 "$VENV/bin/pip" install --quiet "$CACHE/src-$VERSION[server]"
    # The tiny model's makers: torch, transformers, sentencepiece, and llama.cpp's converter from the same source.
    # Only pip's own configured sources: torch's CPU build where they hold one (plain "torch" can be a CUDA build that
    # pulls in gigabytes of NVIDIA libraries), else whichever torch they have. ASKLOOP_TORCH names another.
    "$VENV/bin/pip" install --quiet "${ASKLOOP_TORCH:-torch==2.13.0+cpu}" || "$VENV/bin/pip" install --quiet torch
    "$VENV/bin/pip" install --quiet transformers sentencepiece safetensors protobuf "$CACHE/src-$VERSION/vendor/llama.cpp/gguf-py"
    touch "$VENV/.built"
fi
# Named by its maker's hash: a model an earlier make_tiny_model.py made is made again, not reused.
TINY="$CACHE/tiny-llama-$(sha256sum "$HERE/make_tiny_model.py" | cut -c1-12)"
MODEL="$TINY.gguf"
if [ ! -f "$MODEL" ]; then
    "$VENV/bin/python" "$HERE/make_tiny_model.py" "$TINY-hf"
    "$VENV/bin/python" "$CACHE/src-$VERSION/vendor/llama.cpp/convert_hf_to_gguf.py" "$TINY-hf" \
        --outfile "$MODEL" --outtype f32 >&2
fi
echo "$VENV/bin/python"
echo "$MODEL"
