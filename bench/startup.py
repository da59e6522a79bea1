"""Start-up cost of each process: the time to import what it needs before its first frame.

    python bench/startup.py [--repeats N] [--json]

For each process (system-pc, simulator-pc, converter-box) a fresh interpreter imports the modules
that process loads before it opens its links, timed from the interpreter's start to the end of
the imports (so numpy, OpenCV, zenoh, rerun and the compiled kernels are all in the figure):

- warm: the compiled kernels load from numba's cache (the normal start); the median of
  ``--repeats`` runs;
- cold: an empty numba cache (``NUMBA_CACHE_DIR`` set to a new folder), so every kernel is
  compiled: a first start after installing, or a start where the package folder is read-only;
- no-jit: ``RLSTEER_NO_JIT=1`` (the numpy reference forms, numba never imported) where the code
  knows that switch.

Timings are wall clock on whatever the machine is doing; compare two trees back to back in one
run (``PYTHONPATH=OTHER_TREE python bench/startup.py`` for the other one).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

PROCESSES: dict[str, list[tuple[str, ...]]] = {
    # the modules a process imports before its links open: the first name that exists is taken
    # (the tree before the package split had other module paths)
    "system-pc": [
        ("system_pc.process",),
        ("system_pc.learner",),
        ("bridge.sources.open", "bridge.sources"),
        ("bridge.steering_link",),
        ("bridge.runlog.log", "bridge.runlog"),
    ],
    "simulator-pc": [
        ("simulator_pc.process",),
        ("simulator_pc.simulation",),
        ("bridge.noise.link", "bridge.noise"),
        ("bridge.video",),
        ("bridge.steering_link",),
        ("simulator_pc.eps",),
        ("bridge.runlog.log", "bridge.runlog"),
    ],
    "converter-box": [("bridge.converter_box",)],
}

_SNIPPET = """
import importlib, importlib.util, sys, time
for options in {options!r}:
    for name in options:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        if found:
            importlib.import_module(name)
            break
    else:
        raise SystemExit("none of " + repr(options) + " found")
print(time.time())
"""


def _one(options: list[tuple[str, ...]], env: dict[str, str]) -> float:
    t0 = time.time()
    out = subprocess.run(
        [sys.executable, "-c", _SNIPPET.format(options=options)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return float(out.stdout.strip().splitlines()[-1]) - t0


def measure(repeats: int) -> dict[str, dict[str, float]]:
    """Seconds per process and case: warm (median), cold, no-jit (median)."""
    base = dict(os.environ)
    base.pop("RLSTEER_NO_JIT", None)
    results: dict[str, dict[str, float]] = {}
    for name, options in PROCESSES.items():
        _one(options, base)  # fill the cache (and the OS's file cache) first
        warm = statistics.median(_one(options, base) for _ in range(repeats))
        with tempfile.TemporaryDirectory() as cache:
            cold = _one(options, {**base, "NUMBA_CACHE_DIR": cache})
        nojit = statistics.median(
            _one(options, {**base, "RLSTEER_NO_JIT": "1"}) for _ in range(repeats)
        )
        results[name] = {"warm_s": warm, "cold_s": cold, "no_jit_s": nojit}
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="warm runs per process (median)")
    parser.add_argument("--json", action="store_true", help="JSON summary as the last line")
    args = parser.parse_args(argv)
    load = os.getloadavg()
    print(f"tree: {os.environ.get('PYTHONPATH') or 'installed'}; load {load[0]:.2f} {load[1]:.2f}")
    results = measure(args.repeats)
    print(f"{'process':<15}{'warm [s]':>10}{'cold [s]':>10}{'no-jit [s]':>12}")
    for name, r in results.items():
        print(f"{name:<15}{r['warm_s']:>10.2f}{r['cold_s']:>10.2f}{r['no_jit_s']:>12.2f}")
    if args.json:
        summary: dict[str, Any] = {"load": load, "processes": results}
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
