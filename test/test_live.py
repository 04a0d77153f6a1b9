"""End to end over DDS on localhost: bench, detector and evaluator as separate processes."""
import os

import pytest

pytest.importorskip("rclpy")

from conftest import dds_domain  # noqa: E402

from eha_fdd import contract  # noqa: E402
from eha_fdd.ros import run as live  # noqa: E402

DOMAIN = dds_domain(60)  # unique per test module: tests of other modules may run DDS at the same time


@pytest.fixture(autouse=True)
def _isolated_dds(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(DOMAIN))


def _free(load_n: float) -> dict:
    # 20 s at full load: the load is in from stamp 19.5 s; wait (up to 90 s) for stamp 39.5 s
    return live.run(None, 90.0, until_stamp_s=39.5,
                    bench_overrides={"scenario.reference": "sine", "scenario.amplitude_m": 0.5e-3,
                                     "scenario.frequency_hz": 1.0, "scenario.load_n": load_n})


def _stamps_ms(bag, topics: list) -> dict:
    """Each topic's header stamps in the recording, in whole ms."""
    from rosbags.highlevel import AnyReader

    out = {t: set() for t in topics}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages([c for c in reader.connections if c.topic in out]):
            stamp = reader.deserialize(raw, conn.msgtype).header.stamp
            out[conn.topic].add(round(stamp.sec * 1000 + stamp.nanosec / 1e6))
    return out


def _evaluator(result) -> tuple:
    return next(v for k, v in result["diagnostics"].items() if k.endswith("evaluator: jam"))


def test_jam_raised_within_one_second_and_diagnostics_error():
    # lock engaged at stamp 20.5 s, 0.5 s into a 0.5 mm 1 Hz sine at 4 kN
    result = live.run(None, 5.0, {"scenario.reference": "sine", "scenario.amplitude_m": 0.5e-3,
                                  "scenario.frequency_hz": 1.0, "scenario.load_n": 4000.0,
                                  "scenario.position_m": 0.05, "scenario.jam_s": 20.5})
    locks = [t for t, v in result["lock_changes"] if v]
    jams = [t for t, v in result["jam_changes"] if v]
    assert locks and jams, result
    assert 0.0 < jams[0] - locks[0] < 1.0
    level, message, values = _evaluator(result)
    assert level == "ERROR" and values["jam"] == "True"
    assert 20.5 < float(values["jam stamp [s]"]) < 21.5


@pytest.mark.parametrize("load_n", [4000.0, 14000.0])
def test_no_flag_in_twenty_free_seconds(load_n):
    result = _free(load_n)
    assert not result["jam"], result["jam_changes"]
    level, message, values = _evaluator(result)
    assert level in ("OK", "WARN"), (level, message)
    assert float(values["last stamp [s]"]) >= 39.5 and int(values["samples"]) >= 22_000  # all evaluated
    det = next(v for k, v in result["diagnostics"].items() if k.endswith("detector: inputs"))
    # the inputs are best effort (contract.INPUT_QOS): on a loaded machine DDS may lose a message
    # now and then (CI once lost 1 of 23 000), which the detector counts; more than 1 in 1000 is a fault
    assert int(det[2]["dropped"]) <= int(det[2]["samples"]) // 1000, det


@pytest.mark.parametrize("method", [None, "cusum", "scaled", "stall_or_scaled"])
def test_readme_demo_live_agrees_with_offline(method, tmp_path):
    """The default method, cusum (its four demand pushes in the disturbance message's
    'eha/demand_push_scaled' layout, torque.x-z and force.z), scaled (the same layout: force.z) and
    stall_or_scaled (stall's layout with the scaled push in force.z: 'eha/stall_scaled').
    """
    import subprocess
    import sys
    from pathlib import Path

    cli = Path(sys.executable).with_name("eha-fdd")
    args = []
    if method:
        params = tmp_path / "method.yaml"
        params.write_text("".join(f"{node}:\n  ros__parameters:\n    detection:\n      method: {method}\n"
                                  for node in ("detector", "evaluator")))
        args = ["--params-file", str(params)]
    run = subprocess.run([str(cli), "demo", *args], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ))
    assert run.returncode == 0, run.stderr
    assert "Traceback" not in run.stderr      # the nodes stop cleanly on SIGINT
    jammed = next(ln for ln in run.stdout.splitlines() if ln.strip().startswith("jammed"))
    free = next(ln for ln in run.stdout.splitlines() if ln.strip().startswith("free"))
    live_stamp = float(jammed.split("live: JAM at stamp ")[1].split()[0])
    offline_stamp = float(jammed.split("offline: JAM at stamp ")[1].split()[0])
    assert abs(live_stamp - offline_stamp) <= 0.2     # one moving-average window (200 samples)
    assert "live: no jam" in free and "offline: no jam" in free and "ERROR" not in free


def test_live_recording_replays_to_the_live_verdict(tmp_path):
    """eha-fdd record beside the live pipeline; the recording, replayed offline, gives the live jam stamp."""
    import json
    import signal
    import subprocess
    import sys
    from pathlib import Path

    cli = Path(sys.executable).with_name("eha-fdd")
    bag = tmp_path / "live"
    rec = subprocess.Popen([str(cli), "record", str(bag), "--topics", "/eha/position", "/eha/motor_speed",
                            "/eha/torque_command", "/eha/position_reference", "/eha_fdd/jam"],
                           stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    first = rec.stderr.readline()             # "recording ..." once subscribed
    assert "recording" in first, first
    try:
        result = live.run(None, 60.0, {"scenario.case": 5, "scenario.duration_s": 60.0}, until_stamp_s=21.0)
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=30)
    assert rec.returncode == 0, rec.stderr.read()
    rec.stderr.close()
    live_stamp = result["jam_stamp_s"]   # the structured verdict (eha_fdd/jam_stamp)
    assert live_stamp == float(_evaluator(result)[2]["jam stamp [s]"])
    replay = subprocess.run([str(cli), "replay", str(bag), "--json"], capture_output=True, text=True, timeout=120)
    verdict = json.loads(replay.stdout)
    # nothing lost mid-stream: each input topic holds an unbroken run of 1 ms stamps; the only
    # incomplete samples are at the edges (topics matched a few ms apart, SIGINT between topics)
    stamps = _stamps_ms(bag, [t.path for t in contract.INPUTS])
    for topic, got in stamps.items():
        assert got == set(range(min(got), max(got) + 1)), f"{topic}: samples missing mid-stream"
    edges = set.union(*stamps.values()) - set.intersection(*stamps.values())
    assert verdict["jam"] and verdict["dropped"] == len(edges), (verdict, sorted(edges))
    # the recorder may join a few samples late, which only shifts the warm-up: stamps agree to a window
    assert abs(verdict["jam_stamp"] - live_stamp) <= 0.2, (verdict, live_stamp)
