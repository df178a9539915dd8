"""The paper's appendix transcripts, replayed in rooms built from them, give the paper's text."""

from __future__ import annotations

import json

import pytest

from askloop.sim.household.layout import Layout
from askloop.sim.household.replay import replay
from askloop.sim.household.world import HouseholdWorld
from tests.support.paper_transcripts import DATA, env_steps

RECORDS = json.loads(DATA.read_text())


@pytest.mark.parametrize("record", RECORDS, ids=[f"{r['layout']['task']['text']}#{i}" for i, r in enumerate(RECORDS)])
def test_every_environment_action_gives_the_papers_observation(record: dict) -> None:
    layout = Layout.from_dict(record["layout"])
    variant = "multiround" if layout.next_tasks else "standard"
    mismatches = replay(layout, env_steps(record["turns"]), variant=variant)
    assert mismatches == []


@pytest.mark.parametrize("record", RECORDS[:3])
def test_the_first_observation_is_the_papers(record: dict) -> None:
    world = HouseholdWorld(layout=Layout.from_dict(record["layout"]))
    assert world.reset(seed=0)[0] == record["turns"][0][1]
