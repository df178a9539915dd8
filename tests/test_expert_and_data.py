"""The expert on the evaluation splits, the ABA-FT datasets, the splits themselves, and the audit."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from askloop import sim
from askloop.agents import make_agent, rollout
from askloop.agents.dataset import collect, policy_records, qa_records, write_dataset
from askloop.agents.rollout import EnvEpisode
from askloop.sim.household import human
from askloop.sim.household.audit import PHRASINGS, audit
from askloop.sim.household.generate import EVAL_SIZES, generate_layout, layout_is_ood, pairing_is_ood, split_rng
from askloop.sim.household.layout import TASK_TYPES, type_of
from askloop.sim.household.vocab import SCENES

DOCS = Path(__file__).resolve().parents[1] / "docs"
RUNS_PAGE = (DOCS / "runs.md").read_text()
HOUSEHOLD_PAGE = (DOCS / "worlds" / "household.md").read_text()


def play(seed: int, max_turns: int = 60, recall: bool = False, **options) -> tuple[bool, float]:
    agent = make_agent("expert-asker", recall=recall, variant=options.get("variant", "standard"))
    played = rollout(agent, EnvEpisode(sim.make("alfworld", max_turns=max_turns, **options), seed=seed))
    return played.won, played.reward


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["standard", "ambiguous"])
@pytest.mark.parametrize("split", ["id", "ood"])
@pytest.mark.parametrize("task_type", TASK_TYPES)
def test_expert_solves_every_evaluation_room(task_type: str, split: str, variant: str) -> None:
    failures = [
        seed
        for seed in range(EVAL_SIZES[split])
        if not play(seed, split=split, variant=variant, task_types=[task_type])[0]
    ]
    assert failures == []


@pytest.mark.slow
def test_multiround_reward_per_budget_is_the_runs_pages() -> None:
    seeds = EVAL_SIZES["id"]
    rewards = [
        sum(play(seed, max_turns=budget, variant="multiround", split="id")[1] for seed in range(seeds)) / seeds
        for budget in (30, 60, 120)
    ]
    claim = f"{seeds} --max-steps T` gives the expert\n{rewards[0]:.2f} tasks per episode at T = 30, {rewards[1]:.2f} at T = 60"
    assert claim in RUNS_PAGE and f"and {rewards[2]:.2f} at T = 120" in RUNS_PAGE


def test_ood_rooms_use_layouts_and_pairings_train_never_does() -> None:
    for split in ("train", "id", "ood"):
        for seed in range(150):
            layout = generate_layout(split_rng(split, seed), split=split)
            scene = SCENES[layout.scene]
            counts = tuple(sum(type_of(r.name) == t for r in layout.receptacles) for t in scene.receptacles)
            pairings = [pairing_is_ood(scene.kind, type_of(o), type_of(r)) for o, r in layout.objects.items()]
            assert layout_is_ood(scene.kind, counts) == (split == "ood")
            assert any(pairings) == (split == "ood")


def kinds_of(turn) -> str:
    return turn.text.split()[0]


def test_dataset_is_seeded_noisy_recovered_and_labelled(tmp_path) -> None:
    first = list(collect(episodes=40, seed=5, noise=0.2))
    again = list(collect(episodes=40, seed=5, noise=0.2))
    assert first == again
    assert all(t.won for t in first)
    turns = [turn for t in first for turn in t.turns]
    noisy = [i for t in first for i, turn in enumerate(t.turns) if turn.noise]
    assert 0.05 < len(noisy) / len(turns) < 0.3
    kinds = set()
    for trajectory in first:
        for i, turn in enumerate(trajectory.turns):
            if turn.noise:  # an admissible command of the state, never right after a thought, then its undoing
                assert turn.observation != "Nothing happens." and not trajectory.turns[i - 1].text.startswith("think:")
                undo = {"go": "go", "open": "close", "close": "open", "take": "put", "put": "take"}.get(kinds_of(turn))
                if undo is not None:  # a walk from the middle of the room is followed by the expert's own walk
                    assert kinds_of(trajectory.turns[i + 1]) == undo and not trajectory.turns[i + 1].noise
                kinds.add(kinds_of(turn))
    assert {"go", "open"} <= kinds and len(kinds) >= 4  # sampled from the action space, not walks alone
    records = [r for t in first for r in policy_records(t)]
    assert sum(r["noise"] for r in records) == len(noisy)
    assert all(len(r["output"].splitlines()) == 1 for r in records if r["noise"])  # no rationale lost to masking
    thoughts = [turn.text for t in first for turn in t.turns if turn.text.startswith("think:")]
    trained = "\n".join(r["output"] for r in records if not r["noise"])
    assert all(thought in trained for thought in thoughts)
    for trajectory in first:
        for record in policy_records(trajectory):
            assert record["output"].splitlines()[-1] in {t.text for t in trajectory.turns}
    counts = write_dataset(iter(first), tmp_path)
    lines = (tmp_path / "d_qa.jsonl").read_text().splitlines()
    assert counts["trajectories"] == 40 and len(lines) == counts["d_qa"] > 0
    assert {json.loads(line)["answer"] for line in lines if "ever seen" in line} == {
        "no"
    }  # it asks what it has not seen


def test_which_is_asked_only_where_the_task_is_ambiguous() -> None:
    for variant, which in (("standard", False), ("multiround", False), ("ambiguous", True)):
        asked = [t.text for t in collect(episodes=30, seed=0, variant=variant) for t in t.turns]
        assert any(text.startswith("ask: Which") for text in asked) == which, variant


def test_multiround_queries_are_two_samples_and_random_objects_are_queried() -> None:
    trajectory = next(collect(episodes=1, seed=0, variant="multiround", max_turns=80))
    records = list(policy_records(trajectory))
    targets = [r for r in records if r["output"].endswith(tuple(f"### query: {o}" for o in trajectory.object_types))]
    recalled = [r for r in records if r["input"].endswith(" >")]
    assert targets and all(" > " not in r["output"] for r in targets)  # first the object, then what was seen of it
    assert len(recalled) == 2 * len(targets)  # the query's own answer and one about another object of the room
    asked = {r["input"].rsplit("### query: ", 1)[1] for r in recalled}
    assert len(asked) > len({r["output"].rsplit("### query: ", 1)[1] for r in targets})
    assert all(r["output"].endswith(("before.", ".")) for r in recalled)


def test_multiround_data_has_the_query_form() -> None:
    trajectory = next(collect(episodes=1, seed=0, variant="multiround", max_turns=80))
    queries = [t.text for t in trajectory.turns if "### query:" in t.text]
    assert queries[0].endswith("before.") and " > I have never seen " in queries[0]
    assert any(" is in " in q.split(" > ")[1] for q in queries)  # a later task recalls what it saw
    qa = list(qa_records(trajectory))
    assert any(r["question"].startswith("Where have you seen") for r in qa)


def test_audit_scores_answerers_and_its_figure_on_the_household_page() -> None:
    report = audit(rooms=8, questions=5)
    assert f"`askloop human-model-audit --rooms 8 --questions 5` prints\n`{report.line()}`" in HOUSEHOLD_PAGE
    assert 0 < report.mean < 1  # the questions go beyond the rule-based model's patterns
    right = {kind: r for kind, (r, _) in report.by_phrasing.items()}
    asked = {kind: n for kind, (_, n) in report.by_phrasing.items()}
    assert right["standard"] == asked["standard"]  # the page: every question of the phrasings it was written for
    assert right["spelling"] == right["other object first"] == 0  # and none of the last two kinds
    assert set(report.by_phrasing) == set(PHRASINGS)
    assert audit(rooms=8, questions=5, answerer=lambda question, facts: "I don't know.").mean == 0.0
    half = audit(rooms=8, questions=5, answerer=lambda question, facts: human.answer(question, facts).split(",")[0])
    assert 0 < half.mean < report.mean and half.std > 0
