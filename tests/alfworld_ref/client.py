"""Drive tests/alfworld_ref/reference.py (the real alfworld==0.4.2 engine) from askloop's venv.

    with Reference() as ref:
        answer = ref.play(game_path, ["go to drawer 1", "open drawer 1"])
        answer = ref.walk(game_path, seed=1, steps=40)

`Reference.available()` tells whether the alfworld venv exists (setup.sh not run -> skip).
"""

from __future__ import annotations

import itertools
import json
import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
PYTHON = REPO / ".cache" / "alfworld-venv" / "bin" / "python"
SCRIPT = HERE / "reference.py"


class ReferenceError(RuntimeError):
    pass


class Reference:
    def __init__(self, python: Path | str = PYTHON):
        self.python = str(python)
        self.proc: subprocess.Popen | None = None
        self._ids = itertools.count()

    @staticmethod
    def available() -> bool:
        return PYTHON.exists()

    def start(self) -> Reference:
        if self.proc is None:
            self.proc = subprocess.Popen(
                [self.python, str(SCRIPT)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
            )
        return self

    def request(self, req: dict) -> dict:
        self.start()
        rid = next(self._ids)
        self.proc.stdin.write(json.dumps({**req, "id": rid}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise ReferenceError("reference engine exited")
        answer = json.loads(line)
        if answer.get("id") != rid:
            raise ReferenceError(f"out-of-order answer {answer.get('id')} != {rid}")
        if not answer.get("ok"):
            raise ReferenceError(answer.get("error", "?") + "\n" + answer.get("traceback", ""))
        return answer

    def play(self, game: Path | str, commands: list[str], names: bool = False) -> dict:
        return self.request({"game": str(game), "commands": list(commands), "names": names})

    def walk(
        self,
        game: Path | str,
        seed: int,
        steps: int,
        stop_when_won: bool = False,
        prefix: list[str] = (),
        bias: float = 0.0,
        names: bool = False,
    ) -> dict:
        return self.request(
            {
                "game": str(game),
                "names": names,
                "random_walk": {
                    "seed": seed,
                    "steps": steps,
                    "stop_when_won": stop_when_won,
                    "prefix": list(prefix),
                    "bias": bias,
                },
            }
        )

    def close(self) -> None:
        if self.proc is not None:
            try:
                self.proc.stdin.write('{"quit": true}\n')
                self.proc.stdin.close()
                self.proc.wait(timeout=10)
            except Exception:
                self.proc.kill()
            self.proc = None

    def __enter__(self) -> Reference:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


class ReferencePool:
    """n Reference subprocesses used from threads: map(fn, items) with fn(ref, item)."""

    def __init__(self, n: int = 2):
        self.refs = [Reference() for _ in range(max(1, n))]

    def map(self, fn, items):
        import queue
        import threading

        items = list(items)
        results = [None] * len(items)
        errors: list[BaseException] = []
        todo: queue.Queue = queue.Queue()
        for i in range(len(items)):
            todo.put(i)

        def worker(ref):
            while not errors:
                try:
                    i = todo.get_nowait()
                except queue.Empty:
                    return
                try:
                    results[i] = fn(ref, items[i])
                except BaseException as e:  # re-raised below
                    errors.append(e)

        threads = [threading.Thread(target=worker, args=(r.start(),)) for r in self.refs]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]
        return results

    def close(self):
        for r in self.refs:
            r.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
