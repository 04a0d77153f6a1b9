"""detector node: pairs the four input topics by stamp and runs the 1 ms observers (core.Estimator).

Subscribes  eha/position, eha/motor_speed, eha/torque_command, eha/position_reference
            (sensor_msgs/JointState; relative names, so a namespace moves them all)
            eha/pressure_a, eha/pressure_b (sensor_msgs/FluidPressure, optional: pressure feedback)
            with load_sim_observer.enabled: load_sim/position, load_sim/valve_command (JointState),
            load_sim/pressure_a, load_sim/pressure_b (FluidPressure)
Publishes   eha_fdd/disturbance  geometry_msgs/WrenchStamped  force.x = estimated disturbance [N]
            eha_fdd/residuals    geometry_msgs/Vector3Stamped x = disturbance rate [N/s],
                                 y = |reference - position| [m], z = pump/rod flow mismatch [m/s]
            eha_fdd/stall        geometry_msgs/Vector3Stamped x = stall travel [m], y = stall push [N]
            eha_fdd/load_sim_force geometry_msgs/WrenchStamped force.x = load simulator's estimated
                                 force [N] (with load_sim_observer.enabled)
            /diagnostics         input status: rate, completed and dropped samples (implausible among
                                 them), STALE naming the silent topics, and WARN while pressure
                                 feedback is configured but its topics are missing
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState

from .. import contract
from ..io.cdr import header_stamp_ns as stamp_ns
from ..core.pairing import GapWatch, OptionalJoin, StampPairer
from ..core.params import DetectorParams
from ..core.pipeline import LoadSimEstimator, make_estimator
from .common import STATUS_QOS, ParameterBinding, publish_status, run_node, sensor_qos, set_stamp

# topic -> (index in the sample, JointState field), in the contract's sample order (Estimator.step's)
INPUTS = {t.name: (i, t.field) for i, t in enumerate(contract.INPUTS)}
# topic -> (index, JointState field or None for FluidPressure), in LoadSimEstimator.step's order
LOAD_SIM = {t.name: (i, t.field if t.msgtype == contract.JOINT_STATE else None) for i, t in enumerate(contract.LOAD_SIM)}


class DetectorNode(Node):
    def __init__(self):
        super().__init__("detector")
        defaults = DetectorParams()
        self.params = ParameterBinding(
            self, "detector", {"eha": defaults.eha, "observer": defaults.observer, "detection": defaults.detection,
                   "service": defaults.service, "plausibility": defaults.plausibility,
                   "load_sim": defaults.load_sim, "load_sim_observer": defaults.load_sim_observer},
            on_change=self._rebuild)
        self._rebuild(self.params.values)
        svc = self.params.values["service"]
        qos = sensor_qos(svc.qos_depth)
        window = int(round(svc.reorder_window_s * 1e9))
        self.pairer = StampPairer(4, window, svc.pending_limit,
                                  self.params.values["plausibility"].bounds(contract.INPUT_PARTS), int(round(svc.max_gap_s * 1e9)))
        self.pressures = OptionalJoin(2, window, int(round(self.params.values["observer"].pressure_timeout_s * 1e9)))
        self.gaps = GapWatch(int(round(svc.max_gap_s * 1e9)))
        self.pub_dist = self.create_publisher(WrenchStamped, contract.DISTURBANCE.name, qos)
        self.pub_res = self.create_publisher(Vector3Stamped, contract.RESIDUALS.name, qos)
        self.pub_stall = self.create_publisher(Vector3Stamped, contract.STALL.name, qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS.name, STATUS_QOS)
        for topic, (index, field) in INPUTS.items():
            self.create_subscription(JointState, topic, self._callback(topic, index, field), qos)
        for index, topic in enumerate(contract.PRESSURES):
            self.create_subscription(FluidPressure, topic.name, self._pressure_callback(index), qos)
        if self.params.values["load_sim_observer"].enabled:
            self.load_sim_pairer = StampPairer(4, window, svc.pending_limit)
            self.load_sim_gaps = GapWatch(int(round(svc.max_gap_s * 1e9)))
            self.pub_load_sim = self.create_publisher(WrenchStamped, contract.LOAD_SIM_FORCE.name, qos)
            for topic, (index, field) in LOAD_SIM.items():
                self.create_subscription(JointState if field else FluidPressure, topic,
                                         self._load_sim_callback(index, field), qos)
        self._last_input = dict.fromkeys(INPUTS)   # topic -> monotonic time of its last message
        self._feedback_level = DiagnosticStatus.OK
        self._window = (time.monotonic(), 0, 0, 0)
        self._steps: list[int] = []   # stamp steps [ns] between released samples since the last status
        self._step_ns = int(round(self.params.values["detection"].sample_time_s * 1e9))  # not run-time mutable
        self.create_timer(self.params.values["service"].status_period_s, self._status)

    def _rebuild(self, values: dict) -> None:
        """New model/observer parameters: design first (may reject), then restart the estimators."""
        estimator = make_estimator(values["eha"], values["observer"], values["detection"])
        load_sim = LoadSimEstimator.from_params(values["load_sim"], values["load_sim_observer"],
                                                values["detection"].sample_time_s)
        self.estimator, self.load_sim = estimator, load_sim
        if hasattr(self, "pressures"):
            self.pressures.timeout = int(round(values["observer"].pressure_timeout_s * 1e9))

    def _callback(self, topic: str, index: int, field: str):
        def on_message(msg: JointState) -> None:
            self._last_input[topic] = now = time.monotonic()
            values = getattr(msg, field)
            value = float(values[0]) if len(values) else float("nan")
            for stamp, sample in self.pairer.add(stamp_ns(msg.header), index, value):
                for ready in self.pressures.add_sample(stamp, sample, int(now * 1e9)):
                    self._process(*ready)
        return on_message

    def _pressure_callback(self, index: int):
        def on_message(msg: FluidPressure) -> None:
            for ready in self.pressures.add_part(stamp_ns(msg.header), index, float(msg.fluid_pressure),
                                                 int(time.monotonic() * 1e9)):
                self._process(*ready)
        return on_message

    def _load_sim_callback(self, index: int, field: str | None):
        def on_message(msg) -> None:
            if field is None:
                value = float(msg.fluid_pressure)
            else:
                values = getattr(msg, field)
                value = float(values[0]) if len(values) else float("nan")
            for stamp, sample in self.load_sim_pairer.add(stamp_ns(msg.header), index, value):
                if self.load_sim_gaps.check(stamp):
                    self.load_sim.reset()
                d = WrenchStamped()
                set_stamp(d.header, stamp)
                d.header.frame_id = "load_sim"
                d.wrench.force.x = self.load_sim.step(*sample)
                self.pub_load_sim.publish(d)
        return on_message

    def _process(self, stamp: int, values: list, pressures: list | None) -> None:
        if self.gaps.last is not None:
            self._steps.append(stamp - self.gaps.last)
        if self.gaps.check(stamp):  # stale observer state: start again at equilibrium
            self.estimator.reset()
        est = self.estimator.step(*values, *(pressures or (None, None)))
        d = WrenchStamped()
        set_stamp(d.header, stamp)
        d.header.frame_id = "eha"
        d.wrench.force.x = est.disturbance_n
        self.pub_dist.publish(d)
        r = Vector3Stamped()
        r.header = d.header
        r.vector.x, r.vector.y, r.vector.z = est.rate_n_per_s, est.abs_error_m, est.flow_mismatch_m_per_s
        self.pub_res.publish(r)
        st = Vector3Stamped()
        st.header = d.header
        st.vector.x, st.vector.y = est.stall_travel_m, est.stall_push_n
        self.pub_stall.publish(st)

    def _feedback(self, now_ns: int) -> tuple[int, str]:
        """Pressure-feedback state: (level, text). WARN when configured and its topics are missing:
        with ``on`` always, with ``auto`` once they have been seen (they stopped)."""
        mode = self.params.values["observer"].pressure_feedback
        if mode == "off":
            return DiagnosticStatus.OK, "off"
        if self.pressures.live(now_ns):
            return DiagnosticStatus.OK, "active"
        if mode == "on" or self.pressures.last_part_ns is not None:
            return DiagnosticStatus.WARN, "pressure topics missing: sensorless observer"
        return DiagnosticStatus.OK, "no pressure topics (auto): sensorless observer"

    def _status(self) -> None:
        now = time.monotonic()
        for ready in self.pressures.flush(int(now * 1e9)):   # pressure streams time out without a message
            self._process(*ready)
        t0, done0, drop0, gaps0 = self._window
        done, drop, gaps = self.pairer.released, self.pairer.dropped, self.gaps.gaps
        rate = (done - done0) / max(now - t0, 1e-9)
        self._window = (now, done, drop, gaps)
        step_ns = sorted(self._steps)[len(self._steps) // 2] if self._steps else self._step_ns  # median
        self._steps.clear()
        timeout = self.params.values["service"].stale_timeout_s
        silent = [t for t, last in self._last_input.items() if last is None or now - last > timeout]
        feedback_level, feedback = self._feedback(int(now * 1e9))
        if feedback_level != self._feedback_level:
            self._feedback_level = feedback_level
            if feedback_level == DiagnosticStatus.WARN:
                self.get_logger().warning(f"pressure feedback: {feedback}")
            else:
                self.get_logger().info(f"pressure feedback: {feedback}")
        warnings = ([f"{drop - drop0} samples dropped"] if drop > drop0 else []) + (
            ["observer restarted after a stamp gap or jump"] if gaps > gaps0 else []) + (
            [f"input stamps every {step_ns / 1e6:.3g} ms, the observers are discretised for "
             f"{self._step_ns / 1e6:g} ms"] if abs(step_ns - self._step_ns) > self._step_ns / 10 else []) + (
            [f"pressure feedback: {feedback}"] if feedback_level == DiagnosticStatus.WARN else [])
        if silent:
            level, message = DiagnosticStatus.STALE, f"no input on {', '.join(silent)}"
        elif warnings:
            level, message = DiagnosticStatus.WARN, "; ".join(warnings)
        else:
            level, message = DiagnosticStatus.OK, "inputs complete"
        publish_status(self, self.pub_diag, "inputs", "eha", level, message, (
            ("sample rate [Hz]", f"{rate:.1f}"), ("samples", str(done)), ("dropped", str(drop)),
            ("implausible", str(self.pairer.implausible)), ("pending", str(len(self.pairer.pending))),
            ("restarts after gaps", str(self.gaps.gaps)), ("stamp restarts", str(self.pairer.restarts)),
            ("pressure feedback", feedback), ("samples with pressures", str(self.pressures.joined))))


def main(args=None) -> int:
    return run_node(DetectorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
