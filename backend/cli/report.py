"""``askloop report``: a summary row per run and the paper's tables, from the database or a server."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from askloop.backend.cli import remote
from askloop.backend.cli.database import database_session

if TYPE_CHECKING:
    from askloop.backend.services.results import Results


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop report``, its options and its handler, to ``commands``."""
    report = commands.add_parser(
        "report", help="the results of evaluation runs: the paper's tables as Markdown (and CSV, PNG charts)"
    )
    report.add_argument(
        "run_ids", nargs="+", metavar="RUN_ID", help="the runs' ids, as askloop eval and GET /api/runs give them"
    )
    report.add_argument("--csv", metavar="FILE", help="also write the paper's tables as CSV")
    report.add_argument(
        "--png", metavar="DIR", help="also draw the paper's charts (success.png, multiround.png, arm.png)"
    )
    remote.add_server_options(report, "read the runs from this askloop server instead of the database")
    report.set_defaults(handler=report_command)


def _read_runs(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[tuple[str, Results]]]:
    """Each run as ``GET /api/runs/{id}`` gives it, with its results so far, and the paper's tables over all the
    runs' episodes together: from the database, or from ``--server``'s comparison (the review's, for the researcher;
    an evaluator's key gets each run's tables apart)."""
    from askloop.backend.services.results import Results

    if args.server:
        with remote.server_client(args) as client:
            runs = []
            for run_id in args.run_ids:
                response = client.get(f"/api/runs/{run_id}")
                if response.status_code != 200:
                    raise ValueError(f"run {run_id}: {remote.refusal(response)}")
                run = response.json()
                run["results"] = client.get(f"/api/runs/{run_id}/results").raise_for_status().json()
                runs.append(run)
            if len(runs) > 1:
                together = client.get("/api/review/comparison", params=[("runs", run_id) for run_id in args.run_ids])
                if together.status_code != 403:  # an evaluator's key: each run's tables apart
                    results = together.raise_for_status().json()["results"]
                    return runs, [(_title(args.run_ids), Results.model_validate(results))]
        return runs, [(f"run {run['id']}", Results.model_validate(run["results"]["tables"])) for run in runs]
    from askloop.backend.services import runs as run_service

    with database_session(migrate=False) as session:
        found = []
        for run_id in args.run_ids:
            try:
                public = run_service.public(session, run_service.get(session, run_id))
            except run_service.RunNotFoundError as error:
                raise ValueError(str(error)) from None
            found.append({**public.model_dump(mode="json"), "results": run_service.results(session, run_id)})
        return found, [(_title(args.run_ids), run_service.paper_results(session, *args.run_ids))]


def _title(run_ids: list[str]) -> str:
    return f"run{'s' if len(run_ids) > 1 else ''} {', '.join(run_ids)}"


def report_command(args: argparse.Namespace) -> int:
    """A summary row per run, then the paper's tables (Markdown); ``--csv`` writes those tables, ``--png`` their charts.
    With no finished episode it says so, and writes no file."""
    import httpx

    from askloop.backend.services.result_charts import charts
    from askloop.backend.services.result_tables import to_csv, to_markdown
    from askloop.backend.services.runs import SUMMARY_COLUMNS, summary_row

    try:
        runs, tables = _read_runs(args)
    except (ValueError, httpx.HTTPError) as error:
        print(f"askloop report: {error}", file=sys.stderr)
        return 2
    print("| " + " | ".join(SUMMARY_COLUMNS) + " |")
    print("|" + "---|" * len(SUMMARY_COLUMNS))
    for run in runs:
        print("| " + " | ".join(summary_row(run)) + " |")
    if not any(results.episodes for _, results in tables):
        print(f"\naskloop report: no episode of {_title(args.run_ids)} is finished yet: no tables", file=sys.stderr)
        if args.csv or args.png:
            print("askloop report: nothing written (--csv, --png): report again once episodes finish", file=sys.stderr)
        return 0
    for title, results in tables:
        print(f"\n## {title}\n\n{to_markdown(results)}")
    if args.csv:
        written = [to_csv(results).splitlines() for _, results in tables]
        Path(args.csv).write_text("\n".join(written[0][:1] + [row for rows in written for row in rows[1:]]) + "\n")
    if args.png:
        drawn = {
            ("" if len(tables) == 1 else title.removeprefix("run ") + "-") + name: png
            for title, results in tables
            for name, png in charts(results).items()
        }
        if not drawn:
            print("askloop report: these episodes have no chart (--png): nothing drawn", file=sys.stderr)
        for name, png in drawn.items():
            Path(args.png).mkdir(parents=True, exist_ok=True)
            (Path(args.png) / name).write_bytes(png)
    return 0
