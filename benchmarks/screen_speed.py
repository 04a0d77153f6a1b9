"""Fleet screening throughput: `eha-fdd screen` with one process against the engines' workers.

    python benchmarks/screen_speed.py [RECORDINGS] [MINUTES] [--workers N] [--before TREE] [--repeat N] [--no-record]

A fleet of RECORDINGS (default 16) recordings of MINUTES (default 10: start-up is then a few per
cent of the work, as in a real fleet, not most of it) each, as a rig's recorder writes them
(``synthetic_bag.field_bag``, MCAP and SQLite3, with and without zstd, in turn; each its own
directory of hard links to the files). Screened by fresh `eha-fdd screen` processes of this
checkout: ``--workers 1`` (in this one process), ``--engine local --workers N`` and ``--engine
dask --workers N`` (a LocalCluster), each into a new file, the three in turn ``--repeat`` times
(the best wall time of each counts: the machine is shared). Throughput is recordings per wall
second of the whole command (start-up included); the lines must be the same for all three. CPU
is the command's and the children it waits for: the local engine's workers are the forkserver's
children, not counted there. ``--before TREE`` also screens with the dask engine of another
checkout (the code before a change), in the same turns. The dask engine's figure is also kept
against the local engine's: within 10 % of it (issue 16).
"""
import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from results import record
from synthetic_bag import ROOT, field_bag

HERE_TREE = Path(__file__).resolve().parent.parent
TARGET = 1.8
DASK_TARGET = 0.9   # dask's throughput against the local engine's, the same workers
KINDS = [("mcap", False), ("mcap", True), ("sqlite3", False), ("sqlite3", True)]


def fleet(recordings: int, minutes: float) -> Path:
    root = ROOT / f"fleet-{recordings}x{minutes:g}min"
    for k in range(recordings):
        rec = root / f"rig-{k % 4}" / f"run-{k:03d}"
        if not (rec / "metadata.yaml").is_file():
            rec.mkdir(parents=True, exist_ok=True)
            src = field_bag(minutes, *KINDS[k % len(KINDS)])
            for f in src.iterdir():
                if f.name != "complete":
                    os.link(f, rec / f.name)
    return root


def screened(tree: Path, root: Path, out: Path, *engine: str) -> tuple[float, float, list[dict]]:
    """Wall and CPU seconds (the command and its worker processes) of one screening by ``tree``'s
    code, and its lines.
    """
    out.unlink(missing_ok=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "eha_fdd.app.cli", "screen", str(root), "--out", str(out),
                             *engine], cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)),
                            stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status:
        raise SystemExit(f"eha-fdd screen {' '.join(engine)} failed")
    lines = sorted((json.loads(x) for x in out.read_text().splitlines()), key=lambda x: x["bag"])
    return wall, usage.ru_utime + usage.ru_stime, lines


def main(recordings: int, minutes: float, workers: int, before: Path | None, repeat: int, save: bool) -> None:
    root = fleet(recordings, minutes)
    local, dask = f"local, {workers} workers", f"dask LocalCluster, {workers} workers"
    dask_args = ["--engine", "dask", "--workers", str(workers)]
    runs = {"one process": (HERE_TREE, ["--workers", "1"]), local: (HERE_TREE, ["--workers", str(workers)]),
            dask: (HERE_TREE, dask_args)}
    if before:
        runs[f"{dask}, {before}"] = (before, dask_args)
    tries = [{name: screened(tree, root, ROOT / f"screen-{k}.jsonl", *args)
              for k, (name, (tree, args)) in enumerate(runs.items())} for _ in range(repeat)]
    results = {name: min((t[name] for t in tries), key=lambda r: r[0]) for name in runs}
    load = os.getloadavg()[0]
    one_wall, _, one_lines = results["one process"]
    assert len(one_lines) == recordings and all("error" not in x for x in one_lines), one_lines
    hours = recordings * minutes / 60
    print(f"{recordings} recordings x {minutes:g} min ({hours:.2f} h) under {root}; load average {load:.1f} on "
          f"{os.cpu_count()} cores")
    for name, (wall, cpu, lines) in results.items():
        assert lines == one_lines, f"{name}: lines differ from one process's"
        speedup = one_wall / wall
        print(f"  {name:{max(map(len, results))}s} {wall:6.1f} s wall ({cpu:6.1f} s CPU, command and workers): "
              f"{recordings / wall:.2f} recordings/s, {hours * 3600 / wall:.0f}x real time, {speedup:.2f}x one process")
        if save and name in (local, dask):
            record("screen_speed",
                   f"eha-fdd screen throughput, {name}, {recordings} x {minutes:g}-min field recordings",
                   recordings / wall, "recordings/s", f"≥ {TARGET}x one process",
                   f"one process: {recordings / one_wall:.2f} recordings/s", f"{speedup:.2f}x one process; "
                   f"lines identical; best of {repeat}; load avg {load:.1f}", speedup >= TARGET)
    ratio = results[local][0] / results[dask][0]
    was = f"; before ({before}): {results[local][0] / results[f'{dask}, {before}'][0]:.2f}x local" if before else ""
    print(f"  dask against local: {ratio:.2f}x the throughput{was}")
    if save:
        record("screen_speed", f"eha-fdd screen, dask LocalCluster against local, {workers} workers, "
               f"{recordings} x {minutes:g}-min field recordings", ratio, "x local",
               f"≥ {DASK_TARGET}x local", f"local: {recordings / results[local][0]:.2f} recordings/s",
               f"dask {results[dask][0]:.1f} s, local {results[local][0]:.1f} s wall{was}; best of {repeat}; "
               f"load avg {load:.1f}", ratio >= DASK_TARGET)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="?", type=int, default=16)
    ap.add_argument("minutes", nargs="?", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--before", type=Path, metavar="TREE", help="another checkout whose dask engine runs beside")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each configuration; the best counts")
    ap.add_argument("--no-record", action="store_true", help="print only, leave results.json alone")
    a = ap.parse_args()
    main(a.recordings, a.minutes, a.workers, a.before, a.repeat, not a.no_record)
