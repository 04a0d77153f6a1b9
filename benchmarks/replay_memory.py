"""Peak memory of offline replay: it must not grow with the recording's length (streamed).

    python benchmarks/replay_memory.py [SHORT_MIN LONG_MIN]     (default 1 and 60 minutes)

Replays a short and a long synthetic 1 kHz 4-topic MCAP recording, each in its own process
(``eha-fdd replay --json``), and reads that process's peak RSS (``wait4`` rusage). Baseline in
the same run: the whole-array API (``read_recording``, which holds every sample) on the same
two recordings.
"""
import os
import subprocess
import sys
from pathlib import Path

from results import record
from synthetic_bag import contract_bag

EHA_FDD = Path(sys.executable).with_name("eha-fdd")
GROWTH = 1.1   # target: the long recording's peak within 10 % of the short one's


def peak_rss_mb(cmd: list[str]) -> float:
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    if status:
        raise SystemExit(f"{' '.join(cmd)} failed")
    return usage.ru_maxrss / 1024.0      # Linux: kB


def main(short_min: float, long_min: float) -> None:
    bags = {m: contract_bag(m, "mcap") for m in (short_min, long_min)}
    replay = {m: peak_rss_mb([str(EHA_FDD), "replay", str(b), "--json"]) for m, b in bags.items()}
    whole = {m: peak_rss_mb([sys.executable, "-c", "import sys; from eha_fdd.io.recordings import read_recording; "
                             "read_recording(sys.argv[1])", str(b)]) for m, b in bags.items()}
    growth = replay[long_min] / replay[short_min]
    for m in bags:
        print(f"{m:g}-min recording: eha-fdd replay peak RSS {replay[m]:.0f} MB; "
              f"whole-array read_recording {whole[m]:.0f} MB")
    print(f"replay: {long_min:g}-min / {short_min:g}-min peak = {growth:.3f} "
          f"(whole-array: {whole[long_min] / whole[short_min]:.2f})")
    baseline = (f"whole-array read_recording: {whole[short_min]:.0f} MB ({short_min:g} min), "
                f"{whole[long_min]:.0f} MB ({long_min:g} min)")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    record("replay_memory", f"eha-fdd replay peak RSS, {short_min:g}-min recording", replay[short_min], "MB", "",
           baseline, "")
    record("replay_memory", f"eha-fdd replay peak RSS, {long_min:g}-min recording", replay[long_min], "MB",
           f"≤ {GROWTH:g} × the {short_min:g}-min peak", baseline,
           f"{growth:.3f}x the {short_min:g}-min peak (whole-array: {whole[long_min] / whole[short_min]:.2f}x)",
           growth <= GROWTH)


if __name__ == "__main__":
    main(*(float(a) for a in sys.argv[1:3])) if len(sys.argv) > 2 else main(1.0, 60.0)
