"""The household world: its text, its rules, its variants, and determinism."""

from __future__ import annotations

import pytest

from askloop.sim.core import AskingEnv, TurnLimit
from askloop.sim.household.generate import SPLITS, generate_layout, split_rng
from askloop.sim.household.human import answer
from askloop.sim.household.layout import Layout, LayoutError
from askloop.sim.household.world import HouseholdWorld
from tests.support.rooms import QUIRKS_ROOM, ROOM


def assert_replies(world: HouseholdWorld, script: list[tuple[str, str]]) -> None:
    """Each command of ``script`` gets exactly its expected observation."""
    for command, expected in script:
        assert world.step(command)[0] == expected, command


def world_for(room: dict, **options) -> HouseholdWorld:
    return HouseholdWorld(layout=Layout.from_dict(room), **options)


def test_paper_text_for_every_command() -> None:
    world = world_for(ROOM)
    observation, info = world.reset(seed=0)
    assert observation == (
        "You are in the middle of a room. Looking quickly around you, you see a diningtable 1, a drawer 2, "
        "a drawer 1, a microwave 1, and a sidetable 1. Your task is to: " + world.task
    )
    script = [
        ("go to drawer 1", "The drawer 1 is closed."),
        ("take mug 1 from drawer 1", "Nothing happens."),
        ("open drawer 1", "You open the drawer 1. The drawer 1 is open. In it, you see a mug 1."),
        ("take mug 1 from drawer 1", "You pick up the mug 1 from the drawer 1."),
        ("inventory", "You are carrying: a mug 1."),
        ("go to drawer 2", "On the drawer 2, you see nothing."),
        ("go to diningtable 1", "On the diningtable 1, you see a mug 3, a mug 2, and a pen 1."),
        ("go to microwave 1", "The microwave 1 is closed."),
        ("heat mug 1 with microwave 1", "You heat the mug 1 using the microwave 1."),
        ("close microwave 1", "Nothing happens."),
        ("go to sidetable 1", "On the sidetable 1, you see nothing."),
        ("put mug 1 in/on sidetable 1", "You put the mug 1 in/on the sidetable 1."),
    ]
    for command, expected in script:
        observation, reward, terminated, truncated, info = world.step(command)
        assert observation == expected, command
    assert (reward, terminated, truncated, info["won"]) == (1.0, True, False, True)


def test_both_spellings_of_put_work_in_both_dialects() -> None:
    for dialect, reply in (
        ("paper", "You put the mug 2 in/on the sidetable 1."),
        ("alfworld-0.4", "You move the mug 2 to the sidetable 1."),
    ):
        for spelling in ("put mug 2 in/on sidetable 1", "move mug 2 to sidetable 1"):
            world = world_for(ROOM, dialect=dialect)
            world.reset(seed=0)
            world.step("go to diningtable 1")
            world.step("take mug 2 from diningtable 1")
            world.step("go to sidetable 1")
            assert world.step(spelling)[0] == reply


def test_admissible_commands_do_something_and_nothing_else_does() -> None:
    world = HouseholdWorld()
    for seed in range(20):
        observation, info = world.reset(seed=seed)
        rng = split_rng("train", seed)
        for _ in range(30):
            commands = info["admissible_commands"]
            command = commands[int(rng.integers(len(commands)))]
            observation, *_, info = world.step(command)
            assert observation != "Nothing happens.", command
            if info["won"]:
                break


def test_malformed_actions_are_observations() -> None:
    world = world_for(ROOM)
    world.reset(seed=1)
    for nonsense in ("", "go to", "go to the moon", "take", "put mug 1 in/on", "heat", "🙂", "open sesame " * 50):
        assert world.step(nonsense)[0] == "Nothing happens."


def test_human_model_reads_the_paragraph() -> None:
    world = world_for(ROOM)
    _, info = world.reset(seed=2)
    paragraph = info["privileged"]
    assert "mug 1 is in drawer 1." in paragraph and "pen 1 is in diningtable 1." in paragraph
    mugs = answer("Where is the mug?", paragraph)
    assert sorted(mugs.rstrip(".").split(", ")) == [
        "mug 1 is in drawer 1",
        "mug 2 is in diningtable 1",
        "mug 3 is in diningtable 1",
    ]
    assert answer("Where can I find the pen?", paragraph) == "pen 1 is in diningtable 1."
    assert answer("What is the meaning of life?", paragraph) == "I don't know."
    world.step("go to diningtable 1")
    *_, info = world.step("take pen 1 from diningtable 1")
    assert info["privileged"] == paragraph  # the room's initial placement, as the paper's human model read it


def test_the_human_model_can_read_the_current_placement_instead() -> None:
    world = world_for(ROOM, human_facts="current")
    _, info = world.reset(seed=2)
    assert answer("Where is the pen?", info["privileged"]) == "pen 1 is in diningtable 1."
    world.step("go to diningtable 1")
    *_, info = world.step("take pen 1 from diningtable 1")
    assert answer("where are the pens?", info["privileged"]) == "pen 1 is in your hand."
    with pytest.raises(ValueError, match="unknown human_facts 'now'; expected one of initial, current"):
        HouseholdWorld(human_facts="now")


def test_the_human_model_reads_only_the_facts_text() -> None:
    facts = "pen 2 is in sidetable 2. mug 1 is in your hand. pen 1 is in drawer 3. You are looking for pen 1."
    assert answer("Where can I find the pen?", facts) == "pen 2 is in sidetable 2, pen 1 is in drawer 3."
    assert answer("Which pen do you prefer?", facts) == "I mean pen 1."
    assert answer("Which mug do you prefer?", facts) == "Any mug is fine."
    assert answer("Have you seen the mug?", facts) == "mug 1 is in your hand."
    assert answer("Where is the apple?", facts) == "I don't know."


def test_ambiguous_variant_counts_only_the_wanted_instance() -> None:
    room = {**ROOM, "wanted": ["mug 1"]}
    for chosen, wins in (("mug 2", False), ("mug 1", True)):
        world = world_for(room, variant="ambiguous")
        _, info = world.reset(seed=0)
        assert info["privileged"].endswith(" You are looking for mug 1.")
        assert answer("Which mug do you prefer?", info["privileged"]) == "I mean mug 1."
        source = "drawer 1" if chosen == "mug 1" else "diningtable 1"
        for command in (f"go to {source}", f"open {source}", f"take {chosen} from {source}", "go to sidetable 1"):
            world.step(command)
        assert world.step(f"put {chosen} in/on sidetable 1")[2] is wins


def test_multiround_continues_in_the_same_room() -> None:
    world = world_for(ROOM, variant="multiround")
    world.reset(seed=0)
    for command in ("go to diningtable 1", "take mug 2 from diningtable 1", "go to sidetable 1"):
        world.step(command)
    observation, reward, terminated, _, info = world.step("put mug 2 in/on sidetable 1")
    assert observation.startswith("You put the mug 2 in/on the sidetable 1. Your next task is to: ")
    assert (reward, terminated, info["completed_tasks"]) == (1.0, False, 1)
    assert "mug 2 is in diningtable 1." in info["privileged"]  # the initial placement, in every round


def test_same_seed_same_room_and_splits_differ() -> None:
    def room(split: str, seed: int) -> dict:
        return generate_layout(split_rng(split, seed), split=split).to_dict()

    assert room("train", 5) == room("train", 5)
    assert len({repr(room(split, 5)) for split in SPLITS}) == 3
    a, b = (HouseholdWorld(), HouseholdWorld())
    assert a.reset(seed=9) == b.reset(seed=9)
    for command in a.reset(seed=9)[1]["admissible_commands"][:10]:
        assert a.step(command) == b.step(command)


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"objects": [{"name": "mug 1", "in": "shelf 4"}]}, "shelf 4"),
        ({"objects": [{"name": "mug 1", "in": "drawer 1"}, {"name": "mug 1", "in": "drawer 2"}]}, "two places"),
        ({"task": {"type": "pick_and_place_simple", "object": "apple", "target": "sidetable"}}, "apple"),
        ({"task": {"type": "pick_heat_then_place_in_recep", "object": "mug", "target": "garbagecan"}}, "garbagecan"),
        ({"task": {"type": "fly", "object": "mug", "target": "sidetable"}}, "fly"),
        ({"wanted": ["pen 1"]}, "pen 1"),
        ({"receptacles": [{"name": "Drawer"}]}, "Drawer"),
    ],
)
def test_invalid_layouts_name_the_problem(change: dict, named: str) -> None:
    with pytest.raises(LayoutError, match=named):
        Layout.from_dict({**ROOM, **change})


def test_asking_env_answers_thoughts_and_questions() -> None:
    env = TurnLimit(AskingEnv(world_for(ROOM), answer), max_turns=3)
    env.reset(seed=0)
    assert env.step("think: hmm")[0] == "OK."
    observation, *_, info = env.step("ask: Where is the pen?")
    assert (observation, info["actor"], info["kind"]) == ("pen 1 is in diningtable 1.", "answerer", "ask")
    *_, truncated, info = env.step("look")
    assert truncated and info["kind"] == "act"


def test_closed_receptacles_keep_their_contents_secret_in_the_paper_dialect() -> None:
    room = {
        "receptacles": [{"name": "countertop 1"}, {"name": "fridge 1", "openable": True}, {"name": "diningtable 1"}],
        "objects": [{"name": "knife 1", "in": "countertop 1"}, {"name": "apple 1", "in": "fridge 1"}],
        "task": {"type": "pick_and_place_simple", "object": "apple", "target": "diningtable"},
    }
    offered = {}
    for dialect in ("paper", "alfworld-0.4"):
        world = world_for(room, dialect=dialect)
        world.reset(seed=0)
        world.step("go to countertop 1")
        world.step("take knife 1 from countertop 1")
        *_, info = world.step("go to fridge 1")
        offered[dialect] = "slice apple 1 with knife 1" in info["admissible_commands"]
        if dialect == "paper":
            assert world.step("slice apple 1 with knife 1")[0] == "Nothing happens."
            world.step("open fridge 1")
            assert world.step("slice apple 1 with knife 1")[0] == "You sliced the apple 1 with the knife 1."
    assert offered == {"paper": False, "alfworld-0.4": True}  # 0.4.2 does offer it: the dialect copies it


def test_alfworld_quirks_objects_in_two_receptacles_and_initial_states() -> None:
    world = world_for(QUIRKS_ROOM, dialect="alfworld-0.4")
    _, info = world.reset(seed=0)
    assert info["won"]  # apple 1 starts cool and is listed on the countertop too
    assert world.room.where["apple 1"] == "fridge 1"
    script = [
        ("go to countertop 1", "You arrive at countertop 1. On the countertop 1, you see a apple 1, and a mug 1."),
        ("take apple 1 from countertop 1", "You pick up the apple 1 from the countertop 1."),
        ("examine apple 1", "This is a cold apple 1."),
        ("go to fridge 1", "You arrive at fridge 1. The fridge 1 is closed."),
        ("open fridge 1", "You open the fridge 1. The fridge 1 is open. In it, you see a apple 1."),
        ("move apple 1 to shelf 1", "Nothing happens."),  # untyped receptacles take nothing
    ]
    assert_replies(world, script)
    assert world.step("go to countertop 1")[4]["won"] is False
    world.step("move apple 1 to countertop 1")
    world.step("take mug 1 from countertop 1")
    assert world.step("examine mug 1")[0] == "This is a normal mug 1. In it, you see a pen 1."


def test_alfworld_quirks_look_lists_objects_moved_between_stacked_receptacles() -> None:
    world = world_for(QUIRKS_ROOM, dialect="alfworld-0.4")
    world.reset(seed=0)
    script = [
        ("go to drawer 1", "You arrive at drawer 1. The drawer 1 is open. In it, you see a pen 1."),
        ("look", "You are facing the drawer 2, and drawer 1. Next to it, you see nothing."),
        ("take pen 1 from drawer 1", "You pick up the pen 1 from the drawer 1."),
        ("look", "You are facing the drawer 2, and drawer 1. Next to it, you see nothing."),
        ("move pen 1 to drawer 2", "You move the pen 1 to the drawer 2."),
        ("look", "You are facing the drawer 2, and drawer 1. Next to it, you see a pen 1."),
        ("move apple 2 to drawer 1", "Nothing happens."),
        ("take apple 2 from drawer 2", "You pick up the apple 2 from the drawer 2."),
        ("move apple 2 to drawer 1", "Nothing happens."),  # untyped objects go nowhere
    ]
    assert_replies(world, script)


def test_quirks_survive_the_layout_round_trip() -> None:
    layout = Layout.from_dict(QUIRKS_ROOM)
    assert Layout.from_dict(layout.to_dict()) == layout
    with pytest.raises(LayoutError, match="unknown receptacle"):
        Layout.from_dict({**QUIRKS_ROOM, "objects": [{"name": "apple 1", "in": "fridge 1", "also_in": ["sofa 1"]}]})


def test_lamps_listed_in_two_receptacles_light_both_and_toggled_lamps_start_lit() -> None:
    room = {
        "receptacles": [{"name": "sidetable 1"}, {"name": "dresser 1"}, {"name": "bed 1"}],
        "objects": [{"name": "book 1", "in": "bed 1"}],
        "toggles": [{"name": "desklamp 1", "in": "sidetable 1", "also_in": ["dresser 1"]}],
        "task": {"type": "look_at_obj_in_light", "object": "book", "lamp": "desklamp"},
    }
    world = world_for(room, dialect="alfworld-0.4")
    world.reset(seed=0)
    world.step("go to bed 1")
    world.step("take book 1 from bed 1")
    observation, *_, info = world.step("go to dresser 1")
    assert observation == "You arrive at dresser 1. On the dresser 1, you see a desklamp 1."
    assert "use desklamp 1" in info["admissible_commands"] and not info["won"]
    assert world.step("use desklamp 1")[4]["won"]
    toggled = {**room, "toggles": [{**room["toggles"][0], "toggled": True}]}
    world = world_for(toggled, dialect="alfworld-0.4")
    world.reset(seed=0)
    world.step("go to bed 1")
    world.step("take book 1 from bed 1")
    assert world.step("go to sidetable 1")[4]["won"]
    assert Layout.from_dict(toggled).to_dict()["toggles"] == toggled["toggles"]


def test_a_type_override_gives_the_behaviour_and_the_name_stays() -> None:
    room = {
        "receptacles": [{"name": "bathtubbasin 1", "type": "sinkbasin"}, {"name": "countertop 1"}],
        "objects": [{"name": "soapbar 1", "in": "countertop 1"}],
        "task": {"type": "pick_clean_then_place_in_recep", "object": "soapbar", "target": "countertop"},
    }
    world = world_for(room, dialect="alfworld-0.4")
    world.reset(seed=0)
    world.step("go to countertop 1")
    world.step("take soapbar 1 from countertop 1")
    assert (
        world.step("go to bathtubbasin 1")[0] == "You arrive at bathtubbasin 1. On the bathtubbasin 1, you see nothing."
    )
    assert world.step("clean soapbar 1 with bathtubbasin 1")[0] == "You clean the soapbar 1 using the bathtubbasin 1."
    assert Layout.from_dict(room).to_dict()["receptacles"] == room["receptacles"]
