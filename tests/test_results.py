"""The paper's results over stored episodes with known outcomes, played through the REST API (SQLite and PostgreSQL)."""

from __future__ import annotations

import struct
from typing import Any

from fastapi.testclient import TestClient

from askloop.agents import make_agent, rollout
from askloop.backend.services.result_charts import ZERO_LW, chart_names, charts, figure
from askloop.backend.services.result_tables import to_csv, to_markdown
from askloop.backend.services.results import Results, Stat, results_of_episodes
from tests.support.rest_episode import RestEpisode, row_id

MUG_ROOM = {
    "receptacles": [
        {"name": "drawer 1", "openable": True, "open": False},
        {"name": "diningtable 1"},
        {"name": "sidetable 1"},
    ],
    "objects": [{"name": "mug 1", "in": "drawer 1"}],
    "task": {"type": "pick_and_place_simple", "object": "mug", "target": "sidetable"},
}
MUG_WIN = [
    "ask: Where is the mug?",
    "go to drawer 1",
    "open drawer 1",
    "take mug 1 from drawer 1",
    "go to sidetable 1",
    "put mug 1 in/on sidetable 1",
]
LAMP_ROOM = {
    "receptacles": [{"name": "diningtable 1"}, {"name": "sidetable 1"}],
    "objects": [{"name": "mug 1", "in": "diningtable 1"}],
    "toggles": [{"name": "desklamp 1", "in": "sidetable 1"}],
    "task": {"type": "look_at_obj_in_light", "object": "mug", "lamp": "desklamp"},
}
LAMP_WIN = [
    "go to diningtable 1",
    "take mug 1 from diningtable 1",
    "think: Now the lamp.",
    "go to sidetable 1",
    "use desklamp 1",
]
TWO_ROUNDS = {
    **MUG_ROOM,
    "next_tasks": [{"type": "pick_and_place_simple", "object": "mug", "target": "diningtable"}],
}
TWO_ROUNDS_WIN = [*MUG_WIN[1:], "take mug 1 from sidetable 1", "go to diningtable 1", "put mug 1 in/on diningtable 1"]
LOSS = ["look", "look"]  # with max_steps 2: truncated


def play(client: TestClient, body: dict[str, Any], texts: list[str], *, seed: int, agent: str = "aba") -> str:
    config = {"name": agent, "seed": seed, **({"endpoint": {"model": "m"}} if agent == "aba" else {})}
    created = client.post("/api/episodes", json={"seed": 0, "agent": agent, "agent_config": config, **body})
    assert created.status_code == 201, created.text
    episode_id = created.json()["id"]
    for text in texts:
        assert client.post(f"/api/episodes/{episode_id}/steps", json={"text": text}).status_code == 200
    return episode_id


def household(
    layout: dict[str, Any], split: str, won: bool, variant: str = "standard", dialect: str = "paper"
) -> dict[str, Any]:
    return {
        "env": "alfworld",
        "layout": layout,
        "split": split,
        "variant": variant,
        "dialect": dialect,
        "max_steps": 20 if won else 2,
    }


def build(client: TestClient) -> list[int]:
    """The episodes, by the row ids the results read (the API gives their public ids)."""
    return [row_id(client.app, episode_id) for episode_id in _played(client)]


def _played(client: TestClient) -> list[str]:
    ids = [
        # ID: seed 0 wins both task types; seed 1 wins pick, loses look.
        play(client, household(MUG_ROOM, "id", True), MUG_WIN, seed=0),
        play(client, household(LAMP_ROOM, "id", True), LAMP_WIN, seed=0),
        play(client, household(MUG_ROOM, "id", True), MUG_WIN, seed=1),
        play(client, household(LAMP_ROOM, "id", False), LOSS, seed=1),
        # OOD: seed 0 loses (in ALFWorld's own dialect), seed 1 wins.
        play(client, household(MUG_ROOM, "ood", False, dialect="alfworld-0.4"), LOSS, seed=0),
        play(client, household(MUG_ROOM, "ood", True), MUG_WIN, seed=1),
        # Multiround (20 turns): seed 0 asks once and does two tasks in its first 9 turns; seed 1 none.
        play(
            client,
            household(TWO_ROUNDS, "id", True, "multiround"),
            [MUG_WIN[0], *TWO_ROUNDS_WIN, *["look"] * 11],
            seed=0,
        ),
        play(client, household(TWO_ROUNDS, "id", True, "multiround"), ["look"] * 20, seed=1),
    ]
    # The arm: the expert wins task1 x=3 (seed 0), task2 y=2, and task1 with x drawn (room 4 draws x=5);
    # seed 1 runs out of turns at task1 x=3.
    for task, params, seed in (("task1", {"x": 3}, 0), ("task2", {"y": 2}, 0), ("task1", {}, 2)):
        body = {"env": "arm", "task": task, "params": params, "seed": 4, "agent": "arm-expert"}
        episode = RestEpisode(client, {**body, "agent_config": {"seed": seed}})
        assert rollout(make_agent("arm-expert"), episode).won
        ids.append(episode.id)
    arm_loss = {"env": "arm", "task": "task1", "params": {"x": 3}, "max_steps": 1}
    ids.append(play(client, arm_loss, ["think: where?"], seed=1, agent="arm-expert"))
    running = client.post("/api/episodes", json={"env": "alfworld", "seed": 1}).json()["id"]
    return [*ids, running]


EXPECTED_MARKDOWN = """\
12 episodes; skipped (not finished): 2

## Success rate (%) by task type, mean ± std across seeds (Table 1)

| agent | answerer | variant | split | pick_and_place_simple | look_at_obj_in_light | all | episodes |
| --- | --- | --- | --- | --- | --- | --- | --- |
| aba / m | model | standard | id | 100.0 ± 0.0 | 50.0 ± 50.0 | 75.0 ± 25.0 | 4 |
| aba / m | model | standard | ood | 50.0 ± 50.0 | — | 50.0 ± 50.0 | 2 |

## Episode length and actions, mean ± std across episodes (Table 2)

| agent | answerer | variant | length [succ] | length [all] | actions [succ] | questions [succ] | successes |
| --- | --- | --- | --- | --- | --- | --- | --- |
| aba / m | model | standard | 5.8 ± 0.4 | 4.5 ± 1.8 | 4.8 ± 0.4 | 0.8 ± 0.4 | 4/6 |

## Multiround reward after T turns, mean ± std across seeds (Figure 2); questions per successful episode (a task done), across episodes

| agent | answerer | split | T | reward | questions [succ] | successful |
| --- | --- | --- | --- | --- | --- | --- |
| aba / m | model | id | 10 | 1.00 ± 1.00 | 1.00 ± 0.00 | 1 |
| aba / m | model | id | 20 | 1.00 ± 1.00 | 1.00 ± 0.00 | 1 |

## Arm success rate (%) per task and setting, mean ± std across seeds (Figure 3)

| agent | answerer | task1 x=3 | task1 x=5 | task2 y=2 |
| --- | --- | --- | --- | --- |
| arm-expert | model | 50.0 ± 50.0 | 100.0 ± 0.0 | 100.0 ± 0.0 |

## Rooms: episodes per task type, by split and dialect

| agent | answerer | variant | split | dialect | pick_and_place_simple | look_at_obj_in_light | episodes | seeds |
| --- | --- | --- | --- | --- | --- | --- | --- | --- |
| aba / m | model | multiround | id | paper | 2 | 0 | 2 | 2 |
| aba / m | model | standard | id | paper | 2 | 2 | 4 | 2 |
| aba / m | model | standard | ood | alfworld-0.4 | 1 | 0 | 1 | 1 |
| aba / m | model | standard | ood | paper | 1 | 0 | 1 | 1 |

## Questions and who answered them (volunteer_then_model: the human model after the timeout)

| agent | answerer | world | variant | episodes | questions | by the human model |
| --- | --- | --- | --- | --- | --- | --- |
| aba / m | model | alfworld | multiround | 2 | 1 | 1 |
| aba / m | model | alfworld | standard | 6 | 3 | 3 |
| arm-expert | model | arm | standard | 4 | 3 | 3 |
"""


def test_results_of_stored_episodes_as_json_markdown_csv_and_png(client: TestClient) -> None:
    ids = build(client)
    sessions = client.app.state.session_factory  # type: ignore[attr-defined]
    with sessions() as session:
        results = results_of_episodes(session, [*ids, 10_000])
    assert results.skipped == [ids[-1], 10_000]
    assert to_markdown(results) == EXPECTED_MARKDOWN

    (id_row, ood_row) = results.success
    assert id_row.by_task_type["look_at_obj_in_light"].model_dump() == {"mean": 50.0, "std": 50.0, "n": 2}
    assert ood_row.all.model_dump() == {"mean": 50.0, "std": 50.0, "n": 2}
    (efficiency,) = results.efficiency
    # successful: 6, 5, 6, 6 turns; 5, 4, 5, 5 actions; 1, 0, 1, 1 questions. All: those and 2, 2.
    assert efficiency.length_successful is not None and efficiency.length_successful.mean == 23 / 4
    assert efficiency.length_all.mean == 27 / 6
    assert [(p.turns, p.reward.mean, p.reward.n) for p in results.multiround] == [(10, 1.0, 2), (20, 1.0, 2)]
    # Multiround's successful episodes (a task done): seed 0's, with its one question.
    assert [(p.successes, p.questions_successful) for p in results.multiround] == [
        (1, Stat(mean=1.0, std=0.0, n=1)),
        (1, Stat(mean=1.0, std=0.0, n=1)),
    ]
    assert [(row.setting, row.success.mean, row.episodes) for row in results.arm] == [
        ("task1 x=3", 50.0, 2),
        ("task1 x=5", 100.0, 1),  # x drawn: named by the red blocks it played, never a plain task1
        ("task2 y=2", 100.0, 1),
    ]
    assert [(r.variant, r.split, r.dialect, r.by_task_type, r.seeds) for r in results.rooms] == [
        ("multiround", "id", "paper", {"pick_and_place_simple": 2}, 2),
        ("standard", "id", "paper", {"pick_and_place_simple": 2, "look_at_obj_in_light": 2}, 2),
        ("standard", "ood", "alfworld-0.4", {"pick_and_place_simple": 1}, 1),
        ("standard", "ood", "paper", {"pick_and_place_simple": 1}, 1),
    ]

    csv_lines = to_csv(results).splitlines()
    assert csv_lines[0] == "table,agent,answerer,variant,split,group,turns,metric,mean,std,n"
    assert csv_lines[1:4] == [
        "success,aba / m,model,standard,id,pick_and_place_simple,,success_pct,100.0,0.0,2",
        "success,aba / m,model,standard,id,look_at_obj_in_light,,success_pct,50.0,50.0,2",
        "success,aba / m,model,standard,id,all,,success_pct,75.0,25.0,2",
    ]
    assert "efficiency,aba / m,model,standard,,,,length_successful,5.75,0.4330127018922193,4" in csv_lines
    assert "multiround,aba / m,model,multiround,id,,10,reward,1.0,1.0,2" in csv_lines
    assert "multiround,aba / m,model,multiround,id,,20,questions_successful,1.0,0.0,1" in csv_lines
    assert "arm,arm-expert,model,,,task1 x=5,,success_pct,100.0,0.0,1" in csv_lines
    assert "rooms,aba / m,model,standard,ood,pick_and_place_simple,,episodes (paper),1.0,0.0,1" in csv_lines
    assert csv_lines[-1] == "questions,arm-expert,model,standard,,model,,questions (arm),3.0,0.0,1"
    assert len(csv_lines) == 1 + 5 + 4 + 4 + 3 + 5 + 3

    drawn = charts(results)
    assert sorted(drawn) == ["arm.png", "multiround.png", "success.png"]
    for png in drawn.values():
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = struct.unpack(">II", png[16:24])
        assert (width, height) == (900, 450) and len(png) > 10_000
    _charts_read_well(results)


def _charts_read_well(results: Results) -> None:
    """Labelled axes, the legend right of the plot, whole turns, and a bar at 0% marked by a line and its value."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    never = results.arm[0].model_copy(update={"success": Stat(mean=0.0, std=0.0, n=2)})
    results = results.model_copy(update={"arm": [never, *results.arm[1:]]})
    for name in chart_names(results):
        drawn = figure(results, name)
        renderer = FigureCanvasAgg(drawn).get_renderer()
        drawn.draw(renderer)
        axes, (legend,) = drawn.axes[0], drawn.legends
        assert axes.get_xlabel() and axes.get_ylabel(), name
        assert legend.get_window_extent(renderer).x0 >= axes.get_window_extent(renderer).x1, name
        if name == "multiround.png":
            assert [tick for tick in axes.get_xticks() if tick != int(tick)] == []
    arm = figure(results, "arm.png").axes[0]
    assert [text.get_text() for text in arm.texts] == ["0"]
    (zero_line,) = [lines for lines in arm.collections if lines.get_linewidth()[0] == ZERO_LW]  # not error bars
    assert [[y for _, y in segment] for segment in zero_line.get_segments()] == [[0, 0]]


def test_results_of_no_finished_episodes_are_empty(client: TestClient) -> None:
    running = row_id(client.app, client.post("/api/episodes", json={"env": "alfworld", "seed": 1}).json()["id"])
    with client.app.state.session_factory() as session:  # type: ignore[attr-defined]
        results = results_of_episodes(session, [running])
    assert (results.episodes, results.skipped) == (0, [running])
    assert results.success == results.efficiency == results.multiround == results.arm == results.rooms == []
    assert results.questions == results.human_model == []
    assert to_markdown(results) == "0 episodes; skipped (not finished): 1\n"
    assert to_csv(results) == "table,agent,answerer,variant,split,group,turns,metric,mean,std,n\n"
    assert charts(results) == {}


def test_a_name_that_a_spreadsheet_would_run_is_text_in_the_csv(client: TestClient) -> None:
    """An evaluator names its agent: in the CSV a name that starts like a formula has an apostrophe before it."""
    ids = [play(client, household(MUG_ROOM, "id", True), MUG_WIN, seed=0, agent=name) for name in ("=1+1", "@x", "ok")]
    with client.app.state.session_factory() as session:  # type: ignore[attr-defined]
        results = results_of_episodes(session, [row_id(client.app, episode_id) for episode_id in ids])
    agents = {line.split(",")[1] for line in to_csv(results).splitlines()[1:]}
    assert agents == {"'=1+1", "'@x", "ok"}
    assert {row.agent for row in results.success} == {"=1+1", "@x", "ok"}  # the results themselves are as named
