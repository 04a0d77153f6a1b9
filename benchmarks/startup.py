"""Start-up cost of a fresh `eha-fdd replay --json` process, and what each cut saves.

    python benchmarks/startup.py [--before TREE] [--repeat N] [--no-record]

CPU time (user + system) of fresh processes, best of N (the machine is shared): the interpreter
alone, the imports replay needs (numpy; scipy.signal, which core/batch.py's lfilter and the pole
placement need; python-control, which the observer design imported before), building the rosbags
typestore (now only when a message needs rosbags' decoding), and `eha-fdd replay bags/case9 --json`
(13 s of 1 kHz samples) of this checkout and of ``--before TREE``. In this process: one observer
design made (pole placement + exact ZOH) against one taken from the per-process cache.
"""
import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from results import record

HERE_TREE = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(HERE_TREE))   # this checkout's eha_fdd, not an editable install's
SNIPPETS = {
    "interpreter alone": "pass",
    "import numpy": "import numpy",
    "from scipy.signal import lfilter (core/batch.py)": "from scipy.signal import lfilter",
    "import control (the old observer design)": "import control",
    "rosbags typestore ROS2_JAZZY":
        "from rosbags.typesys import Stores, get_typestore; get_typestore(Stores.ROS2_JAZZY)",
}


def cpu_s(cmd: list[str], tree: Path) -> float:
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)))
    _, status, usage = os.wait4(proc.pid, 0)
    if status:
        raise SystemExit(f"{' '.join(cmd)} ({tree}) failed")
    return usage.ru_utime + usage.ru_stime


def best(cmd: list[str], trees: list[Path], repeat: int) -> list[float]:
    runs = [[cpu_s(cmd, t) for t in trees] for _ in range(repeat)]
    return [min(r[i] for r in runs) for i in range(len(trees))]


def design_s() -> tuple[float, float]:
    """CPU seconds of one observer design made, and of one taken from the cache (mean of 1000)."""
    from eha_fdd.core import observers
    from eha_fdd.core.params import EhaParams, ObserverParams

    made = []
    for k in range(5):   # different parameters each time: never in the cache
        t0 = time.process_time()
        observers.design_observer(EhaParams(mass_kg=9.6 + k * 1e-3), ObserverParams(), 1e-3)
        made.append(time.process_time() - t0)
    t0 = time.process_time()
    for _ in range(1000):
        observers.design_observer(EhaParams(), ObserverParams(), 1e-3)
    return min(made[1:]), (time.process_time() - t0) / 1000


def main(before: Path | None, repeat: int, save: bool) -> None:
    load = os.getloadavg()[0]
    rows = []
    for label, code in SNIPPETS.items():
        (c,) = best([sys.executable, "-c", code], [HERE_TREE], repeat)
        rows.append((label, c, ""))
    trees = [HERE_TREE] + ([before] if before else [])
    replay = best([sys.executable, "-m", "eha_fdd.app.cli", "replay", str(HERE_TREE / "bags" / "case9"), "--json"],
                  trees, repeat)
    ratio = f"before (base commit): {replay[1]:.2f} s, {replay[1] - replay[0]:.2f} s less now" if before else ""
    rows.append(("eha-fdd replay bags/case9 --json (13 s recording)", replay[0], ratio))
    made, kept = design_s()
    print(f"CPU seconds, best of {repeat}; load average {load:.1f} on {os.cpu_count()} cores")
    for label, c, r in rows:
        print(f"  {label:52s} {c:6.3f} s  {r}")
    print(f"  observer design made {made * 1e3:.1f} ms, from the cache {kept * 1e6:.1f} us")
    if not save:
        return
    for label, c, r in rows:
        record("startup", f"fresh process CPU: {label}", c, "s", "", "", (r + "; " if r else "")
               + f"best of {repeat}, load avg {load:.1f}")
    record("startup", "observer design (place + exact ZOH), kept per process", kept * 1e6, "µs", "",
           f"made: {made * 1e3:.2f} ms", f"{made / kept:.0f}x faster from the cache")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, metavar="TREE", help="another checkout to compare (e.g. the base commit)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-record", action="store_true", help="print only, leave results.json alone")
    a = ap.parse_args()
    main(a.before, a.repeat, not a.no_record)
