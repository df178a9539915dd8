"""``askloop export``: the rows of a table for the episodes the filters select, as JSONL or CSV on stdout."""

from __future__ import annotations

import argparse
import sys

from pydantic import ValidationError

from askloop.backend.cli import arguments
from askloop.backend.core.config import get_settings


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop export``, its options and its handler, to ``commands``."""
    from askloop.backend.schemas.filters import EpisodeFilters
    from askloop.backend.services.exports import TABLES

    exporting = commands.add_parser(
        "export", help="write the rows of a table for the episodes the filters select to stdout (JSONL or CSV)"
    )
    exporting.add_argument("--table", required=True, choices=TABLES, help="aba-ft: the ABA-FT records (JSONL)")
    exporting.add_argument(
        "--format", default="jsonl", choices=["jsonl", "csv"], help="JSON lines or CSV; default jsonl"
    )
    for name, filter_field in EpisodeFilters.model_fields.items():
        exporting.add_argument(f"--{name.replace('_', '-')}", dest=name, help=filter_field.description)
    exporting.set_defaults(handler=export_command)


def export_command(args: argparse.Namespace) -> int:
    from askloop.backend.core.db import make_engine
    from askloop.backend.schemas.filters import EpisodeFilters
    from askloop.backend.services.exports import ExportError, export

    given = {name: getattr(args, name) for name in EpisodeFilters.model_fields if getattr(args, name) is not None}
    try:
        filters = EpisodeFilters.model_validate(given)
    except ValidationError as error:
        print(f"askloop export: {arguments.one_line(error)}", file=sys.stderr)
        return 2
    engine = make_engine(get_settings().database_url)
    try:
        for chunk in export(engine, args.table, args.format, filters):
            sys.stdout.buffer.write(chunk)
        sys.stdout.buffer.flush()
    except ExportError as error:
        print(f"askloop export: {error}", file=sys.stderr)
        return 2
    finally:
        engine.dispose()
    return 0
