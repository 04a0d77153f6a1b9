"""bench node: the simulated rig (bench.BenchRun) in real time at 1 kHz, publishing the contract inputs.

Publishes   eha/position, eha/motor_speed, eha/torque_command, eha/position_reference (JointState),
            eha/load_force (WrenchStamped), and with bench.publish_optional eha/pressure_a|b,
            load_sim/pressure_a|b (FluidPressure), load_sim/position, load_sim/valve_command
            bench/locked (std_msgs/Bool, latched): ground truth of the mechanical lock
            /clock (rosgraph_msgs/Clock, with live.publish_clock): the newest sample's stamp, live.clock_hz
            /diagnostics: timer jitter and late samples
Service     bench/lock (std_srvs/SetBool): engage (true) or release (false) the lock now
Parameters  scenario.* (bench.params.ScenarioParams; changeable at run time except seed), bench.*,
            service.* (core.params.ServiceParams: hardware_id of the status, executor)
Stamps are scenario time (first sample at 17.000 s, as ``eha-fdd simulate``), 1 ms apart; a
late timer catches up by publishing every sample that is due, so the rate stays 1 kHz on average.
A managed node (common.ManagedNode): the rig runs while active (deactivate pauses it, activate goes on
from the same sample), cleanup drops it; its timers run on the steady clock.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

from .. import contract
from ..bench.params import BenchParams, LiveBenchParams, ScenarioParams
from ..bench.scenarios import from_params
from ..bench.simulate import OPTIONAL_SIGNALS, REQUIRED_SIGNALS, SIGNALS, BenchRun
from ..core.params import ServiceParams
from .common import LATCHED_QOS, SENSOR_QOS, STATUS_QOS, ManagedNode, publish_status, qos_profile, run_node

_I = {name: i for i, name in enumerate(SIGNALS)}


class BenchNode(ManagedNode):
    def __init__(self):
        super().__init__("bench", "bench", {"bench": BenchParams(), "scenario": ScenarioParams(),
                                            "live": LiveBenchParams(), "service": ServiceParams()})

    def build(self, v: dict) -> None:
        self.run = BenchRun(from_params(v["scenario"]), v["bench"])
        self.T = self.run.T
        optional = v["live"].publish_optional
        signals = {**REQUIRED_SIGNALS, **(OPTIONAL_SIGNALS if optional else {})}
        # messages are built once and refilled per sample: construction costs as much as publishing
        self.pubs = {t: self.create_lifecycle_publisher(
            JointState if t.msgtype == contract.JOINT_STATE else FluidPressure, t.name, SENSOR_QOS) for t in signals}
        self._joint_msgs = [(self.pubs[t], JointState(name=["eha"]), t.field, _I[k])
                            for t, k in signals.items() if t.msgtype == contract.JOINT_STATE]
        self.pub_force = self.create_lifecycle_publisher(WrenchStamped, contract.LOAD_FORCE.name, SENSOR_QOS)
        self._force = WrenchStamped()
        self._pressure_msgs = [(self.pubs[t], FluidPressure(), _I[k])
                               for t, k in signals.items() if t.msgtype == contract.FLUID_PRESSURE]
        for msg in [m for _, m, *_ in self._joint_msgs + self._pressure_msgs] + [self._force]:
            msg.header.frame_id = "eha"
        self.pub_locked = self.create_lifecycle_publisher(Bool, contract.LOCKED.name, LATCHED_QOS)
        self.pub_diag = self.create_lifecycle_publisher(DiagnosticArray, contract.DIAGNOSTICS.name, STATUS_QOS)
        self.pub_clock = self.create_lifecycle_publisher(Clock, contract.SIM_CLOCK.name,
                                                         qos_profile(contract.SIM_CLOCK.qos)) \
            if v["live"].publish_clock else None
        self._clock_msg = Clock()
        self.create_service(SetBool, "bench/lock", self._on_lock)
        self._locked = None
        self._ticks: list[float] = []
        self._late = 0
        self._behind_max = 0
        self.steady_timer(self.T, self._tick)
        self.steady_timer(1.0, self._status)
        if self.pub_clock is not None:
            self.steady_timer(1.0 / v["live"].clock_hz, self._publish_clock)

    def activated(self) -> None:
        self._t0 = time.monotonic()
        self._waiting = True

    def on_change(self, values: dict) -> None:
        self.run.set_scenario(from_params(values["scenario"]))

    def _on_lock(self, request, response):
        if request.data:
            self.run.rig.engage_lock(self.run.x)
        else:
            self.run.rig.release_lock()
            self.run.set_scenario(replace(self.run.scenario, jam_s=None))  # or the scenario re-locks it
        response.success, response.message = True, f"lock {'engaged' if request.data else 'released'}"
        return response

    def _tick(self) -> None:
        now = time.monotonic()
        if self._waiting:
            # start the clock once every input topic has a reader (or after the wait): samples
            # published before discovery completes are lost to the detector
            matched = all(self.pubs[t].get_subscription_count() > 0 for t in REQUIRED_SIGNALS)
            if not matched and now - self._t0 < self.params.values["live"].wait_for_subscribers_s:
                return
            self._waiting = False
            self._t0 = now - self.run.k * self.T   # after a deactivation: on from the same sample
        self._ticks.append(now)
        if self.run.time_s() >= self.run.scenario.end_s:
            return
        behind = int((now - self._t0) / self.T) + 1 - self.run.k
        self._behind_max = max(self._behind_max, behind)
        for n in range(min(behind, self.params.values["live"].max_catch_up)):
            if self.run.time_s() >= self.run.scenario.end_s:
                return
            self._late += n > 0           # published after its own tick: caught up
            self._publish(self.run.step())

    def _publish_clock(self) -> None:
        if self.run.k > 0:   # the newest sample's stamp; none before the first (time stays 0, "not set")
            self.pub_clock.publish(self._clock_msg)

    def _publish(self, row: tuple) -> None:
        sec, nsec = divmod(int(round(row[0] * 1e9)), 1_000_000_000)
        self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nsec
        for pub, m, field, i in self._joint_msgs:
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            setattr(m, field, [row[i]])
            pub.publish(m)
        f = self._force
        f.header.stamp.sec, f.header.stamp.nanosec = sec, nsec
        f.wrench.force.x = row[_I["load_force_n"]]
        self.pub_force.publish(f)
        for pub, m, i in self._pressure_msgs:
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            m.fluid_pressure = row[i]
            pub.publish(m)
        locked = bool(row[_I["locked"]])
        if locked != self._locked:
            self._locked = locked
            self.pub_locked.publish(Bool(data=locked))
            if locked:
                self.get_logger().info(f"lock engaged at stamp {row[0]:.3f} s")

    def _status(self) -> None:
        ticks, self._ticks = np.diff(self._ticks[-1001:]) * 1e3 if len(self._ticks) > 1 else np.zeros(1), []
        p50, p99, mx = np.percentile(ticks, 50), np.percentile(ticks, 99), ticks.max()
        lag = self._behind_max
        self._behind_max = 0
        level = DiagnosticStatus.WARN if lag > 20 else DiagnosticStatus.OK
        publish_status(self, self.pub_diag, "timer", self.hardware_id, level,
                       f"timer period p50 {p50:.3f} ms, p99 {p99:.3f} ms", (
                           ("period p50 [ms]", f"{p50:.3f}"), ("period p99 [ms]", f"{p99:.3f}"),
                           ("period max [ms]", f"{mx:.3f}"), ("samples behind max", str(lag)),
                           ("late samples total", str(self._late)), ("stamp [s]", f"{self.run.time_s():.3f}"),
                           ("locked", str(self.run.rig.locked))))


def main(args=None) -> int:
    return run_node(BenchNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
