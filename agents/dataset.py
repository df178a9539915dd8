"""ABA-FT data (paper section 3.2.2, appendices E and G): noisy expert trajectories, D_QA and D_pi.

The expert (``expert-asker``, with the Multiround recall step in that variant) plays seeded rooms.
With probability ``noise`` before one of its actions or questions (never between a thought and the
turn it is the rationale of), a noisy action is injected: one sampled from the admissible commands
of the state that a single command undoes (a walk, an open or close, a take or put, a look), marked
``noise``, then that command, the recovery. The expert's own plan then goes on unchanged. It asks
"Which X do you prefer?" only in the Ambiguous variant. From each trajectory:

* D_QA: at every question and every recall query, "Have you ever seen the X?" -> yes/no, and
  when yes "Where have you seen the X?" -> where, both from what the trajectory had shown so far.
* D_pi: for every action and question, input = the trajectory so far, output = the rationale
  (the thoughts just before it) and the action; ``noise`` marks the injected ones for masking (their
  own records only: a rationale is never in a noisy record). A Multiround recall query is two
  records, as the paper's: the target object (``think: ... ### query: mug``), then what was seen of
  it (``I have never seen mug before.``), and each query is joined by one about another object type
  of the room, drawn by the trajectory's seed (the paper's queries about random objects).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import TypedDict

import numpy as np

from askloop.agents.household import ExpertAsker, update_sightings
from askloop.agents.rollout import EnvEpisode, rollout
from askloop.sim import make
from askloop.sim.core import classify
from askloop.sim.household.layout import type_of
from askloop.sim.household.world import HouseholdWorld

_ASKED_TYPE = re.compile(r"(?:Where is|Which) (?:the )?([a-z]+)")
_QUERY = re.compile(r"### query: ([a-z]+) >")
_QUERY_STEP = re.compile(r"(think: .* ### query: ([a-z]+)) > (.*)")
RANDOM_QUERY = "think: First I need to find the locations of {otype}. ### query: {otype}"
"""A query about another object of the room, in the expert's words."""


@dataclass
class Turn:
    text: str
    observation: str
    noise: bool = False


@dataclass
class Trajectory:
    seed: int
    variant: str
    observation: str
    turns: list[Turn] = field(default_factory=list)
    won: bool = False
    reward: float = 0.0
    object_types: list[str] = field(default_factory=list)
    """The room's object types (for queries about random objects); none for a stored episode."""

    def prefix(self, upto: int) -> str:
        """The trajectory as a model reads it: the first observation, then ``> turn`` and its reply."""
        lines = [self.observation]
        for turn in self.turns[:upto]:
            lines += [f"> {turn.text}", turn.observation]
        return "\n".join(lines)


class QARecord(TypedDict):
    """A line of d_qa.jsonl: a question about what the trajectory so far has shown, and its answer."""

    input: str
    question: str
    answer: str


class PolicyRecord(TypedDict):
    """A line of d_pi.jsonl: the trajectory so far, the rationale and turn that came next, and whether it was noise."""

    input: str
    output: str
    noise: bool


class _WatchedExpert(ExpertAsker):
    """The expert, with the last turn it took (noise never comes between a thought and its turn)."""

    last_turn = ""

    def act(self, observation: str) -> str:
        self.last_turn = super().act(observation)
        return self.last_turn


def collect(
    *,
    episodes: int,
    seed: int = 0,
    noise: float = 0.2,
    variant: str = "standard",
    split: str = "train",
    max_turns: int = 60,
) -> Iterator[Trajectory]:
    """Seeded expert trajectories; the same arguments give the same data."""
    for number in range(episodes):
        episode_seed = seed + number
        episode = EnvEpisode(make("alfworld", variant=variant, split=split, max_turns=max_turns), seed=episode_seed)
        agent = _WatchedExpert(recall=variant == "multiround", variant=variant)
        rng = np.random.default_rng([episode_seed, 1])
        world = episode.env.world
        assert isinstance(world, HouseholdWorld)  # what make("alfworld") builds
        played = rollout(agent, episode, interject=partial(_noisy_action, agent, world, rng, noise))
        trajectory = Trajectory(episode_seed, variant, played.observation, won=played.won or played.reward > 0)
        trajectory.turns = [Turn(t.text, t.step.observation, t.tag == "noise") for t in played.turns]
        trajectory.reward = played.reward
        trajectory.object_types = sorted({type_of(o) for o in world.room.where})
        yield trajectory


def _noisy_action(
    agent: _WatchedExpert, world: HouseholdWorld, rng: np.random.Generator, noise: float
) -> list[tuple[str, str]]:
    """With probability ``noise``, an admissible command that one command undoes, tagged noise, then that command."""
    if agent.last_turn.startswith("think:") or rng.random() >= noise:
        return []
    undoable = [(c, undo) for c in world.room.admissible_commands() if (undo := world.room.undoing(c)) is not None]
    command, undo = undoable[int(rng.integers(len(undoable)))]
    return [(command, "noise"), *((step, "recovery") for step in undo)]


def qa_records(trajectory: Trajectory) -> Iterator[QARecord]:
    seen: dict[str, str] = {}
    update_sightings(seen, trajectory.observation)
    for index, turn in enumerate(trajectory.turns):
        kind, body = classify(turn.text)
        match = _ASKED_TYPE.search(body) if kind == "ask" else _QUERY.search(body) if kind == "think" else None
        if match:
            otype = match.group(1)
            where = [f"{o} is in {r}" for o, r in seen.items() if type_of(o) == otype]
            context = trajectory.prefix(index)
            yield {"input": context, "question": f"Have you ever seen the {otype}?", "answer": "yes" if where else "no"}
            if where:
                yield {
                    "input": context,
                    "question": f"Where have you seen the {otype}?",
                    "answer": ", ".join(where) + ".",
                }
        update_sightings(seen, turn.observation)


def policy_records(trajectory: Trajectory) -> Iterator[PolicyRecord]:
    rationale: list[str] = []
    rng = np.random.default_rng([trajectory.seed, 2])
    for index, turn in enumerate(trajectory.turns):
        query = _QUERY_STEP.fullmatch(turn.text) if not turn.noise else None
        if query:
            target, otype, recalled = query.groups()
            start = trajectory.prefix(index - len(rationale))
            yield {"input": start, "output": "\n".join([*rationale, target]), "noise": False}
            yield {"input": f"{trajectory.prefix(index)}\n> {target} >", "output": recalled, "noise": False}
            yield from _random_query(trajectory, index, otype, rng)
            rationale = []
            continue
        if turn.text.startswith("think:") and not turn.noise:
            rationale.append(turn.text)
            continue
        output = "\n".join([*rationale, turn.text])
        yield {"input": trajectory.prefix(index - len(rationale)), "output": output, "noise": turn.noise}
        rationale = []


def _random_query(trajectory: Trajectory, index: int, asked: str, rng: np.random.Generator) -> Iterator[PolicyRecord]:
    """A recall query about another object type of the room, answered from what the trajectory had shown so far."""
    others = [otype for otype in trajectory.object_types if otype != asked]
    if not others:
        return
    otype = others[int(rng.integers(len(others)))]
    seen: dict[str, str] = {}
    update_sightings(seen, trajectory.observation)
    for turn in trajectory.turns[:index]:
        update_sightings(seen, turn.observation)
    where = [f"{o} is in {r}" for o, r in seen.items() if type_of(o) == otype]
    recalled = ", ".join(where) + "." if where else f"I have never seen {otype} before."
    yield {
        "input": f"{trajectory.prefix(index)}\n> {RANDOM_QUERY.format(otype=otype)} >",
        "output": recalled,
        "noise": False,
    }


def write_dataset(trajectories: Iterator[Trajectory], directory: Path) -> dict[str, int]:
    """Write trajectories.jsonl, d_qa.jsonl and d_pi.jsonl; return how many records each has."""
    directory.mkdir(parents=True, exist_ok=True)
    counts = {"trajectories": 0, "d_qa": 0, "d_pi": 0}
    with (
        (directory / "trajectories.jsonl").open("w") as raw,
        (directory / "d_qa.jsonl").open("w") as qa,
        (directory / "d_pi.jsonl").open("w") as policy,
    ):
        for trajectory in trajectories:
            raw.write(json.dumps(asdict(trajectory)) + "\n")
            counts["trajectories"] += 1
            for qa_record in qa_records(trajectory):
                qa.write(json.dumps(qa_record) + "\n")
                counts["d_qa"] += 1
            for policy_record in policy_records(trajectory):
                policy.write(json.dumps(policy_record) + "\n")
                counts["d_pi"] += 1
    return counts
