"""``askloop keys``: the evaluators' API keys, made, listed, given quotas and revoked in the database."""

from __future__ import annotations

import argparse
import sys

from askloop.backend.cli import arguments
from askloop.backend.cli.database import database_session
from askloop.backend.core.config import get_settings

QUOTA_HELP = (
    "a quota of the key, name=N (name=default: the server's); names: live_episodes, live_arm_episodes, "
    "queued_run_items, runs_at_once, episodes_per_minute"
)


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop keys``, its options and its handler, to ``commands``."""
    keys = commands.add_parser("keys", help="evaluator API keys: create, list, set quotas, revoke")
    key_actions = keys.add_subparsers(dest="action", required=True)
    create_key = key_actions.add_parser("create", help="make a key and print it (once)")
    create_key.add_argument("--name", required=True, type=arguments.key_name, help="who holds the key")
    create_key.add_argument("--quota", action="append", default=[], type=arguments.quota, help=QUOTA_HELP)
    key_actions.add_parser("list", help="every key with its quotas, without the keys themselves")
    quota = key_actions.add_parser("quota", help="set a key's quotas")
    quota.add_argument("key_id", type=arguments.count, help="the key's id (askloop keys list)")
    quota.add_argument("quotas", nargs="+", type=arguments.quota, help=QUOTA_HELP)
    revoke = key_actions.add_parser("revoke", help="refuse a key from now on")
    revoke.add_argument("key_id", type=arguments.count, help="the key's id (askloop keys list)")
    keys.set_defaults(handler=keys_command)


def keys_command(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from askloop.backend.core import auth
    from askloop.backend.schemas.access import KeyQuotas
    from askloop.backend.services import quotas
    from askloop.backend.services.key_revocation import revoke_key_from_the_command_line

    settings = get_settings()
    try:
        change = KeyQuotas.model_validate(dict(getattr(args, "quotas", None) or getattr(args, "quota", [])))
    except ValidationError as error:
        print(f"askloop keys: {arguments.one_line(error)}", file=sys.stderr)
        return 2
    with database_session() as session:
        if args.action == "create":
            row, key = auth.create_key(session, args.name, quotas.updated(None, change))
            print(f"evaluator key {row.id} ({row.name}); it is shown this once:\n{key}")
        elif args.action == "list":
            for row in auth.list_keys(session):
                revoked = f"revoked {row.revoked_at:%Y-%m-%d %H:%M}" if row.revoked_at else "active"
                limits = " ".join(f"{name}={n}" for name, n in quotas.limits(row.quotas, settings).items())
                print(f"{row.id}\t{row.name}\tcreated {row.created_at:%Y-%m-%d %H:%M}\t{revoked}\t{limits}")
        else:
            changed = (
                quotas.set_key_quotas(session, args.key_id, change)
                if args.action == "quota"
                else revoke_key_from_the_command_line(session, settings.database_url, args.key_id)
            )
            if changed is None:
                print(f"askloop keys: there is no key {args.key_id}", file=sys.stderr)
                return 2
            done = (
                "is revoked"
                if args.action == "revoke"
                else "has the quotas "
                + " ".join(f"{name}={n}" for name, n in quotas.limits(changed.quotas, settings).items())
            )
            print(f"evaluator key {changed.id} ({changed.name}) {done}")
    return 0
