"""Conformance with the real alfworld==0.4.2 engine, step by step, on games we write ourselves.

The real data (json_2.1.1) is not reachable, so ``layouts.random_layout`` draws ALFWorld-like
rooms (all six task types, several instances per type, openable/open receptacles, stacked
receptacles sharing a location, lamps, starts at receptacles), ``make_game.write_game``
writes them as ``game.tw-pddl`` + ``traj_data.json``, and the real engine
(``reference.py``, TextWorld + AlfredDemangler(shuffle=False) + AlfredInfos, in
``$(repo)/.cache/alfworld-venv`` made by ``setup.sh``) plays each: a winning plan, then (every
other game) a few "near miss" commands, mostly inadmissible, then a seeded random walk over
admissible commands (biased towards object actions).

Checked against those real transcripts, after every command (observation, admissible
commands, won):

* ``spec.Spec``: the rules written down in README.md (so the README is exact);
* ``sim.household.alfworld_import``: names/placements of the loaded layout;
* askloop's native engine in the ``alfworld-0.4`` dialect, fed the imported layout
  (``native_play``), on the 210 games and on the "quirks" games (objects in two receptacles,
  contents of receptacle objects, "Next to it");
* askloop's native engine in the ``paper`` dialect on the json_2.1.1 games, against the real engine's
  text as the paper prints it (``as_the_paper_prints``).

The real engine's transcripts are recorded in ``fixtures/real_engine/`` (it takes it about 15 minutes
to play them all): every tenth game is played live on each run and must equal its recording, and a game
the recording lacks is played live.

Env: ASKLOOP_ALFWORLD_GAMES (default 210), ASKLOOP_ALFWORLD_LIVE_EVERY (default 10; 1 plays every game
live), ASKLOOP_ALFWORLD_RECORD=1 to play every game live and rewrite the recordings. The tests that need the
real engine carry the ``alfworld`` marker (``-m 'not alfworld'`` leaves them out); they run setup.sh first,
which installs it once and is then a no-op.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import random
import re
import subprocess
import time
from pathlib import Path

import pytest

from askloop.sim.household.alfworld_import import load_alfworld_game

from .client import Reference, ReferencePool
from .layouts import TASK_TYPES, random_layout, solve, stack_probe
from .make_game import split_name, write_game
from .spec import BANNER, Spec

HERE = Path(__file__).resolve().parent
N_GAMES = int(os.environ.get("ASKLOOP_ALFWORLD_GAMES", "210"))
N_GAMES_211 = max(6, N_GAMES // 5)
N_GAMES_QUIRKS = max(6, N_GAMES // 5)
WALK_STEPS = 20
RECORDINGS = HERE / "fixtures" / "real_engine"
RECORD = os.environ.get("ASKLOOP_ALFWORLD_RECORD") == "1"
LIVE_EVERY = int(os.environ.get("ASKLOOP_ALFWORLD_LIVE_EVERY", "10"))


# --------------------------------------------------------------------------- the real engine


@pytest.fixture(scope="session")
def alfworld_venv():
    proc = subprocess.run(["bash", str(HERE / "setup.sh")], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.fail("tests/alfworld_ref/setup.sh failed:\n" + proc.stdout[-3000:] + proc.stderr[-3000:])
    assert Reference.available()


def near_misses(layout: dict, rng: random.Random, n: int) -> list[str]:
    """Plausible commands, mostly inadmissible at the moment they are tried."""
    recs = [r["name"] for r in layout["receptacles"]]
    objs = [o["name"] for o in layout["objects"]] + [t["name"] for t in layout.get("toggles", [])]
    forms = [
        lambda: f"take {rng.choice(objs)} from {rng.choice(recs)}",
        lambda: f"put {rng.choice(objs)} in {rng.choice(recs)}",
        lambda: f"put {rng.choice(objs)} in/on {rng.choice(recs)}",
        lambda: f"move {rng.choice(objs)} to {rng.choice(recs)}",
        lambda: f"examine {rng.choice(objs)}",
        lambda: f"open {rng.choice(recs)}",
        lambda: f"close {rng.choice(recs)}",
        lambda: f"go to {rng.choice(recs)}",
        lambda: f"use {rng.choice(objs)}",
        lambda: f"{rng.choice(['heat', 'cool', 'clean', 'slice'])} {rng.choice(objs)} with {rng.choice(recs)}",
        lambda: rng.choice(["xyzzy", "LOOK", "  look  ", "go to", "take", "inventory please", "help"]),
    ]
    return [rng.choice(forms)() for _ in range(n)]


def make_runs(tmp: Path, n: int, logic: str = "0.4.2", base: int = 5000, quirks: bool = False) -> list[dict]:
    runs = []
    for i in range(n):
        tt = TASK_TYPES[i % len(TASK_TYPES)]
        layout = random_layout(base + i, tt, quirks=quirks)
        rng = random.Random(i)
        plan = solve(layout, logic)
        probes = near_misses(layout, rng, 6) if i % 2 == 0 else []
        prefix = plan + (stack_probe(layout, plan) if quirks else []) + probes
        path = write_game(layout, tmp / f"g{i:04d}", logic=logic)
        runs.append({"i": i, "layout": layout, "path": str(path), "plan": plan, "prefix": prefix, "logic": logic})
    return runs


def _walk_key(run: dict) -> str:
    """What the real engine's answer depends on: the game's files and the walk asked of it."""
    game = Path(run["path"])
    walk = json.dumps({"seed": run["i"], "steps": WALK_STEPS, "prefix": run["prefix"], "bias": 0.4})
    parts = [game.read_bytes(), (game.parent / "traj_data.json").read_bytes(), walk.encode()]
    return hashlib.sha256(b"\0".join(parts)).hexdigest()


def _recorded(name: str) -> dict[str, dict]:
    path = RECORDINGS / f"{name}.json.gz"
    return json.loads(gzip.decompress(path.read_bytes())) if path.exists() and not RECORD else {}


def _transcript(answer: dict) -> dict:
    """The engine's answer without what differs from one play to the next (its request number, its timings)."""
    return {key: answer[key] for key in ("initial", "steps", "names")}


def play_real(name: str, runs: list[dict]) -> list[dict]:
    """Each game's transcript from the real engine: played live, or read from the recording the real
    engine made of it (``fixtures/real_engine/NAME.json.gz``). Every LIVE_EVERY-th game is played live
    anyway and must equal its recording, so a stale recording fails; a game not in the recording is
    played live. ASKLOOP_ALFWORLD_RECORD=1 plays them all live and rewrites the recording."""
    recorded = _recorded(name)
    keys = [_walk_key(run) for run in runs]
    live = [k for k, run in enumerate(runs) if keys[k] not in recorded or run["i"] % LIVE_EVERY == 0]
    t0 = time.perf_counter()
    with ReferencePool(2) as pool:
        answers = pool.map(
            lambda ref, run: ref.walk(
                run["path"], seed=run["i"], steps=WALK_STEPS, prefix=run["prefix"], bias=0.4, names=True
            ),
            [runs[k] for k in live],
        )
    elapsed = time.perf_counter() - t0
    for k, answer in zip(live, answers, strict=True):
        played = _transcript(answer)
        stale = keys[k] in recorded and recorded[keys[k]] != played
        assert not stale, (
            f"game {runs[k]['i']} of {name} differs from its recording: rerun with ASKLOOP_ALFWORLD_RECORD=1"
        )
        recorded[keys[k]] = played
    for run, key in zip(runs, keys, strict=True):
        run["real"] = recorded[key]
    if RECORD:
        RECORDINGS.mkdir(exist_ok=True)
        (RECORDINGS / f"{name}.json.gz").write_bytes(gzip.compress(json.dumps(recorded).encode(), mtime=0))
    steps = sum(len(a["steps"]) for a in answers)
    print(
        f"\nreal alfworld engine ({name}): {len(live)} of {len(runs)} games live, {steps} steps in {elapsed:.1f} s"
        + (f"; per process {steps / sum(a['steps_s'] for a in answers):.1f} steps/s" if answers else "")
    )
    return runs


@pytest.fixture(scope="session")
def real_runs(alfworld_venv, tmp_path_factory):
    return play_real("standard", make_runs(tmp_path_factory.mktemp("alfworld-games"), N_GAMES))


@pytest.fixture(scope="session")
def real_runs_quirks(alfworld_venv, tmp_path_factory):
    """Rooms with what real ALFWorld problems have: objects in two receptacles, contents of
    receptacle objects, initial cool/hot objects, three receptacles at one location, objects
    moved between receptacles that share a location (then listed "Next to it"), and numeric
    facts in :init (distances, totalCost) that the real engine and the importer ignore."""
    return play_real(
        "quirks", make_runs(tmp_path_factory.mktemp("alfworld-games-quirks"), N_GAMES_QUIRKS, base=7000, quirks=True)
    )


@pytest.fixture(scope="session")
def real_runs_211(alfworld_venv, tmp_path_factory):
    """The older json_2.1.1 game files' grammar (what the ABA paper's transcripts show)."""
    return play_real("json_211", make_runs(tmp_path_factory.mktemp("alfworld-games-211"), N_GAMES_211, "2.1.1", 9000))


def first_mismatch(run: dict, play) -> str | None:
    """play(layout) -> (initial_obs, initial_admissible, step(cmd) -> (obs, admissible, won))."""
    real = run["real"]
    obs, adm, step = play(run["layout"])
    if obs != real["initial"]["obs"]:
        return f"initial observation:\n  ours {obs!r}\n  real {real['initial']['obs']!r}"
    if sorted(adm) != real["initial"]["admissible"]:
        return (
            f"initial admissible: ours-real {sorted(set(adm) - set(real['initial']['admissible']))}, "
            f"real-ours {sorted(set(real['initial']['admissible']) - set(adm))}"
        )
    for k, s in enumerate(real["steps"]):
        obs, adm, won = step(s["command"])
        where = f"step {k} {s['command']!r}"
        if obs != s["obs"]:
            return f"{where}: observation\n  ours {obs!r}\n  real {s['obs']!r}"
        if sorted(adm) != s["admissible"]:
            return (
                f"{where}: admissible ours-real {sorted(set(adm) - set(s['admissible']))}, "
                f"real-ours {sorted(set(s['admissible']) - set(adm))}"
            )
        if bool(won) != s["won"]:
            return f"{where}: won ours {won} real {s['won']}"
    return None


def spec_play(layout, logic="0.4.2"):
    spec = Spec(layout, logic)

    def step(cmd):
        obs = spec.step(cmd)
        return obs, spec.admissible(), spec.won()

    return spec.intro(), spec.admissible(), step


def native_play(layout):
    """askloop's engine, alfworld-0.4 dialect, on the layout as the importer gives it."""
    from askloop.sim.household.layout import Layout
    from askloop.sim.household.world import HouseholdWorld

    world = HouseholdWorld(dialect="alfworld-0.4", layout=Layout.from_dict(layout))
    obs, info = world.reset(seed=0)

    def step(cmd):
        obs, _reward, _terminated, _truncated, info = world.step(cmd)
        return obs, info["admissible_commands"], info["won"]

    return obs, info["admissible_commands"], step


def imported(run) -> dict:
    return load_alfworld_game(
        json.loads(Path(run["path"]).read_text()), json.loads((Path(run["path"]).parent / "traj_data.json").read_text())
    )


def report(bad: list[tuple[int, str]], total: int) -> str:
    lines = [f"{len(bad)} of {total} games differ from alfworld==0.4.2; first ones:"]
    lines += [f"- game {i} ({TASK_TYPES[i % 6]}): {msg}" for i, msg in bad[:5]]
    return "\n".join(lines)


# --------------------------------------------------------------------------- tests


@pytest.mark.alfworld
def test_plans_win_in_the_real_engine(real_runs):
    for run in real_runs:
        real = run["real"]
        if not run["plan"]:  # the objects happen to start where they belong
            assert real["initial"]["won"], run["i"]
            continue
        plan_steps = real["steps"][: len(run["plan"])]
        assert [s["command"] for s in plan_steps] == run["plan"]
        assert all(s["obs"] != "Nothing happens." for s in plan_steps), run["i"]
        assert plan_steps[-1]["won"], f"plan does not win game {run['i']}"
    assert len(real_runs) >= min(N_GAMES, 200)


@pytest.mark.alfworld
def test_every_task_type_and_feature_is_exercised(real_runs):
    types = {run["layout"]["task"]["type"] for run in real_runs}
    assert types == set(TASK_TYPES)
    cmds = {s["command"].split(" ")[0] for run in real_runs for s in run["real"]["steps"]}
    assert {
        "go",
        "open",
        "close",
        "take",
        "move",
        "heat",
        "cool",
        "clean",
        "use",
        "examine",
        "look",
        "inventory",
        "help",
        "put",
    } <= cmds
    rec = [r for run in real_runs for r in run["layout"]["receptacles"]]
    assert any(r.get("open") for r in rec) and any(r.get("openable") and not r.get("open") for r in rec)
    assert any("location" in r for r in rec)
    assert any(run["layout"].get("start") for run in real_runs)
    counts = [max(split_name(r["name"])[1] for r in run["layout"]["receptacles"]) for run in real_runs]
    assert max(counts) >= 3


@pytest.mark.alfworld
def test_importer_names_match_the_real_demangler(real_runs):
    for run in real_runs:
        layout = imported(run)
        real_names = set(run["real"]["names"].values())
        ours = {r["name"] for r in layout["receptacles"]} | {o["name"] for o in layout["objects"] + layout["toggles"]}
        assert ours <= real_names, run["i"]
        want = {r["name"] for r in run["layout"]["receptacles"]} | {o["name"] for o in run["layout"]["objects"]}
        want |= {t["name"] for t in run["layout"]["toggles"]}
        assert ours == want, run["i"]
        assert {o["name"]: o["in"] for o in layout["objects"]} == {o["name"]: o["in"] for o in run["layout"]["objects"]}
        assert layout["task"] == run["layout"]["task"]
        assert layout["task_text"] == run["layout"]["task_text"]


@pytest.mark.alfworld
def test_readme_rules_match_the_real_engine(real_runs):
    bad = [(run["i"], m) for run in real_runs if (m := first_mismatch(run, spec_play))]
    assert not bad, report(bad, len(real_runs))


@pytest.mark.alfworld
def test_imported_layout_replays_like_the_real_engine(real_runs):
    """spec on the importer's layout (not the generator's) gives the same transcript."""
    bad = []
    for run in real_runs:
        layout = imported(run)
        m = first_mismatch({**run, "layout": layout}, spec_play)
        if m:
            bad.append((run["i"], m))
    assert not bad, report(bad, len(real_runs))


@pytest.mark.alfworld
def test_readme_rules_match_the_real_engine_on_json_211_files(real_runs_211):
    bad = []
    for run in real_runs_211:
        m = first_mismatch({**run, "layout": imported(run)}, lambda lay: spec_play(lay, "2.1.1"))
        if m:
            bad.append((run["i"], m))
    assert not bad, report(bad, len(real_runs_211))
    assert any("You arrive at loc " in s["obs"] for run in real_runs_211 for s in run["real"]["steps"])
    assert any(
        s["command"].startswith("put ") and s["obs"].startswith("You put the ")
        for run in real_runs_211
        for s in run["real"]["steps"]
    )


def as_the_paper_prints(real: dict) -> dict:
    """The real engine's transcript of a json_2.1.1 game as the paper's transcripts print it: no welcome banner, the
    task after the first look on its line, no ``You arrive at loc N.``; ``help`` offered (as alfworld 0.4.2 does) and
    commands taken up to case and spacing, so those two kinds of step are not compared (neither changes the room)."""

    def said(text: str) -> str:
        return re.sub(r"^You arrive at loc \d+\. ", "", text)

    first = real["initial"]
    opening = first["obs"].removeprefix(BANNER).replace("\n\nYour task is to: ", " Your task is to: ")
    steps = [{**s, "obs": said(s["obs"]), "admissible": sorted([*s["admissible"], "help"])} for s in real["steps"]]
    return {"initial": {**first, "obs": opening, "admissible": sorted([*first["admissible"], "help"])}, "steps": steps}


def lenient(command: str) -> bool:
    """A command the paper's dialect takes and the real engine does not: ``help``, or one whose case or inner spacing
    differs from an admissible command's (the real engine strips a command, then matches it exactly)."""
    return command.strip() == "help" or command.strip() != " ".join(command.lower().split())


def paper_dialect_play(layout):
    """askloop's engine in the paper's dialect, on the layout as the importer gives it; its lenient steps answered
    as the real engine answers them."""
    from askloop.sim.household.layout import Layout
    from askloop.sim.household.world import HouseholdWorld

    world = HouseholdWorld(dialect="paper", layout=Layout.from_dict(layout))
    obs, info = world.reset(seed=0)

    def step(cmd):
        obs, _reward, _terminated, _truncated, info = world.step(cmd)
        return "Nothing happens." if lenient(cmd) else obs, info["admissible_commands"], info["won"]

    return obs, info["admissible_commands"], step


@pytest.mark.alfworld
def test_the_paper_dialect_matches_the_real_engine_on_json_211_files(real_runs_211):
    """The paper dialect on ALFWorld's json_2.1.1 game files says what the real engine says on them, as the paper prints
    it."""
    bad = []
    for run in real_runs_211:
        played = {**run, "layout": imported(run), "real": as_the_paper_prints(run["real"])}
        try:
            m = first_mismatch(played, paper_dialect_play)
        except Exception as e:  # a crash is a mismatch too
            m = f"{type(e).__name__}: {e}"
        if m:
            bad.append((run["i"], m))
    assert not bad, report(bad, len(real_runs_211))
    steps = [s for run in real_runs_211 for s in run["real"]["steps"]]
    assert any(s["command"].startswith("put ") and s["obs"].startswith("You put the ") for s in steps)


@pytest.mark.alfworld
def test_readme_rules_match_the_real_engine_with_alfworld_quirks(real_runs_quirks):
    bad = []
    for run in real_runs_quirks:
        m = first_mismatch({**run, "layout": imported(run)}, spec_play)
        if m:
            bad.append((run["i"], m))
    assert not bad, report(bad, len(real_runs_quirks))
    assert any("Next to it, you see a " in s["obs"] for run in real_runs_quirks for s in run["real"]["steps"])
    problems = [json.loads(Path(run["path"]).read_text())["pddl_problem"] for run in real_runs_quirks]
    assert all("(= (distance loc_bar_" in p and "(= (totalCost) 0)" in p for p in problems)  # numeric facts, ignored


def native_mismatches(runs):
    """(run number, first mismatch) of each recorded run that the native engine, on the imported game, plays
    otherwise than the real engine did."""
    bad = []
    for run in runs:
        try:
            m = first_mismatch({**run, "layout": imported(run)}, native_play)
        except Exception as e:  # a crash is a mismatch too
            m = f"{type(e).__name__}: {e}"
        if m:
            bad.append((run["i"], m))
    return bad


@pytest.mark.alfworld
def test_native_engine_matches_the_real_engine_with_alfworld_quirks(real_runs_quirks):
    bad = native_mismatches(real_runs_quirks)
    assert not bad, report(bad, len(real_runs_quirks))


@pytest.mark.alfworld
def test_native_engine_matches_the_real_engine(real_runs):
    bad = native_mismatches(real_runs)
    assert not bad, report(bad, len(real_runs))


# --------------------------------------------------------------------------- offline (fixtures)


def _fixture_runs():
    data = json.loads((HERE / "fixtures" / "transcripts.json").read_text())
    return [
        {"i": k, "layout": t["layout"], "real": {"initial": t["initial"], "steps": t["steps"]}}
        for k, t in enumerate(data)
    ]


@pytest.mark.parametrize("run", _fixture_runs(), ids=lambda r: r["layout"]["task"]["type"])
def test_readme_rules_match_recorded_transcripts(run):
    assert first_mismatch(run, spec_play) is None


@pytest.mark.parametrize("run", _fixture_runs(), ids=lambda r: r["layout"]["task"]["type"])
def test_native_engine_matches_recorded_transcripts(run):
    from .make_game import build

    game, traj = build(run["layout"])
    assert first_mismatch({**run, "layout": load_alfworld_game(game, traj)}, native_play) is None


# --------------------------------------------------------------------------- real ALFWorld data, if present


@pytest.mark.alfworld
@pytest.mark.skipif(
    not os.environ.get("ASKLOOP_ALFWORLD_DATA"),
    reason="set ASKLOOP_ALFWORLD_DATA to a folder of ALFWorld game files (json_2.1.x)",
)
def test_real_alfworld_data(alfworld_venv):
    from .check_real_data import check

    bad = check(
        Path(os.environ["ASKLOOP_ALFWORLD_DATA"]), int(os.environ.get("ASKLOOP_ALFWORLD_DATA_GAMES", "0")) or None
    )
    assert not bad, "\n".join(f"{p}: {m}" for p, m in bad[:5])
