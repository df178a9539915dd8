"""``askloop human-model-audit``: a human model scored against the world's own facts, as the paper measured its own (8
rooms, 5 questions each): the rule-based model, and with ``--answerer llm_model`` the LLM human model beside it."""

from __future__ import annotations

import argparse
import sys

from askloop.backend.cli import arguments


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
    audit.add_argument("--endpoint", metavar="URL", help="with llm_model: the OpenAI-compatible API's base URL")
    audit.add_argument("--model", help="with llm_model: the model's name at the endpoint")
    audit.add_argument("--api-key-env", metavar="VAR", help="with llm_model: the variable holding the API key")
    audit.set_defaults(handler=audit_command)


def audit_command(args: argparse.Namespace) -> int:
    from askloop.sim.household.audit import audit

    if args.answerer == "model":
        print(audit(rooms=args.rooms, questions=args.questions, seed=args.seed).line())
        return 0
    if not args.endpoint or not args.model:
        print("askloop human-model-audit: --answerer llm_model needs --endpoint URL and --model NAME", file=sys.stderr)
        return 2
    from askloop.agents.llm_client import LLMCallError
    from askloop.agents.llm_human import LLMHumanModel

    endpoint = {"base_url": args.endpoint, "model": args.model, "api_key_env": args.api_key_env}
    try:
        model = LLMHumanModel(**{key: value for key, value in endpoint.items() if value is not None})
        measured = audit(
            rooms=args.rooms,
            questions=args.questions,
            seed=args.seed,
            answerer=lambda question, facts: model.answer(facts, question),
            who=f"LLM human model ({args.model})",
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
