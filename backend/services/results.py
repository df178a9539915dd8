"""The paper's results over stored episodes: Table 1, Table 2, Figure 2 and Figure 3, as JSON, Markdown, CSV and PNG.

One function reads the database, ``episode_records(session, episode_ids)``; everything else is pure
over its rows: ``results(records)`` computes, ``to_markdown``, ``to_csv`` and ``result_charts.charts`` present.
``results_of_episodes(session, episode_ids)`` does both steps.

- **Success rate per task type** (Table 1): household episodes of the standard and Ambiguous
  variants, per agent, variant and split (``id``, ``ood``, ``train``), by ALFWorld's task type
  (``pick_and_place_simple``, ...) and over all; in percent, the mean ± std across the agent's seeds.
- **Efficiency** (Table 2): per agent and variant, episode length (every turn: thoughts, questions and
  actions) of successful and of all episodes, and the actions and questions of successful episodes;
  mean ± std across episodes, as the paper reports them.
- **Multiround reward after T turns** (Figure 2): the reward (tasks done) within an episode's first T
  turns, per agent, split and T (every 10 turns up to the longest budget, and each budget); the mean
  over a seed's episodes, then mean ± std across seeds. Beside it the questions per successful
  episode (the paper's appendix figure, 2.53 with Vicuna-7B): an episode is successful within T turns
  when it has done a task in them, and its questions are those of its first T turns; mean ± std across
  those episodes, as Table 2's.
- **Arm success per task and setting** (Figure 3): per agent and setting (``task1 x=3``, ...; the
  paper's settings, ``sim.arm.tasks.PAPER_SETTINGS``, first), in percent, mean ± std across seeds.
  An episode whose ``x`` or ``y`` was drawn (no ``params``) counts under the setting it played
  (``task1 x=4``), its red blocks and bases counted in its first observation.
- **Rooms**: which rooms the household episodes had, per agent, variant, split and dialect: the
  episodes of each task type, and how many seeds of the agent played them.

An episode's *agent* is its agent's name, with the model (``aba / Qwen2.5-7B``) when its recorded
configuration names one; its *seed* is the agent's seed from that configuration (an LLM agent's
sampling seed; 0 when none is recorded). Stds are population stds (a single seed has std 0).
Only finished episodes (won, lost or truncated) count; the others are listed as ``skipped``.
"""

from __future__ import annotations

import csv
import io
import statistics
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from pydantic import BaseModel, Field
from sqlalchemy.orm import Session

from askloop.backend.core.spreadsheet import inert
from askloop.backend.models import Episode
from askloop.backend.schemas.review_runs import ResultTable
from askloop.backend.store import episodes as episode_store
from askloop.sim.arm.tasks import PAPER_SETTINGS, played_params
from askloop.sim.household.layout import TASK_TYPES

FINISHED = ("won", "lost", "truncated")
SUCCESS_VARIANTS = ("standard", "ambiguous")
SPLITS = ("id", "ood", "train")
K = TypeVar("K")


@dataclass(frozen=True)
class EpisodeRecord:
    """What the results read of one finished episode."""

    id: int
    env: str
    agent: str
    seed: int
    """The agent's seed (the group that mean ± std is taken across)."""
    variant: str
    split: str | None
    task_type: str | None
    """The household task's ALFWorld type."""
    setting: str | None
    """The arm's task and parameters: ``task1 x=3``."""
    dialect: str | None
    """The household world's dialect (``paper`` or ``alfworld-0.4``)."""
    won: bool
    kinds: tuple[str, ...]
    """Each turn's kind, in order: ``think``, ``ask`` or ``act``."""
    rewards: tuple[float, ...]
    max_steps: int


class Stat(BaseModel):
    mean: float
    std: float
    n: int = Field(description="How many values the mean is over (seeds, or episodes).")


class SuccessRow(BaseModel):
    """Table 1: success rate (%) by task type, mean ± std across seeds."""

    agent: str
    variant: str
    split: str
    by_task_type: dict[str, Stat] = Field(description="Only the task types that were played.")
    all: Stat
    episodes: int


class EfficiencyRow(BaseModel):
    """Table 2: turns and actions, mean ± std across episodes."""

    agent: str
    variant: str
    episodes: int
    successes: int
    length_successful: Stat | None
    length_all: Stat
    actions_successful: Stat | None
    questions_successful: Stat | None


class MultiroundPoint(BaseModel):
    """Figure 2: the reward within the first ``turns`` turns, mean ± std across seeds; the questions of the episodes
    successful in them (a task done), mean ± std across those episodes."""

    agent: str
    split: str
    turns: int
    reward: Stat
    successes: int = Field(description="Episodes that did a task within the first ``turns`` turns.")
    questions_successful: Stat | None


class ArmRow(BaseModel):
    """Figure 3: success rate (%) in one setting, mean ± std across seeds."""

    agent: str
    setting: str
    success: Stat
    episodes: int


class RoomsRow(BaseModel):
    """The composition of the household episodes' rooms: how many of each task type, in which split and dialect."""

    agent: str
    variant: str
    split: str
    dialect: str
    by_task_type: dict[str, int] = Field(description="Episodes per task type (the first task's, in Multiround).")
    episodes: int
    seeds: int = Field(description="The agent's seeds that played them (each seed plays the rooms again).")


class Results(BaseModel):
    """The paper's tables and figures over a set of stored episodes."""

    episodes: int = Field(description="Finished episodes counted.")
    skipped: list[int] = Field(description="Episodes asked for that are not finished (running, abandoned...).")
    success: list[SuccessRow]
    efficiency: list[EfficiencyRow]
    multiround: list[MultiroundPoint]
    arm: list[ArmRow]
    rooms: list[RoomsRow]


# -- the one database read --------------------------------------------------------------------


def episode_records(session: Session, episode_ids: Iterable[int]) -> tuple[list[EpisodeRecord], list[int]]:
    """The finished episodes among ``episode_ids`` as records, and the ids of the others (unfinished or missing)."""
    wanted = sorted(set(episode_ids))
    episodes = episode_store.episodes_by_id(session, wanted)
    finished = [e for e in episodes if e.status == "finished" and e.outcome in FINISHED]
    turns = episode_store.turn_kinds_and_rewards(session, [e.id for e in finished])
    records = [_record(episode, turns[episode.id]) for episode in finished]
    counted = {r.id for r in records}
    return records, [i for i in wanted if i not in counted]


def _record(episode: Episode, turns: list[tuple[str, float]]) -> EpisodeRecord:
    config, agent_config = episode.config or {}, episode.agent_config or {}
    model = (agent_config.get("endpoint") or {}).get("model")
    name = episode.agent or agent_config.get("name") or "unknown"
    seed = agent_config.get("seed")
    return EpisodeRecord(
        id=episode.id,
        env=episode.env,
        agent=f"{name} / {model}" if model else name,
        seed=seed if isinstance(seed, int) else 0,
        variant=config.get("variant", "standard"),
        split=config.get("split", "train") if episode.env == "alfworld" else None,
        task_type=episode.task_type,
        setting=_played_setting(episode) if episode.env == "arm" else None,
        dialect=config.get("dialect", "paper") if episode.env == "alfworld" else None,
        won=episode.outcome == "won",
        kinds=tuple(kind for kind, _ in turns),
        rewards=tuple(reward for _, reward in turns),
        max_steps=int(config.get("max_steps", len(turns))),
    )


def _played_setting(episode: Episode) -> str:
    """The arm episode's setting with every parameter, the requested ones and those its world drew."""
    task = episode.config["task"]
    return arm_setting(task, played_params(task, episode.observation) | (episode.config.get("params") or {}))


def arm_setting(task: str, params: dict[str, int]) -> str:
    """``task1 x=3``, ``task3 x=4, y=3`` (the paper's Figure 3 labels)."""
    return f"{task} {', '.join(f'{k}={params[k]}' for k in sorted(params))}"


def results_of_episodes(session: Session, episode_ids: Iterable[int]) -> Results:
    """The paper's results over the stored episodes ``episode_ids`` (one run's, or several runs')."""
    records, skipped = episode_records(session, episode_ids)
    return results(records, skipped=skipped)


# -- pure computation ---------------------------------------------------------------------------


def stat(values: Sequence[float]) -> Stat:
    return Stat(mean=statistics.fmean(values), std=statistics.pstdev(values), n=len(values))


def _group(records: Iterable[EpisodeRecord], key: Callable[[EpisodeRecord], K]) -> dict[K, list[EpisodeRecord]]:
    groups: dict[K, list[EpisodeRecord]] = defaultdict(list)
    for record in records:
        groups[key(record)].append(record)
    return groups


def _success_across_seeds(records: list[EpisodeRecord]) -> Stat:
    by_seed = _group(records, lambda r: r.seed)
    return stat([100 * sum(r.won for r in group) / len(group) for _, group in sorted(by_seed.items())])


def ordered(values: Iterable[str], first: Sequence[str]) -> list[str]:
    """``values`` in the order of ``first``, then the rest sorted."""
    present = set(values)
    return [v for v in first if v in present] + sorted(present - set(first))


def results(records: Sequence[EpisodeRecord], *, skipped: Sequence[int] = ()) -> Results:
    household = [r for r in records if r.env == "alfworld"]
    single = [r for r in household if r.variant in SUCCESS_VARIANTS]
    agents = sorted({r.agent for r in records})

    success = []
    for (agent, variant, split), group in _sorted_groups(single, lambda r: (r.agent, r.variant, r.split or "")):
        types = ordered((r.task_type or "unknown" for r in group), TASK_TYPES)
        by_type = _group(group, lambda r: r.task_type or "unknown")
        success.append(
            SuccessRow(
                agent=agent,
                variant=variant,
                split=split,
                by_task_type={t: _success_across_seeds(by_type[t]) for t in types},
                all=_success_across_seeds(group),
                episodes=len(group),
            )
        )

    efficiency = []
    for (agent, variant), group in _sorted_groups(single, lambda r: (r.agent, r.variant)):
        won = [r for r in group if r.won]
        efficiency.append(
            EfficiencyRow(
                agent=agent,
                variant=variant,
                episodes=len(group),
                successes=len(won),
                length_successful=stat([len(r.kinds) for r in won]) if won else None,
                length_all=stat([len(r.kinds) for r in group]),
                actions_successful=stat([r.kinds.count("act") for r in won]) if won else None,
                questions_successful=stat([r.kinds.count("ask") for r in won]) if won else None,
            )
        )

    multiround = []
    rounds = [r for r in household if r.variant == "multiround"]
    for (agent, split), group in _sorted_groups(rounds, lambda r: (r.agent, r.split or "")):
        by_seed = _group(group, lambda r: r.seed)
        for turns in turn_points(r.max_steps for r in group):
            per_seed = [
                statistics.fmean(sum(r.rewards[:turns]) for r in seeded) for _, seeded in sorted(by_seed.items())
            ]
            done = [r for r in group if sum(r.rewards[:turns]) > 0]
            multiround.append(
                MultiroundPoint(
                    agent=agent,
                    split=split,
                    turns=turns,
                    reward=stat(per_seed),
                    successes=len(done),
                    questions_successful=stat([r.kinds[:turns].count("ask") for r in done]) if done else None,
                )
            )

    arm = []
    arm_records = [r for r in records if r.env == "arm"]
    paper = [arm_setting(task, params) for task, params in PAPER_SETTINGS]
    for agent in agents:
        by_setting = _group((r for r in arm_records if r.agent == agent), lambda r: r.setting or "")
        for setting in ordered(by_setting, paper):
            group = by_setting[setting]
            arm.append(ArmRow(agent=agent, setting=setting, success=_success_across_seeds(group), episodes=len(group)))

    rooms = []
    for (agent, variant, split, dialect), group in _sorted_groups(
        household, lambda r: (r.agent, r.variant, r.split or "", r.dialect or "")
    ):
        by_type = _group(group, lambda r: r.task_type or "unknown")
        rooms.append(
            RoomsRow(
                agent=agent,
                variant=variant,
                split=split,
                dialect=dialect,
                by_task_type={t: len(by_type[t]) for t in ordered(by_type, TASK_TYPES)},
                episodes=len(group),
                seeds=len({r.seed for r in group}),
            )
        )

    return Results(
        episodes=len(records),
        skipped=list(skipped),
        success=_split_order(success),
        efficiency=efficiency,
        multiround=_split_order(multiround),
        arm=arm,
        rooms=_split_order(rooms),
    )


def _sorted_groups(
    records: Iterable[EpisodeRecord], key: Callable[[EpisodeRecord], Any]
) -> list[tuple[Any, list[EpisodeRecord]]]:
    return sorted(_group(records, key).items())


Row = TypeVar("Row", SuccessRow, MultiroundPoint, RoomsRow)


def _split_order(rows: list[Row]) -> list[Row]:
    """ID before OOD, as the paper's rows go (the sort is stable: agents and T keep their order)."""
    rank = {split: number for number, split in enumerate(SPLITS)}
    return sorted(rows, key=lambda row: (row.agent, getattr(row, "variant", ""), rank.get(row.split, len(SPLITS))))


def turn_points(budgets: Iterable[int]) -> list[int]:
    """Every 10 turns up to the longest budget, and each budget."""
    budgets = set(budgets)
    return sorted(set(range(10, max(budgets) + 1, 10)) | budgets)


# -- presentation ------------------------------------------------------------------------------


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
