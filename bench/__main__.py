"""``make bench``: run every benchmark module and print its figures."""

from __future__ import annotations

import gc
import importlib
import sys

MODULES = [
    "bench.bench_text",
    "bench.bench_alfworld",
    "bench.bench_rest",
    "bench.bench_arm_sim",
    "bench.bench_live3d",
    "bench.bench_arm_episodes",
    "bench.bench_soak",
    "bench.bench_volunteers",
    "bench.bench_routing",
    "bench.bench_study",
    "bench.bench_runs",
    "bench.bench_export",
    "bench.bench_review",
]


def main(names: list[str]) -> None:
    modules = {name: importlib.import_module(name) for name in names or MODULES}
    # What the imports loaded (some 200,000 objects) is frozen out of this process's garbage collector, as the server
    # freezes its own: a full collection walked it all, 140-210 ms in which the bench's clients (the volunteers'
    # sockets, the evaluators) read nothing, and every answer of a burst was timed that much late.
    gc.collect()
    gc.freeze()
    for name, module in modules.items():
        print(f"== {name}", flush=True)
        for figure in module.run():
            print(figure.line(), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
