"""evaluator node: windows, thresholds and latch (core.Evaluator) over the detector's residuals.

Subscribes  eha_fdd/residuals, eha_fdd/stall   geometry_msgs/Vector3Stamped (from the detector),
                                 paired by stamp
Publishes   eha_fdd/jam          std_msgs/Bool, reliable + transient_local depth 1, on change and
                                 every service.status_period_s
            eha_fdd/jam_stamp    std_msgs/Header, latched: stamp of the sample that raised the flag,
                                 frame_id the method (the verdict for programs: no text to parse)
            eha_fdd/indicators   geometry_msgs/Vector3Stamped x = variance of the disturbance rate
                                 [(N/s)^2], y = moving average of |e| [m], z = RMS flow mismatch [m/s]
            /diagnostics         OK / WARN (one indicator over threshold, samples missing, windows restarted) /
                                 ERROR (jam) / STALE (no residuals), indicator values as key/values
Service     eha_fdd/reset        std_srvs/Trigger: clear the latch
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from std_msgs.msg import Bool, Header
from std_srvs.srv import Trigger

from .. import contract
from ..io.cdr import header_stamp_ns as stamp_ns
from ..core.params import DetectorParams
from ..core.pairing import GapWatch, StampPairer
from ..core.pipeline import Evaluator
from .common import LATCHED_QOS, STATUS_QOS, ParameterBinding, finite, publish_status, run_node, sensor_qos, set_stamp


class EvaluatorNode(Node):
    def __init__(self):
        super().__init__("evaluator")
        defaults = DetectorParams()
        self.params = ParameterBinding(
            self, "evaluator", {"detection": defaults.detection, "service": defaults.service},
            on_change=lambda v: self.evaluator.configure(v["detection"]))
        self.evaluator = Evaluator(self.params.values["detection"])
        self.gaps = GapWatch(int(round(self.params.values["service"].max_gap_s * 1e9)))
        self._step_ns = int(round(self.params.values["detection"].sample_time_s * 1e9))  # not run-time mutable
        qos = sensor_qos(self.params.values["service"].qos_depth)
        self.pub_jam = self.create_publisher(Bool, contract.JAM.name, LATCHED_QOS)
        self.pub_jam_stamp = self.create_publisher(Header, contract.JAM_STAMP.name, LATCHED_QOS)
        self.pub_ind = self.create_publisher(Vector3Stamped, contract.INDICATORS.name, qos)
        self.pub_diag = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS.name, STATUS_QOS)
        svc = self.params.values["service"]
        # residual x, y, z and stall x, y of one input sample arrive on two topics: pair by stamp
        self.pairer = StampPairer(5, int(round(svc.reorder_window_s * 1e9)), svc.pending_limit,
                                  restart_ns=self.gaps.max_gap_ns)
        self.create_subscription(Vector3Stamped, contract.RESIDUALS.name, self._on_vectors(0, 3), qos)
        self.create_subscription(Vector3Stamped, contract.STALL.name, self._on_vectors(3, 2), qos)
        self.create_service(Trigger, "eha_fdd/reset", self._on_reset)
        self.last_stamp: int | None = None
        self.jam_stamp: int | None = None
        self.samples = self.dropped = self.missing = 0
        self._frame_id = ""
        self.last = None             # last Evaluation
        self._last_input = None
        self._missing_reported = 0
        self._gaps_reported = 0
        self._publish_jam()
        self.create_timer(self.params.values["service"].status_period_s, self._status)

    def _on_vectors(self, first: int, count: int):
        def on_message(msg: Vector3Stamped) -> None:
            self._last_input = time.monotonic()
            stamp = stamp_ns(msg.header)
            self._frame_id = msg.header.frame_id
            for index, value in zip(range(first, first + count), (msg.vector.x, msg.vector.y, msg.vector.z)):
                for sample in self.pairer.add(stamp, index, value):
                    self._on_sample(*sample)
        return on_message

    def _on_sample(self, stamp: int, values: list) -> None:
        late = self.last_stamp is not None and stamp <= self.last_stamp
        # a jump back beyond max_gap_s is a detector or rig restart: the gap watch restarts the windows
        if (late and self.last_stamp - stamp <= self.gaps.max_gap_ns) or not finite(*values):
            self.dropped += 1
            return
        if self.last_stamp is not None:
            self.missing += max(0, round((stamp - self.last_stamp) / self._step_ns) - 1)
        if self.gaps.check(stamp):  # windows would mix data of another time: refill first
            self.evaluator.restart()
        self.last_stamp = stamp
        was = self.evaluator.latch.jam
        ev = self.evaluator.step(*values)
        self.last = ev
        self.samples += 1
        out = Vector3Stamped()
        set_stamp(out.header, stamp)
        out.header.frame_id = self._frame_id
        out.vector.x, out.vector.y, out.vector.z = ev.variance_n2_per_s2, ev.error_mean_m, ev.flow_rms_m_per_s
        self.pub_ind.publish(out)
        if ev.decision.jam and not was:
            self.jam_stamp = stamp
            self.get_logger().warn(f"JAM detected at input stamp {stamp / 1e9:.3f} s")
            self._publish_jam()
            event = Header(frame_id=self.evaluator.method)
            set_stamp(event, stamp)
            self.pub_jam_stamp.publish(event)

    def _publish_jam(self) -> None:
        self.pub_jam.publish(Bool(data=self.evaluator.latch.jam))

    def _on_reset(self, request, response):
        self.evaluator.latch.reset()
        self.jam_stamp = None
        self._publish_jam()
        response.success, response.message = True, "jam latch reset"
        return response

    def _status(self) -> None:
        self._publish_jam()
        d = self.params.values["detection"]
        now = time.monotonic()
        stale = self._last_input is None or now - self._last_input > self.params.values["service"].stale_timeout_s
        ev = self.last
        first, second = {"flow": ("flow mismatch", "tracking error"),
                         "stall": ("stall push", "stall travel")}.get(d.method, ("variance", "tracking error"))
        over = [] if ev is None else [name for name, on in ((first, ev.decision.detect),
                                                            (second, ev.decision.confirm)) if on]
        new_missing = self.missing - self._missing_reported
        self._missing_reported = self.missing
        new_gaps = self.gaps.gaps - self._gaps_reported
        self._gaps_reported = self.gaps.gaps
        if self.evaluator.latch.jam:
            level, message = DiagnosticStatus.ERROR, "JAM"
        elif stale:
            level, message = DiagnosticStatus.STALE, "no residuals from the detector"
        elif over or new_missing or new_gaps:
            level = DiagnosticStatus.WARN
            message = (f"jam suspected: {' and '.join(over)} over threshold" if over
                       else f"{new_missing} samples missing" if new_missing
                       else "windows restarted after a stamp gap or jump: no jam until they refill")
        else:
            level, message = DiagnosticStatus.OK, "no jam"
        values = [("jam", str(self.evaluator.latch.jam)),
                  ("jam stamp [s]", "" if self.jam_stamp is None else f"{self.jam_stamp / 1e9:.3f}"),
                  ("variance of disturbance rate [(N/s)^2]", "" if ev is None else f"{ev.variance_n2_per_s2:.4g}"),
                  ("variance threshold [(N/s)^2]", f"{d.variance_threshold_n2_per_s2:.4g}"),
                  ("RMS flow mismatch [m/s]", "" if ev is None else f"{ev.flow_rms_m_per_s:.4g}"),
                  ("flow threshold [m/s]", f"{d.flow_threshold_m_per_s:.4g}"), ("method", d.method),
                  ("moving average |e| [m]", "" if ev is None else f"{ev.error_mean_m:.4g}"),
                  ("error threshold [m]", f"{d.error_threshold_m:.4g}"),
                  ("stall push threshold [N]", f"{d.stall_push_threshold_n:.4g}"),
                  ("stall travel threshold [m]", f"{d.stall_travel_threshold_m:.4g}"),
                  ("last stamp [s]", "" if self.last_stamp is None else f"{self.last_stamp / 1e9:.3f}"),
                  ("samples", str(self.samples)), ("dropped", str(self.dropped + self.pairer.dropped)),
                  ("missing", str(self.missing)),
                  ("restarts after gaps", str(self.gaps.gaps))]
        publish_status(self, self.pub_diag, "jam", "eha", level, message, values)


def main(args=None) -> int:
    return run_node(EvaluatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
