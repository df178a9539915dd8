"""The options and client of commands that talk to an askloop server (``--server``, ``--token``)."""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import httpx


def server_client(args: argparse.Namespace) -> httpx.Client:
    """A client of the server ``--server`` names, with the token of ``--token`` or ``ASKLOOP_TOKEN``."""
    import httpx

    token = args.token or os.environ.get("ASKLOOP_TOKEN") or ""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=args.server.rstrip("/"), headers=headers, timeout=30)


TOKEN_HINT = "give the researcher token or an evaluator API key with --token or ASKLOOP_TOKEN"


def refusal(response: httpx.Response) -> str:
    """Why the server refused: its error's ``detail``, else the status and the start of the body; a 401 says how to
    give a token."""
    try:
        why = str(response.json()["detail"])
    except (ValueError, KeyError, TypeError):
        why = f"HTTP {response.status_code}: {response.text[:200]}"
    return f"{why} ({TOKEN_HINT})" if response.status_code == 401 else why


def add_server_options(command: argparse.ArgumentParser, server_help: str) -> None:
    command.add_argument("--server", metavar="URL", help=server_help)
    command.add_argument(
        "--token", help="the server's researcher token or an evaluator API key (default: ASKLOOP_TOKEN)"
    )
