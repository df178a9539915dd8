"""How the household world says things, in the two dialects it speaks.

``paper`` is the text of the ABA paper's transcripts (ALFWorld's json_2.1.1 game files, without their
``You arrive at loc N.``); ``alfworld-0.4`` is the text of the ``alfworld==0.4.2`` package. Both accept
``put O in/on R`` and ``move O to R``. ``Dialect.from_paper`` says a transcript written in the paper's
dialect (the shipped in-context examples) in another, as that world would have said it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from askloop.sim.household.layout import number_of, type_of

GOAL_TEMPLATES = {
    "pick_and_place_simple": ("put a {obj} in {recep}.", "put some {obj} on {recep}."),
    "look_at_obj_in_light": ("look at {obj} under the {lamp}.", "examine the {obj} with the {lamp}."),
    "pick_clean_then_place_in_recep": ("put a clean {obj} in {recep}.", "clean some {obj} and put it in {recep}."),
    "pick_heat_then_place_in_recep": ("put a hot {obj} in {recep}.", "heat some {obj} and put it in {recep}."),
    "pick_cool_then_place_in_recep": ("put a cool {obj} in {recep}.", "cool some {obj} and put it in {recep}."),
    "pick_two_obj_and_place": ("put two {obj} in {recep}.", "find two {obj} and put them in {recep}."),
}

NOTHING_HAPPENS = "Nothing happens."
HELP = (
    "Available commands:\n"
    "  look:                             look around your current location\n"
    "  inventory:                        check your current inventory\n"
    "  go to (receptacle):               move to a receptacle\n"
    "  open (receptacle):                open a receptacle\n"
    "  close (receptacle):               close a receptacle\n"
    "  take (object) from (receptacle):  take an object from a receptacle\n"
    "  move (object) to (receptacle):  place an object in or on a receptacle\n"
    "  examine (something):              examine a receptacle or an object\n"
    "  use (object):                     use an object\n"
    "  heat (object) with (receptacle):  heat an object using a receptacle\n"
    "  clean (object) with (receptacle): clean an object using a receptacle\n"
    "  cool (object) with (receptacle):  cool an object using a receptacle\n"
    "  slice (object) with (object):     slice an object using a sharp object\n"
)


def paper_order(names: list[str]) -> list[str]:
    """The transcripts' order: by type, then by number from high to low (``a mug 3, a mug 2``)."""
    return sorted(names, key=lambda n: (type_of(n), -number_of(n)))


def listing(names: list[str]) -> str:
    """``a X``, ``a X, and a Y``, ``a X, a Y, and a Z``; ``nothing`` for none."""
    if not names:
        return "nothing"
    items = [f"a {n}" for n in names]
    if len(items) == 1:
        return items[0]
    return ", ".join(items[:-1]) + ", and " + items[-1]


@dataclass(frozen=True)
class Dialect:
    """The few places where the two dialects differ."""

    name: str
    banner: str
    arrive_prefix: bool
    put_template: str

    exact_commands: bool = False
    """Commands must match exactly (as in alfworld 0.4.2) rather than up to case and spacing."""
    slices_unseen: bool = False
    """alfworld 0.4.2 offers to slice objects inside closed receptacles, which tells what is in them."""

    def order(self, names: list[str]) -> list[str]:
        return paper_order(names)

    def normalize(self, command: str) -> str:
        return command.strip() if self.exact_commands else " ".join(command.lower().split())

    def put_command(self, obj: str, recep: str) -> str:
        return self.put_template.format(obj=obj, recep=recep)

    def put_reply(self, obj: str, recep: str) -> str:
        if self.put_template.startswith("move"):
            return f"You move the {obj} to the {recep}."
        return f"You put the {obj} in/on the {recep}."

    def first_from_paper(self, observation: str) -> str:
        """A first observation of the paper's dialect as this dialect opens an episode."""
        if not self.banner:
            return observation
        return self.banner + observation.replace(" Your task is to: ", "\n\nYour task is to: ", 1)

    def step_from_paper(self, turn: str, observation: str) -> tuple[str, str]:
        """A turn of the paper's dialect and the world's reply, as this dialect's world takes and answers it."""
        put = _PAPER_PUT.fullmatch(turn)
        if put:
            obj, recep = put.groups()
            said = PAPER.put_reply(obj, recep)  # perhaps followed by the Multiround variant's next task
            if observation.startswith(said):
                observation = self.put_reply(obj, recep) + observation[len(said) :]
            return self.put_command(obj, recep), observation
        walk = _WALK.fullmatch(turn)
        if walk and self.arrive_prefix and observation != NOTHING_HAPPENS:
            return turn, f"You arrive at {walk.group(1)}. {observation}"
        return turn, observation


PAPER = Dialect(name="paper", banner="", arrive_prefix=False, put_template="put {obj} in/on {recep}")
ALFWORLD_04 = Dialect(
    name="alfworld-0.4",
    banner="-= Welcome to TextWorld, ALFRED! =-\n\n",
    arrive_prefix=True,
    put_template="move {obj} to {recep}",
    exact_commands=True,
    slices_unseen=True,
)
DIALECTS = {d.name: d for d in (PAPER, ALFWORLD_04)}
_PAPER_PUT = re.compile(r"put ([a-z]+ \d+) in/on ([a-z]+ \d+)")
_WALK = re.compile(r"go to ([a-z]+ \d+)")
