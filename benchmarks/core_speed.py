"""Core speed: streaming step() per sample, and the batch path on a 1-hour 1 kHz array.

    python benchmarks/core_speed.py [N_STREAM] [--batch N_BATCH] [--no-record]

N_STREAM (default 100 000) samples are timed one step() each (p50/p99); beside them, the
observer's 5-state update in plain floats (what Estimator.step does) against numpy 5x5
products. N_BATCH (default 3 600 000 = 1 h at 1 kHz) samples go through run(fast=True),
best of 3; the exact run() is timed on the first tenth (at most 360 000 samples, its rows
are Python tuples), in the same run, and the two are compared output by output there.
The input is Table 5.1 case 5 (13 s, simulated once) repeated, with continuous stamps.
Rows go to benchmarks/results.json / RESULTS.md unless --no-record.
"""
import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from eha_fdd.bench.scenarios import table_case
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.batch import FAST_RTOL
from eha_fdd.core.params import DetectorParams
from eha_fdd.core.pipeline import BATCH_FIELDS, Detector

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results import record  # noqa: E402  (benchmarks/ is not a package)

KEYS = ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")
STEP_TARGET_US = 20.0
BATCH_TARGET = 1e6
clock = time.perf_counter


def inputs(n: int) -> tuple[list[np.ndarray], np.ndarray]:
    sig = simulate(table_case(5))
    return [np.resize(sig[k], n) for k in KEYS], np.arange(n, dtype=np.int64) * 1_000_000 + 17_000_000_000


def time_steps(cols: list[np.ndarray]) -> np.ndarray:
    step = Detector(DetectorParams()).step
    times = np.empty(len(cols[0]))
    for k, (u, y, w, r) in enumerate(zip(*(c.tolist() for c in cols))):
        t0 = clock()
        step(u, y, w, r)
        times[k] = clock() - t0
    return times * 1e6


def time_observer_updates(cols: list[np.ndarray]) -> tuple[float, float]:
    """p50 of the bare z <- phi z + gamma w update: plain floats (Estimator.step) vs numpy."""
    design = Detector(DetectorParams()).estimator.design
    phi_t = tuple(tuple(float(v) for v in row) for row in design.phi)
    gamma_t = tuple(tuple(float(v) for v in row) for row in design.gamma)
    rows = list(zip(*(c.tolist() for c in cols[:3])))
    z = [0.0] * 5
    plain = np.empty(len(rows))
    for k, (u, y, w) in enumerate(rows):
        t0 = clock()
        z = [p0 * z[0] + p1 * z[1] + p2 * z[2] + p3 * z[3] + p4 * z[4] + g0 * u + g1 * y + g2 * w
             for (p0, p1, p2, p3, p4), (g0, g1, g2) in zip(phi_t, gamma_t)]
        plain[k] = clock() - t0
    phi, gamma, zn = design.phi, design.gamma, np.zeros(5)
    vec = np.empty(len(rows))
    for k, (u, y, w) in enumerate(rows):
        t0 = clock()
        zn = phi @ zn + gamma @ np.array((u, y, w))
        vec[k] = clock() - t0
    return float(np.median(plain)) * 1e6, float(np.median(vec)) * 1e6


def time_batch(cols, stamps, fast: bool, repeats: int) -> tuple[float, dict]:
    best, out = np.inf, None
    for _ in range(repeats):
        det = Detector(DetectorParams())
        t0 = clock()
        out = det.run(*cols, stamps_ns=stamps, fast=fast)
        best = min(best, clock() - t0)
        if not fast:
            break
    return len(cols[0]) / best, out


def max_deviation(exact: dict, fast: dict) -> float:
    """Largest |fast - exact| over the largest |exact|, over all continuous outputs."""
    worst = 0.0
    for name in BATCH_FIELDS:
        x, y = exact[name].astype(float), fast[name].astype(float)
        ok = np.isfinite(x)
        if ok.any():
            worst = max(worst, float(np.max(np.abs(x[ok] - y[ok])) / max(np.max(np.abs(x[ok])), 1e-300)))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n_stream", nargs="?", type=int, default=100_000)
    ap.add_argument("--batch", type=int, default=3_600_000, help="samples of the batch benchmark")
    ap.add_argument("--no-record", action="store_true", help="print only, leave results.json alone")
    a = ap.parse_args()
    load = os.getloadavg()[0]
    cols, stamps = inputs(max(a.n_stream, a.batch))
    steps = time_steps([c[:a.n_stream] for c in cols])
    p50, p99 = np.percentile(steps, [50, 99])
    plain, vec = time_observer_updates([c[:a.n_stream] for c in cols])
    fast_rate, fast_out = time_batch([c[:a.batch] for c in cols], stamps[:a.batch], True, 3)
    n_exact = max(min(a.batch // 10, 360_000), 1000)
    exact_rate, exact_out = time_batch([c[:n_exact] for c in cols], stamps[:n_exact], False, 1)
    head = {k: v[:n_exact] for k, v in fast_out.items() if k != "jam_index"}
    deviation = max_deviation(exact_out, head)
    same = all(np.array_equal(exact_out[k], head[k]) for k in ("armed", "detect", "confirm", "jam"))
    load = max(load, os.getloadavg()[0])
    print(f"{a.n_stream} streaming samples, {a.batch} batch samples (Table 5.1 case 5 repeated); "
          f"load average {load:.1f} on {os.cpu_count()} cores")
    print(f"streaming step(): p50 {p50:.1f} us, p99 {p99:.1f} us per sample (target <= {STEP_TARGET_US:g} us p50)")
    print(f"observer update alone, p50: plain floats {plain:.2f} us, numpy 5x5 {vec:.2f} us "
          f"(plain floats {vec / plain:.1f}x faster: kept)")
    print(f"batch run(fast=True): {fast_rate:,.0f} samples/s (best of 3; target >= {BATCH_TARGET:,.0f})")
    print(f"batch run() exact:    {exact_rate:,.0f} samples/s on {n_exact} samples "
          f"(fast is {fast_rate / exact_rate:.1f}x); fast vs exact: max deviation {deviation:.1e} of the "
          f"peak (tolerance {FAST_RTOL:g}), decisions {'identical' if same else 'DIFFERENT'}")
    if a.no_record:
        return
    note = f"load avg {load:.1f}"
    record("core_speed", "step() p50", p50, "µs/sample", f"≤ {STEP_TARGET_US:g} µs", "",
           f"{1e3 / p50:.0f}x real time at 1 kHz; {note}", bool(p50 <= STEP_TARGET_US))
    record("core_speed", "step() p99", p99, "µs/sample", "", "", f"{p99 / p50:.1f}x the p50; {note}")
    record("core_speed", "observer update, plain floats (p50)", plain, "µs", "faster of the two (kept)",
           f"numpy 5x5: {vec:.2f} µs", f"{vec / plain:.1f}x faster than numpy; {note}", bool(plain <= vec))
    record("core_speed", "run(fast=True), 1 h at 1 kHz", fast_rate, "samples/s", "≥ 1 M samples/s",
           f"run() exact: {exact_rate:,.0f} samples/s", f"{fast_rate / exact_rate:.1f}x the exact run; {note}",
           bool(fast_rate >= BATCH_TARGET))
    record("core_speed", "run(fast=True) vs run(): max deviation", deviation, "of peak",
           f"≤ {FAST_RTOL:g}, same decisions", "run() exact", "decisions identical" if same else "decisions DIFFER",
           bool(deviation <= FAST_RTOL and same))


if __name__ == "__main__":
    main()
