"""evaluator node: windows, thresholds and latch (core.Evaluator) over the detector's residuals.

Subscribes  eha_fdd/disturbance  geometry_msgs/WrenchStamped from the detector, one per sample, taken
                                 serialized and decoded by io.cdr; its fields mapped by the layout its
                                 header.frame_id names (contract.DISTURBANCE_LAYOUTS)
Publishes   eha_fdd/jam          std_msgs/Bool, reliable + transient_local depth 1, on change and
                                 every service.status_period_s
            eha_fdd/jam_stamp    std_msgs/Header, latched: stamp of the sample that raised the flag,
                                 frame_id the method (the verdict for programs: no text to parse)
            eha_fdd/jam_status   eha_fdd_interfaces/JamStatus, latched: the decision stamped with its last sample,
                                 state, indicators and thresholds; with every status and on every rise
            eha_fdd/indicators   geometry_msgs/Vector3Stamped x = variance of the disturbance rate
                                 [(N/s)^2], y = moving average of |e| [m], z = RMS flow mismatch [m/s];
                                 every service.indicator_decimation-th sample (viewing)
            /diagnostics         OK / WARN (one indicator over threshold, samples missing, windows restarted,
                                 incompatible QoS) / ERROR (jam, or residuals in a layout that lacks the
                                 method's inputs: no decision) / STALE (no residuals), values as key/values
Service     eha_fdd/reset        std_srvs/Trigger: clear the latch

A managed node (common.ManagedNode): configure builds the windows and the latch, nothing is published
while inactive, deactivate and activate keep the latch, cleanup drops it. The status and the 1 Hz
re-publication run on the steady clock, with or without use_sim_time and /clock.
The flag leaves as soon as the sample that raises it has been stepped: published before anything else
is done for that sample (the first log call of a process alone took 20 ms, issue 18).
"""
from __future__ import annotations

import time
from operator import itemgetter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.serialization import deserialize_message
from std_msgs.msg import Bool, Header
from std_srvs.srv import Trigger

from .. import contract
from ..core.params import DetectorParams
from ..core.pairing import GapWatch
from ..core.pipeline import EVALUATOR_INPUTS, LATCH_INPUTS, METHOD_INPUTS, Evaluator, latch_ratio
from ..io.cdr import PATHS, MessageDecoder, header_frame_id
from .common import (LATCHED_QOS, STATUS_QOS, ManagedNode, drain, finite, interfaces_installed, publish_status,
                     run_node, sensor_qos, set_stamp)

if interfaces_installed():
    from eha_fdd_interfaces.msg import JamStatus
else:
    JamStatus = None

# the evaluator's inputs in the disturbance message: all its fields but the disturbance itself, whose
# meanings depend on the layout (the same field positions in every one)
INPUT_FIELDS = tuple(PATHS[contract.WRENCH_STAMPED].index(f) for f, _, _, _ in contract.DISTURBANCE_FIELDS[1:])


def layout_inputs(frame_id: bytes, method: str):
    """How a disturbance message of ``frame_id`` feeds ``Evaluator.step`` under ``method``.

    Returns
    -------
    pick : operator.itemgetter or None
        Maps the decoded inputs (``INPUT_FIELDS``' values, then 0.0) onto ``EVALUATOR_INPUTS``;
        inputs the layout does not carry read 0.0, which the method does not use. None: refused.
    problem : str
        Why it was refused (one line), "" if not.

    """
    frame = frame_id.decode(errors="replace")
    fields = contract.DISTURBANCE_LAYOUTS.get(frame)
    if fields is None:
        known = ", ".join(f"'{f}'" for f in contract.DISTURBANCE_LAYOUTS)
        return None, f"residuals with header.frame_id '{frame}': no disturbance layout of that name ({known})"
    carried = [name for _, name, _, _ in fields[1:]]
    missing = [name for name in METHOD_INPUTS[method] if name not in carried]
    if missing:
        return None, (f"method '{method}' needs {', '.join(missing)}; the detector sends layout '{frame}' "
                      f"({', '.join(carried)}): set detection.method '{method}' on the detector too")
    return itemgetter(*(carried.index(name) if name in carried else len(carried)
                        for name in EVALUATOR_INPUTS)), ""


class EvaluatorNode(ManagedNode):
    def __init__(self):
        defaults = DetectorParams()
        super().__init__("evaluator", "evaluator", {"detection": defaults.detection, "service": defaults.service})

    def on_change(self, values: dict) -> None:
        self.evaluator.configure(values["detection"])
        self._frame = None    # the layout is checked against the new method at the next message

    def build(self, values: dict) -> None:
        self.evaluator = Evaluator(values["detection"])
        self.gaps = GapWatch(int(round(values["service"].max_gap_s * 1e9)))
        self._step_ns = int(round(values["detection"].sample_time_s * 1e9))  # not run-time mutable
        svc = values["service"]
        qos = sensor_qos(svc.qos_depth)
        self.pub_jam = self.qos.publisher(Bool, contract.JAM.name, LATCHED_QOS)
        self.pub_jam_stamp = self.qos.publisher(Header, contract.JAM_STAMP.name, LATCHED_QOS)
        self.pub_jam_status = None
        if JamStatus is not None:
            self.pub_jam_status = self.qos.publisher(JamStatus, contract.JAM_STATUS.name, LATCHED_QOS)
        else:
            self.get_logger().warning(f"{contract.JAM_STATUS.name} not published: message package eha_fdd_interfaces "
                                      "not installed (its fields are in /diagnostics)")
        self.pub_ind = self.qos.publisher(Vector3Stamped, contract.INDICATORS.name, qos)
        self.pub_diag = self.create_lifecycle_publisher(DiagnosticArray, contract.DIAGNOSTICS.name, STATUS_QOS)
        self._decimation = svc.indicator_decimation
        self._drain_limit = svc.qos_depth
        self._decode = MessageDecoder(contract.WRENCH_STAMPED, INPUT_FIELDS,
                                      lambda raw: deserialize_message(raw, WrenchStamped))
        self.sub = self.qos.subscription(WrenchStamped, contract.DISTURBANCE.name, self._on_disturbance, qos, raw=True)
        self.create_service(Trigger, "eha_fdd/reset", self._on_reset)
        self.last_stamp: int | None = None
        self.jam_stamp: int | None = None
        self.samples = self.dropped = self.missing = 0
        self.last = None             # last Evaluation
        self._last_values = None     # and its inputs (Evaluator.step's arguments)
        self._last_input = None
        self._frame: bytes | None = None   # the disturbance layout (header.frame_id) last seen
        self._pick = None                  # layout_inputs' mapping for it, None: refused
        self.problem = ""                  # why messages are refused, "" if they are not
        self.refused = 0
        self._missing_reported = 0
        self._gaps_reported = 0
        self.steady_timer(svc.status_period_s, self._status)

    def activated(self) -> None:
        self._publish_jam()

    def _on_disturbance(self, raw: bytes) -> None:
        if not self.active:
            return
        self._last_input = time.monotonic()
        self._on_message(raw)
        for more in drain(self.sub, self._drain_limit):   # behind: what else has arrived, now
            self._on_message(more)

    def _on_message(self, raw: bytes) -> None:
        stamp, values = self._decode(raw)
        frame = header_frame_id(raw) or b""
        if frame != self._frame:
            self._use_layout(frame)
        if self._pick is None:    # no decision from fields whose meaning is not the method's
            self.refused += 1
            return
        self._on_sample(stamp, self._pick(values + (0.0,)))

    def _use_layout(self, frame: bytes) -> None:
        if self._frame is not None:   # the detector was reconfigured (its estimators restarted): refill
            self.evaluator.restart()
        self._frame = frame
        self._pick, problem = layout_inputs(frame, self.evaluator.method)
        if problem and problem != self.problem:
            self.get_logger().error(problem)
        self.problem = problem

    def _on_sample(self, stamp: int, values: tuple) -> None:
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
        self.last, self._last_values = ev, values
        if ev.decision.jam and not was:   # the flag first: nothing else may delay it
            self._publish_jam()
            self.jam_stamp = stamp
            event = Header(frame_id=self.evaluator.method)
            set_stamp(event, stamp)
            self.pub_jam_stamp.publish(event)
            self._publish_jam_status(stale=False, suspect=True)
            self.get_logger().warning(f"JAM detected at input stamp {stamp / 1e9:.3f} s")
        if self.samples % self._decimation == 0:
            out = Vector3Stamped()
            set_stamp(out.header, stamp)
            out.header.frame_id = contract.FRAME_ID
            out.vector.x, out.vector.y, out.vector.z = ev.variance_n2_per_s2, ev.error_mean_m, ev.flow_rms_m_per_s
            self.pub_ind.publish(out)
        self.samples += 1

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
        first, second = {"flow": ("flow mismatch", "tracking error"), "stall": ("stall push", "stall travel"),
                         "cusum": ("demand push CUSUM", "long or short demand push CUSUM"),
                         "scaled": ("scaled demand push CUSUM", None),
                         "stall_or_scaled": ("stall push (or the scaled demand push CUSUM)",
                                             "stall travel (or the scaled demand push CUSUM)"),
                         }.get(d.method, ("variance", "tracking error"))
        # (a method of one test, scaled, has no second: its confirm is its detect)
        over = [] if ev is None else [name for name, on in ((first, ev.decision.detect),
                                                            (second, ev.decision.confirm)) if on and name]
        new_missing = self.missing - self._missing_reported
        self._missing_reported = self.missing
        new_gaps = self.gaps.gaps - self._gaps_reported
        self._gaps_reported = self.gaps.gaps
        if self.evaluator.latch.jam:
            level, message = DiagnosticStatus.ERROR, "JAM"
        elif self.problem and not stale:
            level, message = DiagnosticStatus.ERROR, f"no decision: {self.problem}"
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
                  ("samples", str(self.samples)), ("dropped", str(self.dropped)),
                  ("refused (layout)", str(self.refused)),
                  ("disturbance layout", "" if self._frame is None else self._frame.decode(errors="replace")),
                  ("missing", str(self.missing)),
                  ("restarts after gaps", str(self.gaps.gaps))]
        publish_status(self, self.pub_diag, "jam", self.hardware_id, level, message, values)
        self._publish_jam_status(stale, bool(over))
        self.qos.publish_status(self.pub_diag, self.hardware_id)

    def _publish_jam_status(self, stale: bool, suspect: bool) -> None:
        """eha_fdd/jam_status: the decision as the status reports it, stamped with the last sample's stamp;
        the indicators are those the method's latch ANDs, or ORs (core.pipeline.LATCH_INPUTS).
        """
        if self.pub_jam_status is None:
            return
        d, ev = self.params.values["detection"], self.last
        msg = JamStatus(hardware_id=self.hardware_id, latched=self.evaluator.latch.jam, method=d.method,
                        samples=self.samples, dropped=self.dropped)
        msg.header.frame_id = contract.FRAME_ID
        if self.last_stamp is not None:
            set_stamp(msg.header, self.last_stamp)
        if self.jam_stamp is not None:
            msg.jam_stamp.sec, msg.jam_stamp.nanosec = divmod(self.jam_stamp, 1_000_000_000)
        tests = LATCH_INPUTS[d.method]
        msg.indicator_names = [name for name, _ in tests]
        msg.thresholds = [getattr(d, tau) for _, tau in tests]
        if ev is not None:   # the indicators are the evaluation's, or (stall) the residuals it was given
            known = {**dict(zip(EVALUATOR_INPUTS, self._last_values)), **ev._asdict()}
            msg.indicators = [float(known[name]) for name in msg.indicator_names]
            msg.margin = float(latch_ratio(dict(zip(msg.indicator_names, msg.indicators)), d))
        msg.state = (JamStatus.STATE_JAM if msg.latched else JamStatus.STATE_STALE if stale
                     else JamStatus.STATE_WARMING_UP if ev is None or not ev.armed
                     else JamStatus.STATE_SUSPECT if suspect else JamStatus.STATE_OK)
        self.pub_jam_status.publish(msg)


def main(args=None) -> int:
    return run_node(EvaluatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
