"""Check the importer and spec.py against the real engine on real ALFWorld game files.

The ALFWorld data is not reachable from CI; where a copy exists (json_2.1.1 or json_2.1.2
folders with game.tw-pddl + traj_data.json), run from askloop's venv:

    .venv/bin/python -m tests.alfworld_ref.check_real_data /path/to/json_2.1.1 [--games N] [--steps N]

or set ASKLOOP_ALFWORLD_DATA=/path for test_conformance.py's test_real_alfworld_data. For each
game: the importer's names must equal the real demangler's, and spec.Spec (fed the imported
layout; grammar variant detected from the file) must reproduce a seeded random walk step by step.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from askloop.sim.household.alfworld_import import load_alfworld_dir

from .client import ReferencePool
from .spec import Spec


def logic_of(game_path: Path) -> str:
    grammar = json.loads(game_path.read_text()).get("grammar", "")
    return "2.1.1" if "{lend.name}" in grammar or "put {o} in/on {r}" in grammar else "0.4.2"


def check_game(ref, game_path: Path, seed: int, steps: int, native: bool = False) -> str | None:
    layout = load_alfworld_dir(game_path.parent)
    logic = logic_of(game_path)
    answer = ref.walk(game_path, seed=seed, steps=steps, bias=0.4, names=True)
    if native:
        from .test_conformance import first_mismatch, native_play

        if logic != "0.4.2":
            return None  # the native alfworld-0.4 dialect is the json_2.1.2 / 0.4.2 text
        try:
            return first_mismatch({"layout": layout, "real": answer}, native_play)
        except Exception as e:
            return f"native engine: {type(e).__name__}: {e}"
    real = {v for k, v in answer["names"].items() if "_bar_" in k and not k.startswith("loc_bar_")}
    ours = {r["name"] for r in layout["receptacles"]} | {o["name"] for o in layout["objects"] + layout["toggles"]}
    ours |= {f["name"] for f in layout.get("floor_objects", [])}
    if not ours <= real:
        return f"names not in the real engine: {sorted(ours - real)[:5]}"
    spec = Spec(layout, logic)
    if spec.intro() != answer["initial"]["obs"]:
        return f"intro\n  ours {spec.intro()!r}\n  real {answer['initial']['obs']!r}"
    if spec.admissible() != answer["initial"]["admissible"]:
        return f"initial admissible: {sorted(set(spec.admissible()) ^ set(answer['initial']['admissible']))}"
    for k, s in enumerate(answer["steps"]):
        obs = spec.step(s["command"])
        if obs != s["obs"]:
            return f"step {k} {s['command']!r}\n  ours {obs!r}\n  real {s['obs']!r}"
        if spec.admissible() != s["admissible"]:
            return (
                f"step {k} {s['command']!r} admissible: ours-real {sorted(set(spec.admissible()) - set(s['admissible']))} "
                f"real-ours {sorted(set(s['admissible']) - set(spec.admissible()))}"
            )
        if spec.won() != s["won"]:
            return f"step {k} {s['command']!r}: won ours {spec.won()} real {s['won']}"
    return None


def check(
    root: Path,
    games: int | None = None,
    steps: int = 20,
    processes: int = 2,
    native: bool = False,
    logic: str | None = None,
    checked: list | None = None,
    only: set[str] | None = None,
) -> list[tuple[str, str]]:
    """logic="0.4.2" first rewrites json_2.1.1 files as ALFWorld's 2.1.2 patch does (to a temp dir)."""
    paths = sorted(Path(root).rglob("game.tw-pddl"))
    # the games AlfredTWEnv plays: traj_data.json beside, not movable/sliced, "solvable": true
    # (the unsolvable ones may not even load: Fast Downward reduces them to a dummy task and
    # TextWorld fails with KeyError: 'val1')
    paths = [
        p
        for p in paths
        if (p.parent / "traj_data.json").exists()
        and "movable" not in str(p)
        and "Sliced" not in str(p)
        and json.loads(p.read_text()).get("solvable")
    ]
    if only:
        paths = [p for p in paths if str(p) in only]
    if games:
        paths = paths[:games]
    if checked is not None:
        checked.extend(paths)
    tmp = None
    if logic == "0.4.2":
        import tempfile

        tmp = tempfile.TemporaryDirectory()
        paths = [patch_to_212(p, Path(tmp.name) / f"g{k:05d}") for k, p in enumerate(paths)]
    try:
        with ReferencePool(processes) as pool:
            results = pool.map(lambda ref, ip: check_game(ref, ip[1], ip[0], steps, native), list(enumerate(paths)))
    finally:
        if tmp:
            tmp.cleanup()
    return [(str(p), r) for p, r in zip(paths, results, strict=True) if r]


def patch_to_212(game_path: Path, out: Path) -> Path:
    """What ALFWorld's patch does to json_2.1.1 files: json_2.1.2, the data alfworld 0.4.2 downloads."""
    from .make_game import logic_files

    data = json.loads(game_path.read_text())
    g = data["grammar"]
    if "{lend.name}" in g or "put {o} in/on {r}" in g:
        g = g.replace("You arrive at {lend.name}.", "You arrive at {r.name}.")
        g = g.replace("put {o} in/on {r}", "move {o} to {r}")
        g = g.replace("You put the {o.name} in/on the {r.name}.", "You move the {o.name} to the {r.name}.")
        domain_042, grammar_042 = logic_files()
        i = grammar_042.index("action help {")
        g = g.rstrip("\n") + "\n\n" + grammar_042[i:]
        if "(:action help" not in data["pddl_domain"]:
            j = domain_042.index("(:action help")
            before, after = data["pddl_domain"].rsplit(")", 1)
            data["pddl_domain"] = before + domain_042[j:].rsplit(")", 1)[0] + ")" + after
    data["grammar"] = g
    out.mkdir(parents=True, exist_ok=True)
    (out / "game.tw-pddl").write_text(json.dumps(data))
    (out / "traj_data.json").write_text((game_path.parent / "traj_data.json").read_text())
    return out / "game.tw-pddl"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root")
    ap.add_argument("--games", type=int, default=None)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--as-212", action="store_true", help="first patch json_2.1.1 files to json_2.1.2")
    ap.add_argument("--native", action="store_true", help="also compare askloop's native engine (0.4.2 text)")
    args = ap.parse_args(argv)
    checked: list = []
    bad = check(
        Path(args.root),
        args.games,
        args.steps,
        native=args.native,
        logic="0.4.2" if args.as_212 else None,
        checked=checked,
    )
    for path, msg in bad[:20]:
        print(f"{path}: {msg}")
    print(f"{len(bad)} of {len(checked)} games mismatch")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
