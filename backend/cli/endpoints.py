"""``askloop endpoints``: the model endpoints the server may call for evaluators, registered in the database."""

from __future__ import annotations

import argparse
import sys

from askloop.backend.cli import arguments
from askloop.backend.cli.database import database_session


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop endpoints``, its options and its handler, to ``commands``."""
    endpoints = commands.add_parser("endpoints", help="the model endpoints evaluators may name: add, list, remove")
    actions = endpoints.add_subparsers(dest="action", required=True)
    register = actions.add_parser("add", help="register an endpoint by name")
    register.add_argument("name", help="the name requests give it by (letters, digits, . _ -)")
    arguments.add_endpoint_options(register, required=True)
    actions.add_parser("list", help="every registered endpoint")
    remove = actions.add_parser("remove", help="remove an endpoint (runs started with it keep it)")
    remove.add_argument("name", help="the registered endpoint's name")
    endpoints.set_defaults(handler=endpoints_command)


def endpoints_command(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from askloop.backend.schemas.endpoints import EndpointCreate
    from askloop.backend.services import endpoints
    from askloop.sim.errors import AskloopError

    if args.action == "add":
        try:
            body = EndpointCreate.model_validate({"name": args.name, **arguments.endpoint_options(args)})
        except ValidationError as error:
            print(f"askloop endpoints: {arguments.one_line(error)}", file=sys.stderr)
            return 2
    try:
        with database_session() as session:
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
    return 0
