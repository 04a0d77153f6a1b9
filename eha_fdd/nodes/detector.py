"""detector node: pairs the four input topics by stamp and runs the 1 ms observers (core.Estimator).

Subscribes  eha/position, eha/motor_speed, eha/torque_command, eha/position_reference
            (sensor_msgs/JointState; relative names, so a namespace moves them all)
Publishes   eha_fdd/disturbance  geometry_msgs/WrenchStamped  force.x = estimated disturbance [N]
            eha_fdd/residuals    geometry_msgs/Vector3Stamped x = disturbance rate [N/s],
                                 y = |reference - position| [m], z = pump/rod flow mismatch [m/s]
            eha_fdd/stall        geometry_msgs/Vector3Stamped x = stall travel [m], y = stall push [N]
            /diagnostics         input status: rate, completed and dropped samples (implausible among
                                 them), STALE naming the silent topics
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from ..core.observers import design_observer
from ..core.pairing import GapWatch, StampPairer
from ..core.params import DetectorParams
from ..core.pipeline import Estimator
from .common import ParameterBinding, publish_status, run_node, sensor_qos, set_stamp, stamp_ns

# topic -> (index in the sample, JointState field); order = Estimator.step's arguments
INPUTS = {"eha/torque_command": (0, "effort"), "eha/position": (1, "position"),
          "eha/motor_speed": (2, "velocity"), "eha/position_reference": (3, "position")}
PARTS = ("torque", "position", "speed", "reference")   # the same order, as PlausibilityParams names them


class DetectorNode(Node):
    def __init__(self):
        super().__init__("detector")
        defaults = DetectorParams()
        self.params = ParameterBinding(
            self, {"eha": defaults.eha, "observer": defaults.observer, "detection": defaults.detection,
                   "service": defaults.service, "plausibility": defaults.plausibility},
            mutable=("eha.", "observer.", "detection.rate_cutoff_hz", "detection.flow_cutoff_hz",
                     "detection.flow_leak_time_constant_s", "service.stale_timeout_s"),
            on_change=self._rebuild)
        self._rebuild(self.params.values)
        svc = self.params.values["service"]
        qos = sensor_qos(svc.qos_depth)
        self.pairer = StampPairer(4, int(round(svc.reorder_window_s * 1e9)), svc.pending_limit,
                                  self.params.values["plausibility"].bounds(PARTS), int(round(svc.max_gap_s * 1e9)))
        self.gaps = GapWatch(int(round(svc.max_gap_s * 1e9)))
        self.pub_dist = self.create_publisher(WrenchStamped, "eha_fdd/disturbance", qos)
        self.pub_res = self.create_publisher(Vector3Stamped, "eha_fdd/residuals", qos)
        self.pub_stall = self.create_publisher(Vector3Stamped, "eha_fdd/stall", qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        for topic, (index, field) in INPUTS.items():
            self.create_subscription(JointState, topic, self._callback(topic, index, field), qos)
        self._last_input = dict.fromkeys(INPUTS)   # topic -> monotonic time of its last message
        self._window = (time.monotonic(), 0, 0, 0)
        self._steps: list[int] = []   # stamp steps [ns] between released samples since the last status
        self._step_ns = int(round(self.params.values["detection"].sample_time_s * 1e9))  # not run-time mutable
        self.create_timer(self.params.values["service"].status_period_s, self._status)

    def _rebuild(self, values: dict) -> None:
        """New model/observer parameters: design first (may reject), then restart the estimator."""
        design = design_observer(values["eha"], values["observer"], values["detection"].sample_time_s)
        self.estimator = Estimator(design, values["detection"], values["eha"])

    def _callback(self, topic: str, index: int, field: str):
        def on_message(msg: JointState) -> None:
            self._last_input[topic] = time.monotonic()
            values = getattr(msg, field)
            value = float(values[0]) if len(values) else float("nan")
            for sample in self.pairer.add(stamp_ns(msg.header), index, value):
                self._process(*sample)
        return on_message

    def _process(self, stamp: int, values: list) -> None:
        if self.gaps.last is not None:
            self._steps.append(stamp - self.gaps.last)
        if self.gaps.check(stamp):  # stale observer state: start again at equilibrium
            self.estimator.reset()
        est = self.estimator.step(*values)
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

    def _status(self) -> None:
        now = time.monotonic()
        t0, done0, drop0, gaps0 = self._window
        done, drop, gaps = self.pairer.released, self.pairer.dropped, self.gaps.gaps
        rate = (done - done0) / max(now - t0, 1e-9)
        self._window = (now, done, drop, gaps)
        step_ns = sorted(self._steps)[len(self._steps) // 2] if self._steps else self._step_ns  # median
        self._steps.clear()
        timeout = self.params.values["service"].stale_timeout_s
        silent = [t for t, last in self._last_input.items() if last is None or now - last > timeout]
        if silent:
            level, message = DiagnosticStatus.STALE, f"no input on {', '.join(silent)}"
        elif drop > drop0:
            level, message = DiagnosticStatus.WARN, f"{drop - drop0} samples dropped"
        elif gaps > gaps0:
            level, message = DiagnosticStatus.WARN, "observer restarted after a stamp gap or jump"
        elif abs(step_ns - self._step_ns) > self._step_ns / 10:
            level, message = DiagnosticStatus.WARN, (f"input stamps every {step_ns / 1e6:.3g} ms, the observers "
                                                     f"are discretised for {self._step_ns / 1e6:g} ms")
        else:
            level, message = DiagnosticStatus.OK, "inputs complete"
        publish_status(self, self.pub_diag, "inputs", "eha", level, message, (
            ("sample rate [Hz]", f"{rate:.1f}"), ("samples", str(done)), ("dropped", str(drop)),
            ("implausible", str(self.pairer.implausible)), ("pending", str(len(self.pairer.pending))),
            ("restarts after gaps", str(self.gaps.gaps)), ("stamp restarts", str(self.pairer.restarts))))


def main(args=None) -> int:
    return run_node(DetectorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
