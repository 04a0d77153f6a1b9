"""Bench simulation speed: one run at a time against runs in lockstep (``simulate_many``).

    python benchmarks/sim_speed.py [--sizes 64 256 1024] [--seconds 2] [--single 8] [--base DIR] [--no-record]

The runs: ``random_scenario(seed, False)`` for seeds 0, 1, ... (free, each on its own rig
spread), from 17 s for ``--seconds`` of simulated time. One at a time: the first ``--single``
seeds through ``simulate``, in this tree and in ``--base`` (default /work/wt/base: main's
commit before lockstep), the baseline of the 30-100x target. Lockstep: the first N seeds
through ``simulate_many`` for each N of ``--sizes``, keeping the operating study's five signals.
Each measurement runs in its own process: its CPU time and peak RSS are its own. Figure:
simulated seconds per CPU second, per run (the same seeds in every row).

Then the live bench node's cost (it ticks ``BenchRun.step`` at 1 kHz, one run): CPU per step
over 5000 steps of the node's default scenario after 1000 of warm-up, in this tree and in
``--base``. Rows go to benchmarks/results.json / RESULTS.md unless --no-record.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results import record  # noqa: E402  (benchmarks/ is not a package)

HERE = Path(__file__).resolve().parent.parent
TARGET = 30.0     # the issue: 30-100x the one-at-a-time simulation of before

_PRELUDE = """
import json, resource, sys, time
from dataclasses import replace
from eha_fdd.bench.scenarios import random_scenario
n, seconds = int(sys.argv[1]), float(sys.argv[2])
runs = [(replace(s, end_s=s.start_s + seconds), p) for s, p in (random_scenario(i, False) for i in range(n))]
t0 = time.process_time()
"""
_DONE = """
cpu = time.process_time() - t0
print(json.dumps(dict(cpu_s=cpu, rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)))
"""
SINGLE = _PRELUDE + """
from eha_fdd.bench.simulate import simulate
for s, p in runs:
    simulate(s, p)
""" + _DONE
LOCKSTEP = _PRELUDE + """
from eha_fdd.bench.simulate import simulate_many
from eha_fdd.studies.operating import INPUTS
simulate_many(runs, signals=("t",) + INPUTS, min_lockstep=1)
""" + _DONE
LIVE_STEP = """
import json, time
from eha_fdd.bench.params import BenchParams, ScenarioParams
from eha_fdd.bench.scenarios import from_params
from eha_fdd.bench.simulate import BenchRun
run = BenchRun(from_params(ScenarioParams()), BenchParams())
for _ in range(1000):
    run.step()
t0 = time.process_time()
for _ in range(5000):
    run.step()
print(json.dumps(dict(us_per_step=(time.process_time() - t0) / 5000 * 1e6)))
"""


def child(tree: Path, code: str, *args) -> dict:
    """``code`` run by this Python with ``tree`` first on the path; its JSON line."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], env=env, cwd=tree, capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per run (default 2)")
    ap.add_argument("--single", type=int, default=8, help="runs timed one at a time (default 8)")
    ap.add_argument("--base", type=Path, default=Path("/work/wt/base"))
    ap.add_argument("--no-record", action="store_true")
    a = ap.parse_args()
    rate = {}   # simulated s per CPU s, per run

    def per_cpu(n: int, r: dict) -> float:
        return n * a.seconds / r["cpu_s"]

    before = child(a.base, SINGLE, a.single, a.seconds)
    rate["before"] = per_cpu(a.single, before)
    after = child(HERE, SINGLE, a.single, a.seconds)
    rate["single"] = per_cpu(a.single, after)
    print(f"one at a time, before: {rate['before']:.3g} simulated s per CPU s; now: {rate['single']:.3g} "
          f"({rate['single'] / rate['before']:.2f}x)")
    lockstep = {}
    for n in a.sizes:
        lockstep[n] = r = child(HERE, LOCKSTEP, n, a.seconds)
        rate[n] = per_cpu(n, r)
        print(f"lockstep {n:5d} runs: {rate[n]:.3g} simulated s per CPU s ({rate[n] / rate['before']:.1f}x before, "
              f"{rate[n] / rate['single']:.1f}x one at a time now), peak RSS {r['rss_mb']:.0f} MB")
    live_before = child(a.base, LIVE_STEP)["us_per_step"]
    live_after = child(HERE, LIVE_STEP)["us_per_step"]
    print(f"live bench BenchRun.step: {live_after:.1f} us CPU per step, before {live_before:.1f} us "
          f"({live_before / live_after:.2f}x cheaper)")
    if a.no_record:
        return
    unit = "simulated s / CPU s"
    record("sim_speed", "one run at a time (simulate), before lockstep", rate["before"], unit, "",
           baseline=f"{a.single} free random runs, {a.seconds:g} s each")
    record("sim_speed", "one run at a time (simulate)", rate["single"], unit, "",
           baseline=f"before: {rate['before']:.3g}",
           ratio=f"{rate['single'] / rate['before']:.2f}x before")
    for n in a.sizes:
        x = rate[n] / rate["before"]
        record("sim_speed", f"lockstep, {n} runs (simulate_many)", rate[n], unit,
               f"≥ {TARGET:g}x one at a time before", baseline=f"before: {rate['before']:.3g}; now one at a time: "
               f"{rate['single']:.3g}", ratio=f"{x:.1f}x before, {rate[n] / rate['single']:.1f}x one at a time now",
               met=x >= TARGET)
        record("sim_speed", f"lockstep, {n} runs: peak RSS", lockstep[n]["rss_mb"], "MB", "",
               baseline=f"{a.seconds:g} s runs, 5 signals kept")
    record("sim_speed", "live bench: CPU per BenchRun.step", live_after, "us", "≤ before",
           baseline=f"before: {live_before:.1f} us", ratio=f"{live_before / live_after:.2f}x cheaper",
           met=live_after <= live_before)


if __name__ == "__main__":
    main()
