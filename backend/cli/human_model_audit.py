"""``askloop human-model-audit``: the rule-based human model scored against the world's own facts."""

from __future__ import annotations

import argparse

from askloop.backend.cli import arguments


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop human-model-audit``, its options and its handler, to ``commands``."""
    audit = commands.add_parser(
        "human-model-audit",
        help="score the rule-based human model against the world's own facts, on questions phrased in many ways",
    )
    audit.add_argument("--rooms", type=arguments.count, default=8, help="how many rooms; default 8")
    audit.add_argument("--questions", type=arguments.count, default=5, help="questions asked in each room; default 5")
    audit.add_argument("--seed", type=arguments.seed, default=0, help="the first room's seed; default 0")
    audit.set_defaults(handler=audit_command)


def audit_command(args: argparse.Namespace) -> int:
    from askloop.sim.household.audit import audit

    print(audit(rooms=args.rooms, questions=args.questions, seed=args.seed).line())
    return 0
