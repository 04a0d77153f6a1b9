"""Per-sample cost of the core: streaming step() vs batch run(), vs a vectorised linear baseline.

    python benchmarks/core_speed.py [N_SAMPLES]

Prints ratios measured in one run (the machine is shared: absolute figures drift).
"""
import platform
import sys
import time

import numpy as np
from scipy import signal

from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.params import DetectorParams
from eha_fdd.core.pipeline import Detector


def main(n: int) -> None:
    sig = simulate(with_(table_case(5), end_s=17.0 + n / 1000.0))
    cols = [sig[k] for k in ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")]
    det = Detector(DetectorParams())
    step = det.step
    times = np.empty(n)
    clock = time.perf_counter
    for k, (u, y, w, r) in enumerate(zip(*(c.tolist() for c in cols))):
        t0 = clock()
        step(u, y, w, r)
        times[k] = clock() - t0
    t0 = clock()
    Detector(DetectorParams()).run(*cols)
    batch = (clock() - t0) / n
    design = det.estimator.design
    sys_d = (design.phi, design.gamma, design.h[None, :], np.zeros((1, 3)), design.sample_time_s)
    t0 = clock()
    signal.dlsim(sys_d, np.column_stack(cols[:3]))
    linear = (clock() - t0) / n
    p50, p99 = np.percentile(times, [50, 99]) * 1e6
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_implementation()} "
          f"{platform.python_version()}, numpy {np.__version__}; {n} samples of Table 5.1 case 5")
    print(f"streaming step(): p50 {p50:.1f} us, p99 {p99:.1f} us per sample ({1e-3 / (p50 * 1e-6):.0f}x real time at p50)")
    print(f"batch run():      {batch * 1e6:.1f} us per sample = {1 / batch:,.0f} samples/s "
          f"({batch / (p50 * 1e-6):.2f}x the streaming p50)")
    print(f"baseline scipy.signal.dlsim of the observer alone: {linear * 1e6:.2f} us per sample "
          f"({batch / linear:.0f}x faster than run(), not bit-identical, no windows/decision)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100_000)
