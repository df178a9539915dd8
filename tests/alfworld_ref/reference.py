"""The real alfworld==0.4.2 engine as a JSON-lines subprocess.

Run with the alfworld venv's python (tests/alfworld_ref/setup.sh creates it):

    .cache/alfworld-venv/bin/python tests/alfworld_ref/reference.py

One request per stdin line, one JSON answer per stdout line, many games per process.

Requests::

    {"game": "/path/game.tw-pddl", "commands": ["go to drawer 1", ...]}
    {"game": "/path/game.tw-pddl", "random_walk": {"seed": 3, "steps": 40, "stop_when_won": false,
                                                   "prefix": ["go to fridge 1"], "bias": 0.5}}
    {"game": "/path/game.tw-pddl", "names": true}        # also return the demangler's names
    {"quit": true}

Each game request may carry an "id" that is echoed back. Answer::

    {"id": ..., "ok": true,
     "initial": {"obs": "...", "admissible": [...], "won": false, "done": false},
     "steps": [{"command": "...", "obs": "...", "admissible": [...], "won": bool, "done": bool}, ...],
     "names": {"<pddl id>": "mug 2", ...},              # only when asked
     "reset_s": 0.01, "steps_s": 0.2}

or {"id": ..., "ok": false, "error": "..."}.

The engine is launched exactly as ALFWorld's AlfredTWEnv does, minus the gym batching:
textworld.start(game_file, EnvInfos(won=True, admissible_commands=True, extras=["gamefile"]),
wrappers=[AlfredDemangler(shuffle=False), AlfredInfos]). A random walk first plays
"prefix", then picks uniformly (random.Random(seed)) among the admissible commands of the
current state; with probability "bias" it picks instead among the admissible commands that
are not go to/look/help/inventory/examine (when there are any), so that objects get moved.
"""

import json
import random
import sys
import time
import traceback

NAVIGATION = ("go to ", "look", "help", "inventory", "examine ")


def main():
    import textworld
    from alfworld.agents.environment.alfred_tw_env import AlfredDemangler, AlfredInfos

    request_infos = textworld.EnvInfos(won=True, admissible_commands=True, extras=["gamefile"])
    out = sys.stdout

    def state(gs, done):
        return {"obs": gs.feedback, "admissible": list(gs.admissible_commands), "won": bool(gs.won), "done": bool(done)}

    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        rid = None
        try:
            req = json.loads(line)
            rid = req.get("id")
            if req.get("quit"):
                break
            t0 = time.perf_counter()
            env = textworld.start(
                req["game"], request_infos=request_infos, wrappers=[AlfredDemangler(shuffle=False), AlfredInfos]
            )
            gs = env.reset()
            t1 = time.perf_counter()
            answer = {"id": rid, "ok": True, "initial": state(gs, False), "steps": []}
            if req.get("names"):
                answer["names"] = {k: info.name for k, info in gs["_entity_infos"].items()}
            commands = req.get("commands")
            walk = req.get("random_walk")
            if walk is not None:
                rng = random.Random(walk.get("seed", 0))
                bias = float(walk.get("bias", 0.0))
                for cmd in walk.get("prefix", []):
                    gs, _, done = env.step(cmd)
                    answer["steps"].append({"command": cmd, **state(gs, done)})
                for _ in range(int(walk.get("steps", 30))):
                    adm = list(gs.admissible_commands)
                    acts = [c for c in adm if not c.startswith(NAVIGATION)]
                    cmd = rng.choice(acts) if acts and rng.random() < bias else rng.choice(adm)
                    gs, _, done = env.step(cmd)
                    answer["steps"].append({"command": cmd, **state(gs, done)})
                    if done and walk.get("stop_when_won", False):
                        break
            else:
                for cmd in commands or []:
                    gs, _, done = env.step(cmd)
                    answer["steps"].append({"command": cmd, **state(gs, done)})
            t2 = time.perf_counter()
            answer["reset_s"] = round(t1 - t0, 4)
            answer["steps_s"] = round(t2 - t1, 4)
            env.close()
        except Exception as e:  # report, keep serving
            answer = {"id": rid, "ok": False, "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}
        out.write(json.dumps(answer) + "\n")
        out.flush()


if __name__ == "__main__":
    main()
