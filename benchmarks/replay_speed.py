"""Offline replay speed as a multiple of real time, beside plain rosbags decoding of the same bag.

    python benchmarks/replay_speed.py [MINUTES] [--before TREE] [--repeat N] [--no-record]

MINUTES (default 10) of 1 kHz recordings: the project's own (``synthetic_bag.contract_bag``, MCAP
and SQLite3) and recordings as a rig's recorder writes them (``synthetic_bag.field_bag``: per-topic
latency, seven publishers interleaved, rosbag2's chunk size; MCAP and SQLite3, each with and
without zstd). Measured in one run per recording: the baseline (rosbags ``deserialize_cdr`` of
every message of the four input topics, nothing else), ``eha-fdd replay --json`` end to end (a
fresh ``python -m eha_fdd.app.cli`` process running this checkout: start-up, reading, pairing,
detection; best of N), and, in this process, where its time goes: reading (decode + pairing,
``stream_recording``) and ``Detector.run`` over the batches. The end-to-end replay reads the
observer design from its disk cache (``observers.cache_dir``, filled by the first run); it is
also run once more with an empty cache (design computed, scipy imported). ``--before TREE`` also
runs the end-to-end replay of another checkout (e.g. a worktree of the base commit), alternating with this
one so both see the same load. CPU time of the process is the figure; wall time is printed (the
machine is shared: it mostly measures the neighbours). Every measured checkout's package is
byte-compiled first, as an install leaves it: with PYTHONDONTWRITEBYTECODE set (this machine's
environment) each fresh process would otherwise compile every module it imports again (~0.1 s).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rosbags.rosbag2 import Reader

from results import record
from synthetic_bag import contract_bag, field_bag

from eha_fdd.core.params import DetectorParams
from eha_fdd.core.pipeline import Detector
from eha_fdd.io.recordings import REQUIRED, _typestore, stream_recording

TARGET_X = 200
HERE_TREE = Path(__file__).resolve().parent.parent


def clocks() -> tuple[float, float]:
    return time.process_time(), time.perf_counter()


def since(t0: tuple[float, float]) -> tuple[float, float]:
    """(CPU, wall) seconds since ``t0``."""
    t1 = clocks()
    return t1[0] - t0[0], t1[1] - t0[1]


def baseline_s(bag: Path) -> tuple[float, float]:
    store = _typestore()
    t0 = clocks()
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic in REQUIRED]
        for c, _, raw in reader.messages(connections=conns):
            store.deserialize_cdr(raw, c.msgtype)
    return since(t0)


def split_s(bag: Path) -> tuple[tuple[float, float], tuple[float, float], int]:
    """(CPU, wall) seconds of reading and of detection in one streamed replay, and the samples."""
    detector = Detector(DetectorParams())
    read, detect = [0.0, 0.0], [0.0, 0.0]
    n = 0
    t0 = clocks()
    for s in stream_recording(bag):
        reading, t1 = since(t0), clocks()
        detector.run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m, s.stamp_ns, fast=True)  # as replay
        for acc, d in ((read, reading), (detect, since(t1))):
            acc[0] += d[0]
            acc[1] += d[1]
        n += len(s.stamp_ns)
        t0 = clocks()
    last = since(t0)
    return (read[0] + last[0], read[1] + last[1]), tuple(detect), n


def end_to_end_s(bag: Path, tree: Path, **env: str) -> tuple[float, float, dict]:
    """Wall and CPU seconds of ``eha-fdd replay BAG --json`` in its own process running the code
    of ``tree`` (``env``: more environment variables), and its verdict.
    """
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "eha_fdd.app.cli", "replay", str(bag), "--json"],
                            stdout=subprocess.PIPE, cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree), **env))
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status:
        raise SystemExit(f"eha-fdd replay {bag} ({tree}) failed")
    return wall, usage.ru_utime + usage.ru_stime, json.loads(out)


def cold_end_to_end_s(bag: Path) -> tuple[float, float, dict]:
    """``end_to_end_s`` of this checkout with an empty design cache: the observer design computed
    (scipy imported), not read from disk.
    """
    with tempfile.TemporaryDirectory() as empty:
        return end_to_end_s(bag, HERE_TREE, EHA_FDD_CACHE_DIR=empty)


def best_end_to_end(bag: Path, trees: list[Path], repeat: int) -> list[tuple[float, float, dict]]:
    """Per tree, the run of least CPU time among ``repeat``, the trees alternating."""
    runs = [[end_to_end_s(bag, tree) for tree in trees] for _ in range(repeat)]
    return [min((r[i] for r in runs), key=lambda r: r[1]) for i in range(len(trees))]


def recordings(minutes: float) -> dict[str, Path]:
    bags = {f"project {st}": contract_bag(minutes, st) for st in ("mcap", "sqlite3")}
    for st in ("mcap", "sqlite3"):
        for compressed in (False, True):
            bags[f"field {st}{' zstd' if compressed else ''}"] = field_bag(minutes, st, compressed)
    return bags


def main(minutes: float, before: Path | None, repeat: int, save: bool, only: list[str] | None = None) -> None:
    span = minutes * 60.0
    trees = [HERE_TREE] + ([before] if before else [])
    for tree in trees:
        subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree / "eha_fdd")], check=True)
    for name, bag in recordings(minutes).items():
        if only and name not in only:
            continue
        base = baseline_s(bag)
        read, detect, n = split_s(bag)
        ends = best_end_to_end(bag, trees, repeat)
        wall, cpu, verdict = ends[0]
        cold = min((cold_end_to_end_s(bag) for _ in range(repeat)), key=lambda r: r[1])
        assert verdict["samples"] == n, (verdict, n)
        load = os.getloadavg()[0]
        print(f"{name}: {bag} ({span:g} s at 1 kHz, {n} samples); CPU s (wall s) = x real time on CPU (wall); "
              f"load average {load:.1f} on {os.cpu_count()} cores")
        rows = [("baseline rosbags deserialize_cdr", base), ("reading (decode + pairing)", read),
                ("Detector.run over the batches", detect), ("eha-fdd replay --json end to end", (cpu, wall)),
                ("  the same, no design cache", (cold[1], cold[0]))]
        assert cold[2] == verdict, (cold[2], verdict)
        if before:
            rows.append((f"  the same, {before}", (ends[1][1], ends[1][0])))
            assert ends[1][2] == verdict, (ends[1][2], verdict)
        for label, (c, w) in rows:
            print(f"  {label:34s} {c:6.2f} s ({w:6.2f} s) = {span / c:4.0f}x ({span / w:4.0f}x); "
                  f"{base[0] / c:.1f}x the baseline's speed on CPU")
        if not save:
            continue
        tag = f"{minutes:g}-min {name}"
        baseline = f"rosbags deserialize_cdr alone: {span / base[0]:.0f}x CPU (load avg {load:.1f})"
        ratio = f"{base[0] / cpu:.1f}x the baseline"
        if before:
            ratio += f"; before (base commit): {span / ends[1][1]:.0f}x, now {ends[1][1] / cpu:.2f}x faster"
        record("replay_speed", f"eha-fdd replay end to end, CPU time, {tag}", span / cpu, "x real time",
               f"≥ {TARGET_X}x", baseline, ratio + f"; best of {repeat}", span / cpu >= TARGET_X)
        record("replay_speed", f"eha-fdd replay end to end, no design cache (scipy imported), CPU time, {tag}",
               span / cold[1], "x real time", "", baseline, f"best of {repeat}")
        record("replay_speed", f"reading (decode + pairing), CPU time, {tag}", span / read[0], "x real time",
               "", baseline, f"{base[0] / read[0]:.1f}x the baseline")
        record("replay_speed", f"Detector.run share of replay, CPU time, {tag}", span / detect[0], "x real time",
               "", baseline, f"{base[0] / detect[0]:.1f}x the baseline")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("minutes", nargs="?", type=float, default=10.0)
    ap.add_argument("--before", type=Path, metavar="TREE", help="another checkout to compare end to end")
    ap.add_argument("--repeat", type=int, default=3, help="end-to-end runs per checkout; the best counts")
    ap.add_argument("--no-record", action="store_true", help="print only, leave results.json alone")
    ap.add_argument("--only", action="append", metavar="NAME",
                    help="just this recording (e.g. 'field sqlite3'; repeatable): each costs a minute of baseline")
    a = ap.parse_args()
    main(a.minutes, a.before, a.repeat, not a.no_record, a.only)
