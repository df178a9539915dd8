"""The household transcripts of the ABA paper's appendix, and the rooms they imply.

``extract(tex)`` pulls every ``\\traj{Obs N:}{...}`` / ``\\traj{Act N:}{...}`` sequence out of the
paper; ``infer_layout(turns)`` rebuilds the room a transcript was played in from what its
observations show (receptacles, what each one holds, which ones open, where things were first
seen, and the tasks). Run as a script to rewrite ``tests/data/paper_household.json``.
"""

from __future__ import annotations

import json
import re
import sys
from itertools import pairwise
from pathlib import Path

from askloop.agents.household import task_in
from askloop.sim.household.layout import type_of

_ITEM = re.compile(r"\ban? ([a-z]+ \d+)")
_VIEW = re.compile(r"(?:On the ([a-z]+ \d+), you see|The ([a-z]+ \d+) is open\. In it, you see) ([^.]*)\.")
_TRAJ = re.compile(r"\\traj\{(Obs|Act) \d+:\}\{(.*?)\}\s*$", re.M)
DATA = Path(__file__).parents[1] / "data" / "paper_household.json"


def extract(tex: str) -> list[list[tuple[str, str]]]:
    """Every household transcript: a list of ("Obs" | "Act", text), starting with the first observation."""
    found = []
    for block in re.findall(r"\\begin\{quotation\}(.*?)\\end\{quotation\}", tex, re.S):
        turns = [
            (kind, " ".join(text.rstrip("}").replace("\\#", "#").replace("\\_", "_").split()))
            for kind, text in _TRAJ.findall(block)
        ]
        if turns and turns[0][1].startswith("You are in the middle of a room"):
            found.append(turns)
    return found


def env_steps(turns: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """The (action, observation) pairs of environment actions (not thoughts or questions)."""
    pairs = []
    for (kind, action), (next_kind, observation) in pairwise(turns):
        if kind == "Act" and next_kind == "Obs" and not action.startswith(("think:", "ask:")):
            pairs.append((action, observation))
    return pairs


def infer_layout(turns: list[tuple[str, str]]) -> dict:
    first = turns[0][1]
    receptacles = {name: {"name": name} for name in _ITEM.findall(first.split("Your task", 1)[0])}
    objects: dict[str, str] = {}
    moved: set[str] = set()
    for action, observation in env_steps(turns):
        words = action.split()
        if action.startswith(("go to", "open")):
            name = " ".join(words[-2:])
            if observation.endswith("is closed.") or " is open. In it" in observation:
                receptacles[name]["openable"] = True
        if action.startswith("take "):
            moved.add(" ".join(words[1:3]))
        for on, inside, items in _VIEW.findall(observation):
            for obj in _ITEM.findall(items):
                if obj not in moved:
                    objects.setdefault(obj, on or inside)
    tasks = [task_in(text) for kind, text in turns if kind == "Obs" and "task is to:" in text]
    task, *rest = [{k: v for k, v in vars(t).items() if v is not None} for t in tasks if t is not None]
    texts = [m.group(1) for _, text in turns for m in [re.search(r"task is to: (.+?)$", text)] if m]
    task["text"] = texts[0]
    for follow, text in zip(rest, texts[1:], strict=True):
        follow["text"] = text
    layout = {
        "receptacles": list(receptacles.values()),
        "objects": [{"name": o, "in": r} for o, r in objects.items()],
        "task": task,
    }
    if rest:
        layout["next_tasks"] = rest
    needed = 2 if task["type"] == "pick_two_obj_and_place" else 1
    if sum(type_of(o) == task["object"] for o in objects) < needed:  # never seen: hide one where nobody looked
        visited = {" ".join(a.split()[-2:]) for a, _ in env_steps(turns)}
        spare = next(r for r in receptacles if r not in visited)
        layout["objects"].append({"name": f"{task['object']} 99", "in": spare})
    return layout


def main(paper: str) -> None:
    transcripts = extract(Path(paper).read_text())
    records = [{"turns": turns, "layout": infer_layout(turns)} for turns in transcripts]
    DATA.write_text(json.dumps(records, indent=1) + "\n")
    print(f"wrote {len(records)} transcripts to {DATA}")


if __name__ == "__main__":
    main(sys.argv[1])
