"""Pressure feedback through the detector node: used while the pressure topics arrive, WARN and
the sensorless observer when they stop, detection going on; the load simulator's observer.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from eha_fdd.core.pairing import OptionalJoin

MS = 1_000_000


# --- the join, offline --------------------------------------------------------------------------
def test_optional_join_waits_only_while_the_optional_streams_are_live():
    j = OptionalJoin(2, window_ns=50 * MS, timeout_ns=100 * MS)
    # no optional stream ever seen: samples go at once, without optional parts
    assert j.add_sample(1 * MS, [1.0], now_ns=0) == [(1 * MS, [1.0], None)]
    # live stream: a sample waits for its parts, then goes with them (parts before or after it)
    assert j.add_part(2 * MS, 0, 10.0, now_ns=1 * MS) == []
    assert j.add_sample(2 * MS, [2.0], now_ns=1 * MS) == []
    assert j.add_part(2 * MS, 1, 20.0, now_ns=2 * MS) == [(2 * MS, [2.0], [10.0, 20.0])]
    # a part that never comes: the sample goes without once one 50 ms newer is released
    assert j.add_sample(3 * MS, [3.0], now_ns=3 * MS) == []
    j.add_part(3 * MS, 0, 11.0, now_ns=3 * MS)
    released = []
    for k in range(4, 60):
        released += j.add_sample(k * MS, [float(k)], now_ns=4 * MS)
    assert released[0] == (3 * MS, [3.0], None)
    # the stream stops: after the timeout, flush releases everything waiting, without parts
    assert all(r[2] is None for r in j.flush(now_ns=200 * MS))
    assert not j.waiting and j.joined == 1
    assert j.add_sample(100 * MS, [4.0], now_ns=201 * MS) == [(100 * MS, [4.0], None)]


# --- the live node ------------------------------------------------------------------------------
rclpy = pytest.importorskip("rclpy")

from conftest import dds_domain, ros_client, spin_until as _spin_until  # noqa: E402, I100

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402

from eha_fdd.bench.scenarios import Scenario  # noqa: E402
from eha_fdd.bench.simulate import simulate  # noqa: E402
from eha_fdd.ros.common import SENSOR_QOS  # noqa: E402

DOMAIN = dds_domain(65)


@pytest.fixture
def ros(monkeypatch):
    yield from ros_client(monkeypatch, DOMAIN, "pressure_test_client")


def test_detector_uses_pressures_warns_when_they_stop_and_keeps_detecting(ros):
    node, start = ros
    start("detector", {"observer.pressure_feedback": "auto", "service.status_period_s": 0.2,
                       "load_sim_observer.enabled": True})
    sig = simulate(Scenario(name="pf-node", reference="hold", position_m=0.1, start_s=0.0, end_s=4.0, seed=4,
                            load_pieces=((0.2, 8e3, 0.0, 0.0),)))
    joints = {"eha/position": ("position", "position_m"), "eha/motor_speed": ("velocity", "speed_rad_per_s"),
              "eha/torque_command": ("effort", "torque_n_m"), "eha/position_reference": ("position", "reference_m"),
              "load_sim/position": ("position", "load_sim_position_m"),
              "load_sim/valve_command": ("effort", "valve_command")}
    pressures = {"eha/pressure_a": "pressure_a_pa", "eha/pressure_b": "pressure_b_pa",
                 "load_sim/pressure_a": "load_sim_pressure_a_pa", "load_sim/pressure_b": "load_sim_pressure_b_pa"}
    pubs = {t: node.create_publisher(JointState, t, SENSOR_QOS) for t in joints}
    pubs.update({t: node.create_publisher(FluidPressure, t, SENSOR_QOS) for t in pressures})
    dist, load_sim, diags = {}, {}, []
    node.create_subscription(WrenchStamped, "eha_fdd/disturbance",
                             lambda m: dist.__setitem__(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                                        m.wrench.force.x), SENSOR_QOS)
    node.create_subscription(WrenchStamped, "eha_fdd/load_sim_force",
                             lambda m: load_sim.__setitem__(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                                            m.wrench.force.x), SENSOR_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.extend(s for s in m.status if s.name.endswith("detector: inputs")), 50)
    assert _spin_until(node, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30.0)

    def publish(k, with_pressures):
        sec, nsec = divmod(int(round(sig["t"][k] * 1e9)), 10**9)
        for topic, (field, key) in joints.items():
            m = JointState(name=["eha"])
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            setattr(m, field, [float(sig[key][k])])
            pubs[topic].publish(m)
        for topic, key in pressures.items():
            if with_pressures or topic.startswith("load_sim"):
                m = FluidPressure(fluid_pressure=float(sig[key][k]))
                m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
                pubs[topic].publish(m)

    n, cut = len(sig["t"]), 2000
    start_wall = time.monotonic()
    for k in range(n):   # about real time: the pressure timeout is in wall time
        publish(k, with_pressures=k < cut)
        if k % 20 == 0:
            for _ in range(50):   # one callback each; the outputs come at 2 kHz
                rclpy.spin_once(node, timeout_sec=0.0)
            lag = start_wall + k * 1e-3 - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        if k == cut - 1:
            assert _spin_until(node, lambda: any(_value(s, "pressure feedback") == "active" for s in diags), 10.0)
            seen = len(diags)
    assert _spin_until(node, lambda: any(s.level == DiagnosticStatus.WARN and "pressure feedback: pressure topics "
                                         "missing" in s.message for s in diags[seen:]), 10.0), \
        [(s.level, s.message) for s in diags[seen:]]
    # this client may lose some outputs when it falls behind (KEEP_LAST); the node goes on
    assert _spin_until(node, lambda: max(dist, default=0) >= int(3.99e9), 20.0), max(dist, default=0)
    stamps = np.array(sorted(dist))
    t = stamps / 1e9
    est = np.array([dist[s] for s in stamps])
    truth = np.interp(t, sig["t"], sig["true_load_force_n"])
    with_p, without = (t > 1.0) & (t < cut / 1000), t > cut / 1000 + 0.5
    # detection goes on after the loss, on the sensorless observer (its +8 kN bias: ~1.8 kN)
    assert with_p.sum() > 300 and without.sum() > 300
    assert np.sqrt(np.mean((est[with_p] - truth[with_p]) ** 2)) < 300.0
    assert np.mean(est[without] - truth[without]) < -1000.0
    ls = np.array([load_sim[s] for s in sorted(load_sim)])
    assert len(ls) > 1000 and abs(np.mean(ls[-500:]) - 8e3) < 500.0


def _value(status, key):
    return next((kv.value for kv in status.values if kv.key == key), None)
