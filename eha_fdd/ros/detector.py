"""detector node: pairs the four input topics by stamp and runs the 1 ms observers (core.Estimator).

Subscribes  eha/position, eha/motor_speed, eha/torque_command, eha/position_reference
            (sensor_msgs/JointState; relative names, so a namespace moves them all)
            eha/pressure_a, eha/pressure_b (sensor_msgs/FluidPressure, optional: pressure feedback)
            with load_sim_observer.enabled: load_sim/position, load_sim/valve_command (JointState),
            load_sim/pressure_a, load_sim/pressure_b (FluidPressure)
            all best effort (contract.INPUT_QOS: reliable and best-effort publishers both match), taken
            serialized (raw) and decoded by io.cdr; qos_overrides from the parameter file per topic
Publishes   eha_fdd/disturbance  geometry_msgs/WrenchStamped, one per sample: force.x = estimated
                                 disturbance [N], the other five fields the evaluator's inputs for
                                 detection.method, header.frame_id naming their layout
                                 (contract.DISTURBANCE_LAYOUTS)
            eha_fdd/load_sim_force geometry_msgs/WrenchStamped force.x = load simulator's estimated
                                 force [N] (with load_sim_observer.enabled)
            /diagnostics         input status: rate, completed and dropped samples (implausible among
                                 them), STALE naming the silent topics, WARN while pressure feedback is
                                 configured but its topics are missing or a topic's QoS is incompatible

A managed node (common.ManagedNode): configure checks the parameters and designs the observers, inputs
are processed and outputs published only while active, cleanup drops the estimators. The status timer
runs on the steady clock, with or without use_sim_time and /clock.
A sample is processed as soon as it is complete; what has arrived meanwhile (the node was behind)
is taken at once and processed as one block by the vectorised path (``Detector.run(fast=True)``).
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import FluidPressure, JointState

from .. import contract
from ..core.pairing import GapWatch, OptionalJoin, StampPairer
from ..core.params import DetectorParams
from ..core.pipeline import METHOD_INPUTS, Detector, Estimate, LoadSimEstimator
from ..io.cdr import FIELDS, MessageDecoder, encode_wrench_stamped
from .common import STATUS_QOS, ManagedNode, drain, input_qos, publish_status, run_node, sensor_qos

# blocks at least this long go through the vectorised path: below it its fixed cost (~0.3 ms of
# array set-up) exceeds Estimator.step's ~6 us per sample
FAST_BLOCK = 50


def decoder(topic: contract.Topic, cls) -> MessageDecoder:
    """Stamp and value of a serialized message of ``topic`` (rclpy's typed path for irregular ones)."""
    return MessageDecoder(topic.msgtype, (FIELDS[(topic.msgtype, topic.field)],),
                          lambda raw: deserialize_message(raw, cls))


class DetectorNode(ManagedNode):
    def __init__(self):
        defaults = DetectorParams()
        super().__init__("detector", "detector", {
            "eha": defaults.eha, "observer": defaults.observer, "detection": defaults.detection,
            "service": defaults.service, "plausibility": defaults.plausibility, "load_sim": defaults.load_sim,
            "load_sim_observer": defaults.load_sim_observer})

    def build(self, values: dict) -> None:
        self.detector = None   # the estimators of an earlier configuration are gone (cleanup)
        self._rebuild(values)
        svc = values["service"]
        out_qos, in_qos = sensor_qos(svc.qos_depth), input_qos(svc.qos_depth)
        self._drain_limit = svc.qos_depth
        window = int(round(svc.reorder_window_s * 1e9))
        self.pairer = StampPairer(4, window, svc.pending_limit, values["plausibility"].bounds(contract.INPUT_PARTS),
                                  int(round(svc.max_gap_s * 1e9)))
        self.pressures = OptionalJoin(2, window, int(round(values["observer"].pressure_timeout_s * 1e9)))
        self.pub_dist = self.qos.publisher(WrenchStamped, contract.DISTURBANCE.name, out_qos)
        self.pub_diag = self.create_lifecycle_publisher(DiagnosticArray, contract.DIAGNOSTICS.name, STATUS_QOS)
        self._ready: list[tuple[int, list, list | None]] = []   # released samples not yet processed
        self._inputs = []   # (subscription, part index, topic, decoder), in the sample's order
        for index, topic in enumerate(contract.INPUTS):
            decode = decoder(topic, JointState)
            sub = self.qos.subscription(JointState, topic.name, self._on_input(index, topic.name, decode), in_qos,
                                        raw=True)
            self._inputs.append((sub, index, topic.name, decode))
        for index, topic in enumerate(contract.PRESSURES):
            self.qos.subscription(FluidPressure, topic.name, self._on_pressure(index, decoder(topic, FluidPressure)),
                                  in_qos, raw=True)
        if values["load_sim_observer"].enabled:
            self.load_sim_pairer = StampPairer(4, window, svc.pending_limit)
            self.load_sim_gaps = GapWatch(int(round(svc.max_gap_s * 1e9)))
            self.pub_load_sim = self.qos.publisher(WrenchStamped, contract.LOAD_SIM_FORCE.name, out_qos)
            for index, topic in enumerate(contract.LOAD_SIM):
                cls = JointState if topic.msgtype == contract.JOINT_STATE else FluidPressure
                self.qos.subscription(cls, topic.name, self._on_load_sim(index, decoder(topic, cls)), in_qos, raw=True)
        self._last_input = {t.name: None for t in contract.INPUTS}   # topic -> monotonic time of its last message
        self._feedback_level = DiagnosticStatus.OK
        self._window = (time.monotonic(), 0, 0, 0)
        self._steps: list[int] = []   # stamp steps [ns] between processed samples since the last status
        self._step_ns = int(round(values["detection"].sample_time_s * 1e9))  # not run-time mutable
        self.steady_timer(svc.status_period_s, self._status)

    def on_change(self, values: dict) -> None:
        self._rebuild(values)
        self.pressures.timeout = int(round(values["observer"].pressure_timeout_s * 1e9))

    def _rebuild(self, values: dict) -> None:
        """New model/observer parameters: design first (may reject), then restart the estimators."""
        detector = Detector(DetectorParams(**values))
        load_sim = LoadSimEstimator.from_params(values["load_sim"], values["load_sim_observer"],
                                                values["detection"].sample_time_s)
        if self.detector is not None:
            detector.gaps = self.detector.gaps    # the restart count and the last stamp carry on
        self.detector, self.load_sim = detector, load_sim
        # the message layout that carries the method's inputs, stated in header.frame_id
        self._frame = contract.disturbance_layout(METHOD_INPUTS[values["detection"].method])
        self._fields = [name for _, name, _, _ in contract.DISTURBANCE_LAYOUTS[self._frame]]
        self._out = tuple(Estimate._fields.index(name) for name in self._fields)   # Estimate positions

    def _take(self, index: int, topic: str, decode: MessageDecoder, raw: bytes, now: float) -> None:
        self._last_input[topic] = now
        stamp, (value,) = decode(raw)
        for done, sample in self.pairer.add(stamp, index, value):
            self._ready += self.pressures.add_sample(done, sample, int(now * 1e9))

    def _while_active(self, take):
        """A raw-message callback running ``take(raw)`` only while the node is active: an inactive
        managed node takes nothing.
        """
        def on_message(raw: bytes) -> None:
            if self.active:
                take(raw)
        return on_message

    def _on_input(self, index: int, topic: str, decode: MessageDecoder):
        def on_message(raw: bytes) -> None:
            now = time.monotonic()
            self._take(index, topic, decode, raw, now)
            if self._ready:   # a sample is complete: take what else has arrived, then process them all
                for sub, i, name, dec in self._inputs:
                    for more in drain(sub, self._drain_limit):
                        self._take(i, name, dec, more, now)
                self._process_ready()
        return self._while_active(on_message)

    def _on_pressure(self, index: int, decode: MessageDecoder):
        def on_message(raw: bytes) -> None:
            stamp, (value,) = decode(raw)
            self._ready += self.pressures.add_part(stamp, index, value, int(time.monotonic() * 1e9))
            self._process_ready()
        return self._while_active(on_message)

    def _on_load_sim(self, index: int, decode: MessageDecoder):
        def on_message(raw: bytes) -> None:
            stamp, (value,) = decode(raw)
            for done, sample in self.load_sim_pairer.add(stamp, index, value):
                if self.load_sim_gaps.check(done):
                    self.load_sim.reset()
                self.pub_load_sim.publish(encode_wrench_stamped(done, "load_sim",
                                                                (self.load_sim.step(*sample), 0.0, 0.0, 0.0, 0.0, 0.0)))
        return self._while_active(on_message)

    def _process_ready(self) -> None:
        block, self._ready = self._ready, []
        if len(block) >= FAST_BLOCK and all(p is None for _, _, p in block):
            self._run_block(block)
            return
        for stamp, values, pressures in block:
            self._step(stamp, values, pressures)

    def _step(self, stamp: int, values: list, pressures: list | None) -> None:
        gaps = self.detector.gaps
        if gaps.last is not None:
            self._steps.append(stamp - gaps.last)
        if gaps.check(stamp):  # stale observer state: start again at equilibrium
            self.detector.estimator.reset()
        est = self.detector.estimator.step(*values, *(pressures or (None, None)))
        self.pub_dist.publish(encode_wrench_stamped(stamp, self._frame, [est[i] for i in self._out]))

    def _run_block(self, block: list) -> None:
        """A backlog at once: the vectorised path restarts at gaps as ``_step`` does (``Detector.run``)."""
        stamps = np.array([b[0] for b in block], dtype=np.int64)
        last = self.detector.gaps.last
        self._steps += np.diff(stamps, prepend=stamps[0] if last is None else last)[last is None:].tolist()
        out = self.detector.run(*np.array([b[1] for b in block], dtype=float).T, stamps_ns=stamps, fast=True)
        rows = np.column_stack([out[name] for name in self._fields]).tolist()
        for stamp, row in zip(stamps.tolist(), rows):
            self.pub_dist.publish(encode_wrench_stamped(stamp, self._frame, row))

    def _feedback(self, now_ns: int) -> tuple[int, str]:
        """Pressure-feedback state: (level, text). WARN when configured and its topics are missing:
        with ``on`` always, with ``auto`` once they have been seen (they stopped).
        """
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
        self._ready += self.pressures.flush(int(now * 1e9))   # pressure streams time out without a message
        self._process_ready()
        t0, done0, drop0, gaps0 = self._window
        done, drop, gaps = self.pairer.released, self.pairer.dropped, self.detector.gaps.gaps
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
        publish_status(self, self.pub_diag, "inputs", self.hardware_id, level, message, (
            ("sample rate [Hz]", f"{rate:.1f}"), ("samples", str(done)), ("dropped", str(drop)),
            ("implausible", str(self.pairer.implausible)), ("pending", str(len(self.pairer.pending))),
            ("restarts after gaps", str(self.detector.gaps.gaps)), ("stamp restarts", str(self.pairer.restarts)),
            ("pressure feedback", feedback), ("samples with pressures", str(self.pressures.joined))))
        self.qos.publish_status(self.pub_diag, self.hardware_id)


def main(args=None) -> int:
    return run_node(DetectorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
