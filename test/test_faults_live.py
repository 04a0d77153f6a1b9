"""Fault injection against the live detector and evaluator processes (DDS on localhost).

The test publishes the four contract topics itself at the recorded 1 kHz pace, from the free
reference recording (bags/case9-counterpart, 14 kN: the harder case for a false jam), and
injects, phase after phase: a publisher of the wrong type on eha/position, 10 % of the
motor-speed messages dropped, NaN positions, a stamp jump forward, a 1 s pause, a SIGKILL and
restart of the detector, a stamp jump back (a new time base). Each fault must show as WARN or
STALE in /diagnostics and clear to OK once the input is clean again, and the jam flag must
never rise. Then the jammed reference recording (bags/case9) raises it, the detector is killed
and restarted, and a late subscriber still sees the jam (transient_local).
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import dds_domain  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from eha_fdd.ros.run import LEVELS, node_command, stop_processes  # noqa: E402
from eha_fdd.ros.common import LATCHED_QOS, SENSOR_QOS, set_stamp  # noqa: E402
from eha_fdd import contract  # noqa: E402
from eha_fdd.io.recordings import COLUMNS, read_recording  # noqa: E402

DOMAIN = dds_domain(64)
BAGS = Path(__file__).resolve().parent.parent / "bags"
SERVICE = {"service.status_period_s": 0.2, "service.stale_timeout_s": 0.3}
# topic -> (Samples attribute, JointState field), from the contract
TOPICS = {topic.name: (column, topic.field) for topic, column in zip(contract.INPUTS, COLUMNS)}
DETECTOR, EVALUATOR = "/detector: inputs", "/evaluator: jam"
START = 2000   # the free run from stamp 19 s: load on, motion from 20 s
WRONG_TYPE_PUBLISHER = """
import rclpy, time
from std_msgs.msg import Float64
rclpy.init()
node = rclpy.create_node("wrong_type_publisher")
pub = node.create_publisher(Float64, "eha/position", 10)
try:
    while rclpy.ok():
        pub.publish(Float64(data=0.1))
        time.sleep(0.01)
except Exception:  # SIGTERM at the end of the test shuts the context down
    pass
"""


class Rig:
    """Plays recorded samples onto the topics at 1 kHz wall pace, with faults; records what the
    nodes report, by phase.
    """

    def __init__(self, node):
        self.node = node
        self.pubs = {t: node.create_publisher(JointState, t, SENSOR_QOS) for t in TOPICS}
        self.phase = "start"
        self.status: list[tuple[str, str, str, str]] = []   # (phase, status name, level, message)
        self.values: dict[str, dict] = {}                    # status name -> its last key/values
        self.jams: list[tuple[str, bool]] = []
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        node.create_subscription(Bool, "eha_fdd/jam", lambda m: self.jams.append((self.phase, m.data)), LATCHED_QOS)
        self.data = None
        self.k = 0             # next sample of self.data
        self.shift_ns = 0      # added to the recorded stamps
        self.last_stamp = 0

    def switch(self, data, k: int) -> None:
        """Continue with ``data`` from sample ``k``, 1 s of stamps after the last one (a clean restart)."""
        self.data, self.k = data, k
        self.shift_ns = self.last_stamp + 10**9 - int(data.stamp_ns[k])

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            level = s.level[0] if isinstance(s.level, bytes) else s.level
            self.status.append((self.phase, s.name, LEVELS[level], s.message))
            self.values[s.name] = {kv.key: kv.value for kv in s.values}

    def last(self, name: str):
        return next(((lvl, msg) for ph, n, lvl, msg in reversed(self.status) if n == name and ph == self.phase), None)

    def seen(self, name: str, level: str, phase: str | None = None) -> bool:
        return any(n == name and lvl == level and ph == (phase or self.phase) for ph, n, lvl, _ in self.status)

    def play(self, until, max_s: float, skip_topic=None, drop=None, nan_every=0, silent=False):
        """Publish (unless ``silent``) until ``until()`` holds, at most ``max_s`` s of wall time."""
        t0 = time.monotonic()
        sent = 0
        while time.monotonic() - t0 < max_s:
            due = min(int((time.monotonic() - t0) * 1000) - sent, 50)
            for _ in range(due if not silent else 0):
                self._publish(skip_topic, drop, nan_every)
                sent += 1
            if silent and self.data is not None:
                self.k += due   # the rig's clock runs on while nothing arrives
                sent += due
            rclpy.spin_once(self.node, timeout_sec=0.002)
            if until():
                return True
        return False

    def _publish(self, skip_topic, drop, nan_every) -> None:
        if self.k >= len(self.data.stamp_ns):   # end of the recording: again from stamp 19 s
            self.switch(self.data, START)
        k = self.k
        stamp = self.last_stamp = int(self.data.stamp_ns[k]) + self.shift_ns
        for topic, (attr, field) in TOPICS.items():
            if topic == skip_topic or (drop and drop(self.k, topic)):
                continue
            value = float(getattr(self.data, attr)[k])
            if nan_every and topic == "eha/position" and self.k % nan_every == 0:
                value = math.nan
            msg = JointState(name=["eha"])
            set_stamp(msg.header, stamp)
            setattr(msg, field, [value])
            self.pubs[topic].publish(msg)
        self.k += 1


@pytest.fixture
def ros(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(DOMAIN))
    rclpy.init()
    node = rclpy.create_node("fault_injector")
    procs = {}

    def start(name, cmd=None):
        procs[name] = subprocess.Popen(cmd or node_command(name, None, SERVICE), env=dict(os.environ))
        return procs[name]

    yield node, start, procs
    stop_processes(procs.values(), signal.SIGTERM, 10.0)
    node.destroy_node()
    rclpy.shutdown()


def test_faults_show_in_diagnostics_recover_and_raise_no_false_jam(ros):
    node, start, procs = ros
    free, jammed = read_recording(BAGS / "case9-counterpart"), read_recording(BAGS / "case9")
    rig = Rig(node)
    start("evaluator")
    detector = start("detector")
    start("wrong_type", [sys.executable, "-c", WRONG_TYPE_PUBLISHER])
    up = lambda: rig.pubs["eha/position"].get_subscription_count() and rig.seen(EVALUATOR, "STALE")  # noqa: E731
    assert rig.play(up, 60.0, silent=True), "nodes not up"

    # every input but eha/position, whose only other publisher has the wrong type: the detector
    # hears nothing there
    rig.switch(free, START)
    rig.phase = "wrong type"
    # the first status of the phase may still predate the other topics' first messages
    only_position = ("STALE", "no input on eha/position")
    assert rig.play(lambda: rig.last(DETECTOR) == only_position, 15.0, skip_topic="eha/position"), rig.last(DETECTOR)
    assert detector.poll() is None

    def ok():
        return rig.last(DETECTOR) == ("OK", "inputs complete") and rig.last(EVALUATOR) == ("OK", "no jam")

    rig.phase = "clean"
    assert rig.play(ok, 10.0), rig.status[-4:]

    rig.phase = "faults"   # 10 % of eha/motor_speed lost, a NaN position every 97 samples ...
    drop_speed = lambda k, topic: topic == "eha/motor_speed" and (k * 7919) % 100 < 10  # noqa: E731
    rig.play(lambda: False, 1.0, drop=drop_speed, nan_every=97)
    rig.shift_ns += 200_000_000                            # ... and the stamps jump 0.2 s ahead
    rig.play(lambda: False, 0.5, drop=drop_speed, nan_every=97)
    assert rig.seen(DETECTOR, "WARN") and rig.seen(EVALUATOR, "WARN"), rig.status[-6:]

    rig.phase = "recovered"
    assert rig.play(ok, 10.0), rig.status[-4:]

    rig.phase = "pause"    # nothing arrives: both STALE (once the detector has worked off its queue)
    assert rig.play(lambda: rig.seen(DETECTOR, "STALE") and rig.seen(EVALUATOR, "STALE"), 10.0, silent=True)
    rig.phase = "resumed"
    assert rig.play(ok, 10.0), rig.status[-4:]

    rig.phase = "detector killed"
    detector.kill()
    detector.wait(timeout=10)
    assert rig.play(lambda: rig.seen(EVALUATOR, "STALE"), 5.0)
    detector = start("detector")
    rig.phase = "detector restarted"
    assert rig.play(lambda: rig.last(DETECTOR) is not None, 60.0, silent=True)   # up, STALE
    assert rig.play(ok, 10.0), rig.status[-4:]

    rig.phase = "stamp jump back"   # a new time base 5 s earlier: a restart, not 5 s of late samples
    rig.shift_ns -= 5_000_000_000
    assert rig.play(lambda: rig.values[DETECTOR]["stamp restarts"] == "1" and rig.seen(EVALUATOR, "WARN"), 5.0)
    assert rig.play(ok, 10.0), rig.status[-4:]

    assert [phase for phase, jam in rig.jams if jam] == []    # no false jam through all of it

    rig.phase = "jammed"    # the locked run from stamp 19.5 s after a gap: the jam is raised
    rig.switch(jammed, 2500)
    assert rig.play(lambda: rig.jams and rig.jams[-1][1], 10.0)
    assert rig.play(lambda: rig.last(EVALUATOR) == ("ERROR", "JAM"), 5.0)

    rig.phase = "jam, detector restarted"
    detector.kill()
    detector.wait(timeout=10)
    start("detector")
    assert rig.play(lambda: rig.last(DETECTOR) is not None, 60.0, silent=True)
    late = []
    node.create_subscription(Bool, "eha_fdd/jam", lambda m: late.append(m.data), LATCHED_QOS)
    assert rig.play(lambda: late, 5.0, silent=True)
    assert late[0] is True
    assert all(p.poll() is None for name, p in procs.items()), "a node crashed"
