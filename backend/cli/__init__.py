"""The ``askloop`` command: serve the API, evaluate agents in-process through the same service, manage API keys."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import NoReturn

from askloop.backend.cli import (
    dataset,
    endpoints,
    evaluate,
    export,
    finetune,
    human_model_audit,
    keys,
    report,
    serve,
    worker,
)

COMMANDS = (serve, keys, endpoints, evaluate, report, worker, dataset, finetune, human_model_audit, export)
DESCRIPTION = (
    "askloop: serve the API and the pages, play agents' episodes in-process or as runs on a server, report the runs, "
    "and manage the evaluators' API keys and the model endpoints they may name. askloop COMMAND --help tells a command's options."
)
"""One module a command, in the order ``askloop --help`` lists them; each adds its parser and handler."""


class _Parser(argparse.ArgumentParser):
    """A bad option gets one line naming the problem, not the usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def parser() -> argparse.ArgumentParser:
    root = _Parser(prog="askloop", description=DESCRIPTION)
    commands = root.add_subparsers(dest="command", required=True, title="commands", metavar="COMMAND")
    for command in COMMANDS:
        command.add(commands)
    return root


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    args = parser().parse_args(argv)
    sys.exit(args.handler(args))
