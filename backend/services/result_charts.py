"""The paper's figures as PNG charts (Figure 2, Figure 3 and the success rates of Table 1), drawn with matplotlib.

Every axis is labelled, the legend sits right of the plot (never over a bar or a point), turns are
whole numbers, and a bar at 0 is marked by a line and its value, so that it is not mistaken for a
bar with no episodes (which is left out, and said so in the legend's title).
"""

from __future__ import annotations

import io
from collections import defaultdict
from collections.abc import Callable
from typing import Any

from askloop.backend.services.result_stats import Stat
from askloop.backend.services.results import MultiroundPoint, Results, arm_setting, ordered
from askloop.sim.arm.tasks import PAPER_SETTINGS
from askloop.sim.household.layout import TASK_TYPES

CHARTS = {
    "success.png": "Success rate by task type (%)",
    "multiround.png": "Multiround reward after T turns",
    "arm.png": "Arm success rate per setting (%)",
}
"""Each chart's file name and title: Table 1, Figure 2 and Figure 3."""
ZERO_LW = 3.0
"""The width of the line that marks a bar at 0."""


def chart_names(results: Results) -> list[str]:
    """The charts that ``results`` has episodes for, without drawing them."""
    present = {"success.png": results.success, "multiround.png": results.multiround, "arm.png": results.arm}
    return [name for name, rows in present.items() if rows]


def figure(results: Results, name: str) -> Any:
    """One chart as a matplotlib ``Figure``, a name of ``chart_names(results)`` (``KeyError`` for another)."""
    if name not in chart_names(results):
        raise KeyError(name)
    return _DRAW[name](results)


def chart(results: Results, name: str) -> bytes:
    """One PNG chart, a name of ``chart_names(results)`` (``KeyError`` for another)."""
    return _png(figure(results, name))


def charts(results: Results) -> dict[str, bytes]:
    """PNG charts, by file name: ``success.png`` (Table 1), ``multiround.png`` (Figure 2), ``arm.png`` (Figure 3)."""
    return {name: chart(results, name) for name in chart_names(results)}


def _success_chart(results: Results) -> Any:
    types = ordered({t for row in results.success for t in row.by_task_type}, TASK_TYPES)
    series = {
        f"{row.agent} [{row.answerer}] {row.variant} {row.split}": [*(row.by_task_type.get(t) for t in types), row.all]
        for row in results.success
    }
    return _bars(CHARTS["success.png"], [*types, "all"], series, xlabel="task type", ylabel="success rate (%)")


def _multiround_chart(results: Results) -> Any:
    from matplotlib.ticker import MaxNLocator

    drawn, axes = _figure()
    for (agent, answerer, split), points in _group_points(results.multiround).items():
        axes.errorbar(
            [p.turns for p in points],
            [p.reward.mean for p in points],
            yerr=[p.reward.std for p in points],
            marker="o",
            capsize=3,
            label=f"{agent} [{answerer}] {split}",
        )
    axes.set(title=CHARTS["multiround.png"], xlabel="T (turns)", ylabel="reward (tasks done)")
    axes.xaxis.set_major_locator(MaxNLocator(integer=True))
    _legend(drawn)
    return drawn


def _arm_chart(results: Results) -> Any:
    settings = ordered({row.setting for row in results.arm}, [arm_setting(t, p) for t, p in PAPER_SETTINGS])
    cells = {(row.agent, row.answerer, row.setting): row.success for row in results.arm}
    whose = dict.fromkeys((row.agent, row.answerer) for row in results.arm)  # in the results' order
    series = {f"{agent} [{answerer}]": [cells.get((agent, answerer, s)) for s in settings] for agent, answerer in whose}
    return _bars(CHARTS["arm.png"], settings, series, xlabel="setting", ylabel="success rate (%)")


def _group_points(points: list[MultiroundPoint]) -> dict[tuple[str, str, str], list[MultiroundPoint]]:
    grouped: dict[tuple[str, str, str], list[MultiroundPoint]] = defaultdict(list)
    for point in points:
        grouped[point.agent, point.answerer, point.split].append(point)
    return grouped


def _figure() -> tuple[Any, Any]:
    from matplotlib.figure import Figure  # not pyplot: no global state, safe in server threads (Agg canvas)

    drawn = Figure(figsize=(9, 4.5), dpi=100, layout="constrained")
    return drawn, drawn.subplots()


def _bars(title: str, labels: list[str], series: dict[str, list[Stat | None]], *, xlabel: str, ylabel: str) -> Any:
    """Grouped bars of percentages: a group per label, a bar per series (none where a series has no episodes)."""
    drawn, axes = _figure()
    width = 0.8 / max(len(series), 1)
    for number, (name, values) in enumerate(series.items()):
        positions = [i + (number - (len(series) - 1) / 2) * width for i in range(len(labels))]
        present = [(x, v) for x, v in zip(positions, values, strict=True) if v is not None]
        bars = axes.bar(
            [x for x, _ in present],
            [v.mean for _, v in present],
            width,
            yerr=[v.std for _, v in present],
            capsize=2,
            label=name,
        )
        zeros = [x for x, v in present if v.mean == 0]
        if zeros:
            starts, ends = [x - width / 2 for x in zeros], [x + width / 2 for x in zeros]
            axes.hlines([0] * len(zeros), starts, ends, colors=bars.patches[0].get_facecolor(), lw=ZERO_LW)
        for x in zeros:
            axes.annotate("0", (x, 0), xytext=(0, 3), textcoords="offset points", ha="center", fontsize="x-small")
    axes.set_xticks(range(len(labels)), labels, rotation=20, ha="right", fontsize="small")
    axes.set(title=title, xlabel=xlabel, ylabel=ylabel, ylim=(0, 105))
    _legend(drawn, title="no bar: no episodes")
    return drawn


def _legend(drawn: Any, title: str | None = None) -> None:
    """The legend right of the plot, clear of its bars and points (constrained layout makes room for it)."""
    drawn.legend(loc="outside right upper", fontsize="small", title=title, title_fontsize="x-small")


def _png(drawn: Any) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(drawn)
    buffer = io.BytesIO()
    drawn.savefig(buffer, format="png", metadata={"Software": None})
    return buffer.getvalue()


_DRAW: dict[str, Callable[[Results], Any]] = {
    "success.png": _success_chart,
    "multiround.png": _multiround_chart,
    "arm.png": _arm_chart,
}
