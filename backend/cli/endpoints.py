"""``askloop endpoints``: the model endpoints the server may call for evaluators, registered in the database."""

from __future__ import annotations

import argparse
import sys

from askloop.backend.core.config import get_settings


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop endpoints``, its options and its handler, to ``commands``."""
    endpoints = commands.add_parser("endpoints", help="the model endpoints evaluators may name: add, list, remove")
    actions = endpoints.add_subparsers(dest="action", required=True)
    register = actions.add_parser("add", help="register an endpoint by name")
    register.add_argument("name", help="the name requests give it by (letters, digits, . _ -)")
    register.add_argument("--base-url", required=True, help="the OpenAI-compatible API, http(s)://...")
    register.add_argument("--model", required=True, help="the model's name at that endpoint")
    register.add_argument("--api-key-env", help="the environment variable holding its API key (read by the server)")
    actions.add_parser("list", help="every registered endpoint")
    remove = actions.add_parser("remove", help="remove an endpoint (runs started with it keep it)")
    remove.add_argument("name", help="the registered endpoint's name")
    endpoints.set_defaults(handler=endpoints_command)


def endpoints_command(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from askloop.backend.cli.arguments import one_line
    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.core.migrate import upgrade_database
    from askloop.backend.schemas.endpoints import EndpointCreate
    from askloop.backend.services import endpoints
    from askloop.sim.errors import AskloopError

    if args.action == "add":
        fields = {"name": args.name, "base_url": args.base_url, "model": args.model, "api_key_env": args.api_key_env}
        try:
            body = EndpointCreate.model_validate(fields)
        except ValidationError as error:
            print(f"askloop endpoints: {one_line(error)}", file=sys.stderr)
            return 2
    database_url = get_settings().database_url
    upgrade_database(database_url)
    engine = make_engine(database_url)
    try:
        with make_session_factory(engine)() as session:
            if args.action == "add":
                row = endpoints.register(session, body)
                print(f"endpoint {row.name}: {row.model} at {row.base_url}")
            elif args.action == "list":
                for row in endpoints.all_endpoints(session):
                    key = f"key in ${row.api_key_env}" if row.api_key_env else "no key"
                    print(f"{row.name}\t{row.base_url}\t{row.model}\t{key}")
            elif endpoints.remove(session, args.name) is None:
                print(f"askloop endpoints: no endpoint is named {args.name!r}", file=sys.stderr)
                return 2
            else:
                print(f"endpoint {args.name} is removed")
    except AskloopError as error:
        print(f"askloop endpoints: {error}", file=sys.stderr)
        return 2
    finally:
        engine.dispose()
    return 0
