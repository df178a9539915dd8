"""``askloop human-model-audit``: a human model scored against the world's own facts, as the paper measured its own (8
rooms, 5 questions each): the rule-based model, and with ``--answerer llm_model`` the LLM human model beside it."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from askloop.backend.cli import arguments
from askloop.backend.cli.database import database_session


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop human-model-audit``, its options and its handler, to ``commands``."""
    audit = commands.add_parser(
        "human-model-audit",
        help="score a human model (the rule-based one, or the LLM human model beside it) against the world's own "
        "facts, on questions phrased in many ways",
    )
    audit.add_argument("--rooms", type=arguments.count, default=8, help="how many rooms; default 8")
    audit.add_argument("--questions", type=arguments.count, default=5, help="questions asked in each room; default 5")
    audit.add_argument("--seed", type=arguments.seed, default=0, help="the first room's seed; default 0")
    audit.add_argument(
        "--answerer",
        default="model",
        choices=["model", "llm_model"],
        help="the rule-based human model (default), or the LLM human model too, on --endpoint",
    )
    audit.add_argument(
        "--endpoint",
        metavar="NAME",
        help="with llm_model: a registered endpoint (askloop endpoints add), of the database ASKLOOP_DATABASE_URL names",
    )
    arguments.add_endpoint_options(audit, required=False, when="with llm_model, instead of --endpoint: ")
    audit.set_defaults(handler=audit_command)


def audit_command(args: argparse.Namespace) -> int:
    from askloop.sim.household.audit import audit

    if args.answerer == "model":
        print(audit(rooms=args.rooms, questions=args.questions, seed=args.seed).line())
        return 0
    endpoint, refusal = _endpoint(args)
    if endpoint is None:
        print(f"askloop human-model-audit: {refusal}", file=sys.stderr)
        return 2
    from askloop.agents.llm_calls import LLMCallError
    from askloop.agents.llm_human import LLMHumanModel

    try:
        model = LLMHumanModel(**endpoint)
        measured = audit(
            rooms=args.rooms,
            questions=args.questions,
            seed=args.seed,
            answerer=lambda question, facts: model.answer(facts, question),
            who=f"LLM human model ({endpoint['model']})",
        )
    except ValueError as error:
        print(f"askloop human-model-audit: {error}", file=sys.stderr)
        return 2
    except LLMCallError as error:
        print(f"askloop human-model-audit: the endpoint failed: {error}", file=sys.stderr)
        return 1
    print(measured.line())
    print(audit(rooms=args.rooms, questions=args.questions, seed=args.seed, who="rule-based human model").line())
    return 0


def _endpoint(args: argparse.Namespace) -> tuple[dict[str, Any] | None, str]:
    """The LLM human model's ``base_url``, ``model`` and ``api_key_env``: the registered endpoint ``--endpoint`` names,
    or those given directly; else None and why."""
    given = {key: value for key, value in arguments.endpoint_options(args).items() if value is not None}
    if args.endpoint is None:
        if "base_url" in given and "model" in given:
            return given, ""
        return (
            None,
            "--answerer llm_model needs --endpoint NAME (a registered endpoint) or --base-url URL and --model NAME",
        )
    if given:
        options = ", ".join(f"--{key.replace('_', '-')}" for key in given)
        return None, f"give --endpoint NAME (a registered endpoint) or {options}, not both"
    from askloop.backend.services.endpoints import registered_fields

    with database_session() as session:
        registered = registered_fields(session, args.endpoint)
    if registered is None:
        return None, (
            f"--endpoint: no endpoint is registered as {args.endpoint!r} in the database ASKLOOP_DATABASE_URL names "
            "(askloop endpoints add registers one, askloop endpoints list shows them; or give --base-url URL and "
            "--model NAME)"
        )
    return registered, ""
