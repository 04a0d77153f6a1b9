"""Live pipeline at 1 kHz: bench -> detector -> evaluator as three processes (``eha-fdd run``).

    python benchmarks/live_pipeline.py [--duration 60] [--compare-duration S] [--no-compare] [--no-record]
    python benchmarks/live_pipeline.py --source recording [--recording bags/case9] [--before TREE]

``--source recording`` (issue 18): the benchmark itself plays a recording's four inputs at 1 kHz from
one process (four JointState publishers, pre-serialized, as a rig driver would), once with reliable
publishers and once with best-effort ones (``qos_profile_sensor_data``), into (1) the floor, two
minimal rclpy relays of the same topology (benchmarks/floor_relays.py), (2) the project's detector
and evaluator and, with ``--before TREE``, (3) those of another checkout (the code before a change),
all in the same run. Per run: samples received (eha_fdd/disturbance stamps), the per-sample hop from
the publication of a sample's last input to eha_fdd/disturbance of that stamp (DDS source timestamp
against the player's clock: the same system clock), the first true eha_fdd/jam after the input at
the offline jam stamp, CPU % of a core per process over the playback. RESULTS.md rows are ratios to
the floor of the same reliability, with the load average.

Measures, over ``--duration`` s of bench time with the parameter-file defaults (the
chosen executor and queue depth): dropped samples, latency from the bench publishing a
sample's last input (eha/position_reference) to the detector publishing eha_fdd/disturbance of
that stamp (the one message per sample the evaluator decides on; the first true eha_fdd/jam for
the jam flag), CPU % of a core and RSS over time per process. Latencies
are the DDS source timestamps of the two publications (one machine, one clock), so the
monitor's own scheduling does not enter them. Then the same for each other executor and
queue depth, ``--compare-duration`` s each (default: the duration, at most 60 s), for the
comparison. The bench scenario is the default free sine with a lock engaged half-way.
Rows go to benchmarks/results.json / RESULTS.md unless --no-record.
"""
from __future__ import annotations

import argparse
import io
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from eha_fdd.ros import run as live
from eha_fdd.core.params import ServiceParams

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results import record  # noqa: E402  (benchmarks/ is not a package)

START_S = 17.0             # the bench's first stamp (scenario time)
STEP_NS = 1_000_000
CLK_TCK = os.sysconf("SC_CLK_TCK")
LATENCY_TARGET_MS = 1.0
CPU_TARGET = 30.0
RSS_GROWTH_LIMIT_MB = 2.0  # 'no growth': less than this between the end of the warm-up and the end


def proc_sample(pid: int) -> tuple[float, float]:
    """(CPU seconds used so far, RSS in MB) of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK        # utime + stime, all threads
    rss_kb = next(int(line.split()[1]) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                  if line.startswith("VmRSS:"))
    return cpu, rss_kb / 1024.0


class Monitor:
    """Subscribes in ``eha-fdd run``'s monitor node; samples /proc of the three node processes."""

    def __init__(self, duration_s: float):
        n = int((duration_s + 120.0) * 1000)
        self.input_src = np.zeros(n, dtype=np.int64)      # source timestamps [ns] by sample index
        self.decision_src = np.zeros(n, dtype=np.int64)
        self.jam_src: int | None = None
        self.procs: dict[str, list[tuple[float, float, float]]] = {}   # name -> [(t, cpu_s, rss_mb)]
        self._next_poll = 0.0

    def _index(self, msg) -> int:
        k = (int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
             - int(START_S * 1e9)) // STEP_NS
        return k if 0 <= k < len(self.input_src) else -1

    def attach(self, node) -> None:
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool

        from eha_fdd import contract
        from eha_fdd.ros.common import LATCHED_QOS, SENSOR_QOS

        def on_input(msg, info):
            k = self._index(msg)
            if k >= 0:
                self.input_src[k] = info["source_timestamp"]

        def on_decision(msg, info):
            k = self._index(msg)
            if k >= 0:
                self.decision_src[k] = info["source_timestamp"]

        def on_jam(msg, info):
            if msg.data and self.jam_src is None:
                self.jam_src = info["source_timestamp"]

        node.create_subscription(JointState, contract.REFERENCE.name, on_input, SENSOR_QOS)
        node.create_subscription(WrenchStamped, contract.DISTURBANCE.name, on_decision, SENSOR_QOS)
        node.create_subscription(Bool, contract.JAM.name, on_jam, LATCHED_QOS)

    def poll(self, procs) -> None:
        now = time.monotonic()
        if now < self._next_poll:
            return
        self._next_poll = now + 1.0
        for p in procs:
            try:
                cpu, rss = proc_sample(p.pid)
            except (OSError, StopIteration):
                continue
            self.procs.setdefault(p.args[2].rsplit(".", 1)[1], []).append((now, cpu, rss))


def measure(duration_s: float, executor: str, depth: int) -> dict:
    mon = Monitor(duration_s)
    bench = {"scenario.jam_s": START_S + duration_s / 2}
    load0 = os.getloadavg()[0]
    result = live.run(None, duration_s, bench, out=io.StringIO(), monitor=mon,
                      node_overrides={"service.executor": executor, "service.qos_depth": depth})
    diag = {name.rsplit(": ", 1)[1] if ": " in name else name: values
            for name, (_, _, values) in result["diagnostics"].items()}
    warm = min(duration_s / 4, max(5.0, duration_s / 10))   # start-up allocations settle first
    stats = {}
    for name, rows in mon.procs.items():
        t, cpu, rss = (np.array(c) for c in zip(*rows))
        keep = t >= t[0] + warm
        if keep.sum() < 2:
            keep = np.ones(len(t), dtype=bool)
        t, cpu, rss = t[keep], cpu[keep], rss[keep]
        span = max(t[-1] - t[0], 1e-9)
        stats[name] = dict(cpu_pct=100.0 * (cpu[-1] - cpu[0]) / span, rss_start=float(rss[0]),
                           rss_end=float(rss[-1]), rss_max=float(rss.max()), growth=float(rss[-1] - rss[0]),
                           slope=float(np.polyfit(t - t[0], rss, 1)[0] * 60.0) if len(t) > 2 else 0.0)
    both = (mon.input_src > 0) & (mon.decision_src > 0)
    # decisions the monitor did not see although later ones came: dropped at the monitor (its
    # queue overflows when it is starved of CPU) or skipped by the nodes, which count theirs
    last = int(np.flatnonzero(mon.decision_src)[-1]) if mon.decision_src.any() else 0
    unseen = int(((mon.input_src[:last] > 0) & (mon.decision_src[:last] == 0)).sum())
    lat = (mon.decision_src[both] - mon.input_src[both]) / 1e6
    p50, p99, mx = (np.percentile(lat, [50, 99]).tolist() + [float(lat.max())]) if lat.size else (np.nan,) * 3
    jam_stamp = result["jam_stamp_s"]
    jam_latency = None
    if jam_stamp is not None and mon.jam_src is not None:
        k = int(round((jam_stamp - START_S) * 1000))
        if 0 <= k < len(mon.input_src) and mon.input_src[k]:
            jam_latency = (mon.jam_src - int(mon.input_src[k])) / 1e6
    node_drops = sum(int(diag.get(task, {}).get(key, 0) or 0)
                     for task, key in (("inputs", "dropped"), ("jam", "dropped"), ("jam", "missing")))
    return dict(executor=executor, depth=depth, duration_s=duration_s, samples=int(both.sum()),
                node_drops=node_drops, unseen=unseen, p50=p50, p99=p99, max=mx, jam_latency=jam_latency,
                procs=stats, bench_timer_p99=diag.get("timer", {}).get("period p99 [ms]", "?"),
                load=max(load0, os.getloadavg()[0]))


def describe(r: dict) -> str:
    cpu = ", ".join(f"{n} {s['cpu_pct']:.0f}%" for n, s in sorted(r["procs"].items()))
    rss = ", ".join(f"{n} {s['rss_start']:.0f}->{s['rss_end']:.0f} MB" for n, s in sorted(r["procs"].items()))
    jam = "no jam raised" if r["jam_latency"] is None else f"jam flag {r['jam_latency']:.2f} ms"
    return (f"{r['executor']:6s} depth {r['depth']:4d}, {r['duration_s']:.0f} s: {r['samples']} decisions, "
            f"dropped {r['node_drops']} (nodes), {r['unseen']} decisions unseen by the monitor; "
            f"latency p50 {r['p50']:.3f} ms, p99 {r['p99']:.3f} ms, max {r['max']:.1f} ms, {jam}; "
            f"CPU of a core: {cpu}; RSS {rss}; "
            f"bench timer p99 {r['bench_timer_p99']} ms; load avg {r['load']:.1f}")


HERE = Path(__file__).resolve().parent
TREE = HERE.parent


def _serialized_inputs(samples) -> list[list[bytes]]:
    """Per sample, the four input messages as a rig driver publishes them (one joint named after
    the topic, only the contract's field filled), serialized once before the playback.
    """
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from eha_fdd import contract

    cols = (samples.torque_n_m, samples.position_m, samples.speed_rad_per_s, samples.reference_m)
    out = []
    for k, stamp in enumerate(samples.stamp_ns.tolist()):
        row = []
        for topic, col in zip(contract.INPUTS, cols):
            m = JointState()
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            m.header.frame_id = "eha"
            m.name = [topic.name.rsplit("/", 1)[1]]
            setattr(m, topic.field, [float(col[k])])
            row.append(serialize_message(m))
        out.append(row)
    return out


def _commands(system: str, reliable: bool, jam_stamp_ns: int, tree: Path) -> list[tuple[str, list[str], Path]]:
    py = sys.executable
    if system == "floor":
        relay = str(HERE / "floor_relays.py")
        # in the order of the project's nodes below (receiver first): the flag relay stands for the
        # evaluator, the pairing relay for the detector
        return [("floor evaluator", [py, relay, "flag", "--jam-stamp-ns", str(jam_stamp_ns)], TREE),
                ("floor detector", [py, relay, "pair"] + ([] if reliable else ["--best-effort"]), TREE)]
    return [(f"{system} {n}", [py, "-m", f"eha_fdd.ros.{n}", "--ros-args"], tree) for n in ("evaluator", "detector")]


def measure_playback(system: str, reliable: bool, inputs: list[list[bytes]], stamps_ns: np.ndarray,
                     jam_stamp_ns: int | None, tree: Path) -> dict:
    """One playback of ``inputs`` into ``system`` (floor, after, before); see the module."""
    import subprocess

    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from eha_fdd import contract
    from eha_fdd.io.cdr import MessageDecoder
    from eha_fdd.ros.common import LATCHED_QOS, SENSOR_QOS

    env = dict(os.environ, PYTHONPATH=str(tree))
    procs = [(name, subprocess.Popen(cmd, cwd=cwd, env=env)) for name, cmd, cwd in
             _commands(system, reliable, -1 if jam_stamp_ns is None else jam_stamp_ns, tree)]
    rclpy.init()
    node = rclpy.create_node("live_pipeline_player")
    qos = SENSOR_QOS if reliable else qos_profile_sensor_data
    pubs = [node.create_publisher(JointState, t.name, qos) for t in contract.INPUTS]
    dist = node.create_subscription(WrenchStamped, contract.DISTURBANCE.name, lambda m: None, SENSOR_QOS, raw=True)
    jam = node.create_subscription(Bool, contract.JAM.name, lambda m: None, LATCHED_QOS)
    stamp_of = MessageDecoder(contract.WRENCH_STAMPED, (), lambda raw: deserialize_message(raw, WrenchStamped))
    n = len(inputs)
    index = {s: k for k, s in enumerate(stamps_ns.tolist())}
    sent = np.zeros(n, dtype=np.int64)        # system time [ns] after the sample's last input was published
    hop = np.zeros(n, dtype=np.int64)         # source timestamp [ns] of eha_fdd/disturbance of that stamp
    jam_src = None

    def take() -> None:
        nonlocal jam_src
        while (got := dist.handle.take_message(WrenchStamped, True)) is not None:
            k = index.get(stamp_of(got[0])[0])
            if k is not None and not hop[k]:
                hop[k] = got[1]["source_timestamp"]
        while (got := jam.handle.take_message(Bool, False)) is not None:
            if got[0].data and jam_src is None:
                jam_src = got[1]["source_timestamp"]

    try:
        end = time.monotonic() + 30.0
        # subscribed (in the graph: an incompatible QoS never matches, and that is what is measured)
        while not (all(node.count_subscribers(t.name) for t in contract.INPUTS)
                   and node.count_publishers(contract.JAM.name) and node.count_publishers(contract.DISTURBANCE.name)):
            if time.monotonic() > end or any(p.poll() is not None for _, p in procs):
                raise RuntimeError(f"{system}: nodes not up within 30 s")
            time.sleep(0.05)
        time.sleep(1.0)
        take()
        cpu0 = {name: proc_sample(p.pid)[0] for name, p in procs}
        load0 = os.getloadavg()[0]
        t0 = time.monotonic_ns() + STEP_NS
        for k, row in enumerate(inputs):
            wait = (t0 + k * STEP_NS - time.monotonic_ns()) / 1e9
            if wait > 0:
                time.sleep(wait)
            for pub, raw in zip(pubs, row):
                pub.publish(raw)
            sent[k] = time.time_ns()
            take()
        wall = (time.monotonic_ns() - t0) / 1e9
        cpu = {name: 100.0 * (proc_sample(p.pid)[0] - cpu0[name]) / wall for name, p in procs}
        drain_end = time.monotonic() + 2.0
        while time.monotonic() < drain_end:
            take()
            time.sleep(0.01)
    finally:
        live.stop_processes([p for _, p in procs], signal.SIGINT, 10.0)
        node.destroy_node()
        rclpy.shutdown()
    got = hop > 0
    lat = (hop[got] - sent[got]) / 1e6
    jam_ms = None
    if jam_stamp_ns is not None and jam_src is not None:
        jam_ms = (jam_src - int(sent[index[jam_stamp_ns]])) / 1e6
    pct = np.percentile(lat, [50, 99]).tolist() if lat.size else [np.nan, np.nan]
    return dict(system=system, reliable=reliable, samples=n, received=int(got.sum()), p50=pct[0], p99=pct[1],
                max=float(lat.max()) if lat.size else np.nan, jam_ms=jam_ms, cpu=cpu,
                load=max(load0, os.getloadavg()[0]), late_ms=float(np.max(np.diff(sent)) / 1e6))


def describe_playback(r: dict) -> str:
    cpu = ", ".join(f"{n} {c:.0f}%" for n, c in r["cpu"].items())
    jam = "no jam flag" if r["jam_ms"] is None else f"jam flag {r['jam_ms']:.1f} ms"
    return (f"{r['system']:6s} {'reliable' if r['reliable'] else 'best effort':11s}: received {r['received']} of "
            f"{r['samples']}; hop p50 {r['p50']:.2f} ms, p99 {r['p99']:.2f} ms, max {r['max']:.1f} ms; {jam}; "
            f"CPU {cpu}; player's longest step {r['late_ms']:.1f} ms; load avg {r['load']:.1f}")


def playback_main(a) -> None:
    from eha_fdd.io.recordings import read_recording
    from eha_fdd.io.replay import replay_verdict
    from eha_fdd.io.param_file import load

    samples = read_recording(a.recording)
    verdict = replay_verdict(a.recording, load(None)[0])
    jam_stamp_ns = None
    if verdict["jam"]:
        jam_stamp_ns = int(samples.stamp_ns[np.argmin(np.abs(samples.stamp_ns - verdict["jam_stamp"] * 1e9))])
    inputs = _serialized_inputs(samples)
    systems = [("floor", TREE), ("after", TREE)] + ([("before", Path(a.before))] if a.before else [])
    runs = []
    for reliable in (True, False):
        for system, tree in systems:
            runs.append(measure_playback(system, reliable, inputs, samples.stamp_ns, jam_stamp_ns, tree))
            print(describe_playback(runs[-1]), flush=True)
    if a.no_record:
        return
    for r in runs:
        if r["system"] == "floor":
            continue
        floor = next(f for f in runs if f["system"] == "floor" and f["reliable"] == r["reliable"])
        kind = "reliable" if r["reliable"] else "best-effort"
        note = (f"{Path(a.recording).name} played at 1 kHz by the benchmark, {kind} publishers; "
                f"floor (two minimal rclpy relays, same run): hop p99 {floor['p99']:.2f} ms, jam flag "
                f"{floor['jam_ms'] if floor['jam_ms'] is None else round(floor['jam_ms'], 2)} ms, CPU "
                f"{', '.join(f'{n.split()[1]} {c:.0f}%' for n, c in floor['cpu'].items())}; load avg {r['load']:.1f}")
        name = f"{r['system']}, {kind} publishers"
        record("live_pipeline", f"{name}: samples received", r["received"], "samples", f"all {r['samples']}", "",
               note, r["received"] == r["samples"])
        record("live_pipeline", f"{name}: hop p99 / floor's", r["p99"] / floor["p99"], "x", "<= 2x",
               f"{r['p99']:.2f} ms (p50 {r['p50']:.2f} ms)", note, bool(r["p99"] <= 2 * floor["p99"]))
        if r["jam_ms"] is not None and floor["jam_ms"] is not None:
            record("live_pipeline", f"{name}: jam flag - floor's", r["jam_ms"] - floor["jam_ms"], "ms",
                   "<= 5 ms", f"{r['jam_ms']:.2f} ms after its sample", note, bool(r["jam_ms"] - floor["jam_ms"] <= 5))
        complete = r["received"] == r["samples"]   # a node that hears nothing costs nothing
        for role, limit in (("evaluator", 1.5), ("detector", 1.25)):
            c, fc = r["cpu"][f"{r['system']} {role}"], floor["cpu"][f"floor {role}"]
            record("live_pipeline", f"{name}: CPU {role} / floor's", c / fc, "x", f"<= {limit}x",
                   f"{c:.0f}% of a core", note, bool(complete and c / fc <= limit))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=("bench", "recording"), default="bench",
                    help="bench: the simulated rig as a process (default); recording: played by the benchmark")
    ap.add_argument("--recording", default=str(TREE / "bags" / "case9"), help="with --source recording")
    ap.add_argument("--before", default=None, help="with --source recording: a checkout measured beside")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of the main run (default 60)")
    ap.add_argument("--compare-duration", type=float, default=None,
                    help="seconds of each comparison run (default: the duration, at most 60)")
    ap.add_argument("--no-compare", action="store_true", help="only the main run")
    ap.add_argument("--no-record", action="store_true", help="print only, leave results.json alone")
    a = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if a.source == "recording":
        playback_main(a)
        return
    chosen = ServiceParams()
    main_run = measure(a.duration, chosen.executor, chosen.qos_depth)
    print("main:   " + describe(main_run), flush=True)
    others = []
    if not a.no_compare:
        d = a.compare_duration or min(a.duration, 60.0)
        variants = [(e, chosen.qos_depth) for e in ("single", "multi", "events")] + \
                   [(chosen.executor, q) for q in (10, 100, 1000)]
        variants = sorted(set(variants) - {(chosen.executor, chosen.qos_depth)}, key=variants.index)
        for executor, depth in variants:
            others.append(measure(d, executor, depth))
            print("variant " + describe(others[-1]), flush=True)
    if a.no_record:
        return
    r = main_run
    note = (f"{r['samples']} samples in {r['duration_s']:.0f} s ({r['executor']}, depth {r['depth']}); "
            f"load avg {r['load']:.1f}")
    record("live_pipeline", "dropped samples", r["node_drops"], "samples", "0", "",
           f"{r['unseen']} decisions unseen by the monitor; {note}", r["node_drops"] == 0)
    record("live_pipeline", "latency p50", r["p50"], "ms", "", "", note)
    record("live_pipeline", "latency p99", r["p99"], "ms", f"< {LATENCY_TARGET_MS:g} ms", "",
           f"{r['p99'] / LATENCY_TARGET_MS:.2f}x the target; {note}", bool(r["p99"] < LATENCY_TARGET_MS))
    record("live_pipeline", "latency max", r["max"], "ms", "", "", note)
    if r["jam_latency"] is not None:
        record("live_pipeline", "jam flag latency", r["jam_latency"], "ms", "", "", note)
    for name, s in sorted(r["procs"].items()):
        service = name != "bench"     # the bench is the test rig, not part of the service
        record("live_pipeline", f"CPU {name}", s["cpu_pct"], "% of a core",
               f"< {CPU_TARGET:g} %" if service else "(rig simulator)", "", note,
               bool(s["cpu_pct"] < CPU_TARGET) if service else None)
        record("live_pipeline", f"RSS growth {name}", s["growth"], "MB",
               f"< {RSS_GROWTH_LIMIT_MB:g} MB (no growth)", f"{s['rss_start']:.0f} MB after warm-up",
               f"max {s['rss_max']:.0f} MB, trend {s['slope']:+.2f} MB/min; {note}",
               bool(s["growth"] < RSS_GROWTH_LIMIT_MB))
    for o in others:
        cpu = ", ".join(f"{n} {s['cpu_pct']:.0f}%" for n, s in sorted(o["procs"].items()))
        record("live_pipeline", f"variant {o['executor']}, depth {o['depth']}: latency p99", o["p99"], "ms",
               "compare", f"chosen ({r['executor']}, depth {r['depth']}): {r['p99']:.3f} ms",
               f"p50 {o['p50']:.3f} ms, dropped {o['node_drops']}, CPU {cpu}; "
               f"{o['duration_s']:.0f} s, load avg {o['load']:.1f}")


if __name__ == "__main__":
    main()
