"""The types of the commands' arguments, and a refused request's problems in one line."""

from __future__ import annotations

import argparse
import json
from typing import Any

from pydantic import ValidationError


def one_line(error: ValidationError) -> str:
    """A pydantic error as one line: ``params.x: Input should be a valid integer``."""

    def where(loc: tuple[int | str, ...]) -> str:
        return ".".join(str(part) for part in loc[1:] or loc if part != "[key]")  # loc[0] is the env tag

    return "; ".join(f"{where(problem['loc'])}: {problem['msg']}" for problem in error.errors())


def add_endpoint_options(command: argparse.ArgumentParser, *, required: bool, when: str = "") -> None:
    """Add ``--base-url``, ``--model`` and ``--api-key-env``: an OpenAI-compatible endpoint given directly (``when``
    says when they apply, as the start of each one's help)."""
    command.add_argument(
        "--base-url",
        required=required,
        metavar="URL",
        help=f"{when}the OpenAI-compatible API's base URL, http(s)://...",
    )
    command.add_argument("--model", required=required, help=f"{when}the model's name at that address")
    command.add_argument(
        "--api-key-env", metavar="VAR", help=f"{when}the environment variable holding its API key (never the key)"
    )


def endpoint_options(args: argparse.Namespace) -> dict[str, str | None]:
    """What ``add_endpoint_options`` added, as an endpoint's fields (None where not given)."""
    return {"base_url": args.base_url, "model": args.model, "api_key_env": args.api_key_env}


def param(text: str) -> tuple[str, int]:
    name, _, value = text.partition("=")
    try:
        return name, int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected name=integer, like x=4, not {text!r}") from None


def agent_option(text: str) -> tuple[str, Any]:
    """``key=value``; the value is read as JSON when it is JSON (``recall=true``, ``temperature=0.2``), else as text."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected key=value, like recall=true, not {text!r}")
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value


def quota(text: str) -> tuple[str, int | None]:
    """``name=N``, a key's quota (``name=default``: the server's)."""
    name, sep, value = text.partition("=")
    if sep and value == "default":
        return name, None
    try:
        return name, count(value, least=0)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected name=integer (or name=default), like live_episodes=20, not {text!r}"
        ) from None


def key_name(text: str) -> str:
    if not 1 <= len(text) <= 64 or not text.isprintable():
        raise argparse.ArgumentTypeError(f"a key's name is 1 to 64 printable characters, not {text!r}")
    return text


def count(text: str, least: int = 1) -> int:
    try:
        number = int(text)
    except ValueError:
        number = least - 1
    if number < least:
        raise argparse.ArgumentTypeError(f"expected an integer of at least {least}, not {text!r}")
    return number


def seed(text: str) -> int:
    return count(text, least=0)


def seed_list(text: str) -> list[int]:
    return [seed(part.strip()) for part in text.split(",")]


def probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability from 0 to 1, not {text!r}")
    return value
