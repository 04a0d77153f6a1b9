"""Offline replay speed as a multiple of real time, beside plain rosbags decoding of the same bag.

    python benchmarks/replay_speed.py [MINUTES]     (default 10: a 10-minute 1 kHz 4-topic recording)

For MCAP and SQLite3 storage, measured in one run: the baseline (rosbags ``deserialize_cdr`` of
every message of the four input topics, nothing else), ``eha-fdd replay --json`` end to end (a
fresh process: start-up, reading, pairing, detection), and, in this process, where its time
goes: reading (decode + pairing, ``stream_recording``) and ``Detector.run`` over the batches.
Each as CPU time of its process and as wall time: the machine is shared (2 cores, often a load
of 10), so wall time mostly measures the neighbours; the CPU figures are the comparable ones.
"""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from rosbags.rosbag2 import Reader

from results import record
from synthetic_bag import contract_bag

from eha_fdd.core.params import DetectorParams
from eha_fdd.core.pipeline import Detector
from eha_fdd.io.recordings import REQUIRED, _typestore, stream_recording

TARGET_X = 200
EHA_FDD = Path(sys.executable).with_name("eha-fdd")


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


def end_to_end_s(bag: Path) -> tuple[float, float, dict]:
    """Wall and CPU seconds of ``eha-fdd replay BAG --json`` in its own process, and its verdict."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([str(EHA_FDD), "replay", str(bag), "--json"], stdout=subprocess.PIPE)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status:
        raise SystemExit(f"eha-fdd replay {bag} failed")
    return wall, usage.ru_utime + usage.ru_stime, json.loads(out)


def main(minutes: float) -> None:
    span = minutes * 60.0
    for storage in ("mcap", "sqlite3"):
        bag = contract_bag(minutes, storage)
        base = baseline_s(bag)
        read, detect, n = split_s(bag)
        wall, cpu, verdict = end_to_end_s(bag)
        assert verdict["samples"] == n == int(span * 1000), (verdict, n)
        print(f"{storage}: {bag} ({span:g} s at 1 kHz, {n} samples); CPU s (wall s) = x real time on CPU (wall)")
        for name, (c, w) in (("baseline rosbags deserialize_cdr", base), ("reading (decode + pairing)", read),
                             ("Detector.run over the batches", detect),
                             ("eha-fdd replay --json end to end", (cpu, wall))):
            print(f"  {name:34s} {c:6.2f} s ({w:6.2f} s) = {span / c:4.0f}x ({span / w:4.0f}x); "
                  f"{base[0] / c:.1f}x the baseline's speed on CPU")
        tag = f"{minutes:g}-min {storage}"
        load = os.getloadavg()[0]
        print(f"  load average {load:.1f} on {os.cpu_count()} cores")
        baseline = (f"rosbags deserialize_cdr alone: {span / base[0]:.0f}x CPU, {span / base[1]:.0f}x wall "
                    f"(load avg {load:.0f})")
        record("replay_speed", f"eha-fdd replay end to end, CPU time, {tag}", span / cpu, "x real time",
               f"≥ {TARGET_X}x", baseline, f"{base[0] / cpu:.1f}x the baseline", span / cpu >= TARGET_X)
        record("replay_speed", f"eha-fdd replay end to end, wall time, {tag}", span / wall, "x real time",
               f"≥ {TARGET_X}x", baseline, f"{base[1] / wall:.1f}x the baseline", span / wall >= TARGET_X)
        record("replay_speed", f"reading (decode + pairing), CPU time, {tag}", span / read[0], "x real time",
               "", baseline, f"{base[0] / read[0]:.1f}x the baseline")
        record("replay_speed", f"Detector.run share of replay, CPU time, {tag}", span / detect[0], "x real time",
               "", baseline, f"{base[0] / detect[0]:.1f}x the baseline")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
