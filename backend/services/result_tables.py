"""The paper's results presented: as text tables (the review page), Markdown (``askloop report``) and CSV.

``results`` computes them; a text that a spreadsheet would run as a formula is made inert in the CSV.
"""

from __future__ import annotations

import csv
import io
from typing import Any

from askloop.backend.core.spreadsheet import inert
from askloop.backend.schemas.review_runs import ResultTable
from askloop.backend.services.results import Results, Stat, arm_setting, ordered, stat
from askloop.sim.arm.tasks import PAPER_SETTINGS
from askloop.sim.household.layout import TASK_TYPES


def _pm(value: Stat | None, digits: int = 1) -> str:
    return "—" if value is None else f"{value.mean:.{digits}f} ± {value.std:.{digits}f}"


def tables(results: Results) -> list[ResultTable]:
    """The tables that have episodes, in the paper's order, as text cells (``to_markdown`` and the review page)."""
    out = []
    if results.success:
        types = ordered({t for row in results.success for t in row.by_task_type}, TASK_TYPES)
        out.append(
            ResultTable(
                title="Success rate (%) by task type, mean ± std across seeds (Table 1)",
                header=["agent", "variant", "split", *types, "all", "episodes"],
                rows=[
                    [
                        row.agent,
                        row.variant,
                        row.split,
                        *(_pm(row.by_task_type.get(t)) for t in types),
                        _pm(row.all),
                        str(row.episodes),
                    ]
                    for row in results.success
                ],
            )
        )
    if results.efficiency:
        out.append(
            ResultTable(
                title="Episode length and actions, mean ± std across episodes (Table 2)",
                header=[
                    "agent",
                    "variant",
                    "length [succ]",
                    "length [all]",
                    "actions [succ]",
                    "questions [succ]",
                    "successes",
                ],
                rows=[
                    [
                        row.agent,
                        row.variant,
                        _pm(row.length_successful),
                        _pm(row.length_all),
                        _pm(row.actions_successful),
                        _pm(row.questions_successful),
                        f"{row.successes}/{row.episodes}",
                    ]
                    for row in results.efficiency
                ],
            )
        )
    if results.multiround:
        out.append(
            ResultTable(
                title="Multiround reward after T turns, mean ± std across seeds (Figure 2); questions per successful "
                "episode (a task done), across episodes",
                header=["agent", "split", "T", "reward", "questions [succ]", "successful"],
                rows=[
                    [p.agent, p.split, str(p.turns), _pm(p.reward, 2), _pm(p.questions_successful, 2), str(p.successes)]
                    for p in results.multiround
                ],
            )
        )
    if results.arm:
        settings = ordered({row.setting for row in results.arm}, [arm_setting(t, p) for t, p in PAPER_SETTINGS])
        cells = {(row.agent, row.setting): row for row in results.arm}
        out.append(
            ResultTable(
                title="Arm success rate (%) per task and setting, mean ± std across seeds (Figure 3)",
                header=["agent", *settings],
                rows=[
                    [agent, *(_pm(cells[agent, s].success) if (agent, s) in cells else "—" for s in settings)]
                    for agent in sorted({row.agent for row in results.arm})
                ],
            )
        )
    if results.rooms:
        types = ordered({t for row in results.rooms for t in row.by_task_type}, TASK_TYPES)
        out.append(
            ResultTable(
                title="Rooms: episodes per task type, by split and dialect",
                header=["agent", "variant", "split", "dialect", *types, "episodes", "seeds"],
                rows=[
                    [
                        row.agent,
                        row.variant,
                        row.split,
                        row.dialect,
                        *(str(row.by_task_type.get(t, 0)) for t in types),
                        str(row.episodes),
                        str(row.seeds),
                    ]
                    for row in results.rooms
                ],
            )
        )
    return out


def to_markdown(results: Results) -> str:
    """The tables as Markdown, one section per table or figure that has episodes."""
    out = [
        f"{results.episodes} episodes"
        + (f"; skipped (not finished): {len(results.skipped)}" if results.skipped else "")
    ]
    for table in tables(results):
        out += ["", f"## {table.title}", ""]
        out += [
            "| " + " | ".join(table.header) + " |",
            "|" + "|".join(" --- " for _ in table.header) + "|",
            *("| " + " | ".join(row) + " |" for row in table.rows),
        ]
    return "\n".join(out) + "\n"


CSV_HEADER = ("table", "agent", "variant", "split", "group", "turns", "metric", "mean", "std", "n")


def csv_rows(results: Results) -> list[tuple[Any, ...]]:
    """Every figure as one long table: which table, whose, which cell, the metric, mean, std and n."""
    rows: list[tuple[Any, ...]] = []

    def add(table: str, agent: str, variant: str, split: str, group: str, turns: str, metric: str, value: Stat) -> None:
        rows.append((table, agent, variant, split, group, turns, metric, value.mean, value.std, value.n))

    for row in results.success:
        for task_type, value in [*row.by_task_type.items(), ("all", row.all)]:
            add("success", row.agent, row.variant, row.split, task_type, "", "success_pct", value)
    for eff in results.efficiency:
        for metric in ("length_successful", "length_all", "actions_successful", "questions_successful"):
            value = getattr(eff, metric)
            if value is not None:
                add("efficiency", eff.agent, eff.variant, "", "", "", metric, value)
    for point in results.multiround:
        figures: tuple[tuple[str, Stat | None], ...] = (
            ("reward", point.reward),
            ("questions_successful", point.questions_successful),
        )
        for metric, figure in figures:
            if figure is not None:
                add("multiround", point.agent, "multiround", point.split, "", str(point.turns), metric, figure)
    for arm in results.arm:
        add("arm", arm.agent, "", "", arm.setting, "", "success_pct", arm.success)
    for room in results.rooms:
        for task_type, count in room.by_task_type.items():
            metric = f"episodes ({room.dialect})"
            add("rooms", room.agent, room.variant, room.split, task_type, "", metric, stat([count]))
    return rows


def to_csv(results: Results) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_HEADER)
    writer.writerows(map(inert, csv_rows(results)))
    return buffer.getvalue()
