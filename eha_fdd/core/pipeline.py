"""samples -> observers -> residuals -> decision, in one implementation.

``Estimator`` is what the detector node runs (observer, disturbance rate,
tracking error); ``Evaluator`` is what the evaluator node runs (windows,
thresholds, latch); ``Detector`` chains them. ``step`` processes one sample;
``run`` processes arrays by the very same ``step`` code, so both modes give
identical numbers (tested bit for bit).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .decision import Decision, JamLatch
from .observers import ObserverDesign, design_observer
from .pairing import GapWatch
from .params import DetectionParams, DetectorParams, EhaParams
from .residuals import FlowMismatch, MovingAverage, RateFilter, StallMonitor, WindowedVariance


class Estimate(NamedTuple):
    disturbance_n: float
    rate_n_per_s: float
    abs_error_m: float
    velocity_m_per_s: float
    load_pressure_pa: float
    flow_mismatch_m_per_s: float
    stall_travel_m: float
    stall_push_n: float


class Estimator:
    """Observer (Sec. 5.1.2-5.1.3), disturbance rate and |reference - position| (Eq. 5.24)."""

    def __init__(self, design: ObserverDesign, detection: DetectionParams, eha: EhaParams):
        self.design = design
        self._phi = tuple(tuple(float(v) for v in row) for row in design.phi)
        self._gamma = tuple(tuple(float(v) for v in row) for row in design.gamma)
        self._h = tuple(float(v) for v in design.h)
        self.rate = RateFilter(detection.rate_cutoff_hz, detection.sample_time_s)
        self.flow = FlowMismatch(eha.pump_displacement_m3_per_rad, eha.piston_area_m2, eha.area_ratio,
                                 eha.capacitance_m3_per_pa, detection.flow_cutoff_hz, detection.flow_leak_time_constant_s,
                                 detection.sample_time_s)
        self.stall = StallMonitor(int(round(detection.stall_lag_s / detection.sample_time_s)),
                                  detection.stall_band_m, detection.stall_follow_ratio,
                                  max(1, int(round(detection.stall_force_window_s / detection.sample_time_s))))
        self.reset()

    def reset(self) -> None:
        """Forget the observer state: the next sample re-initialises it at equilibrium."""
        self._z: list[float] | None = None
        self.rate.reset()
        self.flow.reset()
        self.stall.reset()

    def step(self, torque_n_m: float, position_m: float, speed_rad_per_s: float,
             reference_m: float) -> Estimate:
        z = self._z
        if z is None:
            z = [float(v) for v in self.design.initial_state(torque_n_m, position_m, speed_rad_per_s)]
        # estimate at this sample's instant (from data up to the previous one) ...
        d = sum(hi * zi for hi, zi in zip(self._h, z))
        # z[2] follows the pump's torque balance, i.e. p_a - p_b: its sign says which chamber is loaded
        out = Estimate(d, self.rate.step(d), abs(reference_m - position_m), z[1], z[2],
                       self.flow.step(speed_rad_per_s, position_m, z[2]),
                       *self.stall.step(reference_m, position_m, d))
        # ... then the exact-ZOH update with this sample's inputs held over the step
        self._z = [p0 * z[0] + p1 * z[1] + p2 * z[2] + p3 * z[3] + p4 * z[4]
                   + g0 * torque_n_m + g1 * position_m + g2 * speed_rad_per_s
                   for (p0, p1, p2, p3, p4), (g0, g1, g2) in zip(self._phi, self._gamma)]
        return out


class Evaluation(NamedTuple):
    variance_n2_per_s2: float
    error_mean_m: float
    flow_rms_m_per_s: float
    armed: bool          # warm-up passed and windows full: the decision may raise the flag
    decision: Decision


# What the latch ANDs for each method: (first indicator, its threshold, second indicator, its
# threshold) as batch-output fields (``BATCH_FIELDS``) and ``DetectionParams`` fields.
LATCH_INPUTS = {
    "thesis": ("variance_n2_per_s2", "variance_threshold_n2_per_s2", "error_mean_m", "error_threshold_m"),
    "flow": ("flow_rms_m_per_s", "flow_threshold_m_per_s", "error_mean_m", "error_threshold_m"),
    "stall": ("stall_push_n", "stall_push_threshold_n", "stall_travel_m", "stall_travel_threshold_m"),
}


class Evaluator:
    """Windowed variance of the rate (Eq. 5.26-5.28), RMS flow mismatch, moving average of |e|,
    and the latch on (variance, or flow RMS with ``method: flow``) AND |e|; with ``method: stall``
    on the stall push AND the stall travel (``LATCH_INPUTS``)."""

    def __init__(self, detection: DetectionParams):
        self.latch = JamLatch(0.0, 0.0)
        self.configure(detection)

    def configure(self, detection: DetectionParams) -> None:
        """Apply new thresholds at once; new windows, warm-up or method restart the windows."""
        self.method = detection.method
        _, first, _, second = LATCH_INPUTS[self.method]
        self.latch.detect_threshold = getattr(detection, first)
        self.latch.error_threshold = getattr(detection, second)
        warmup = int(round(detection.warmup_s / detection.sample_time_s))
        windows = (detection.variance_window, detection.error_window, detection.flow_window, warmup,
                   detection.method)
        if getattr(self, "_windows", None) != windows:
            self._windows = windows
            self.variance = WindowedVariance(detection.variance_window)
            self.error = MovingAverage(detection.error_window)
            self.flow_sq = MovingAverage(detection.flow_window)
            self._warmup = warmup
            self._seen = 0

    def restart(self) -> None:
        """Inputs restarted (gap, observer reset): refill windows before deciding again; keep the latch."""
        for window in (self.variance, self.error, self.flow_sq):
            window.reset()
        self._seen = 0

    def step(self, rate_n_per_s: float, abs_error_m: float, flow_mismatch_m_per_s: float = 0.0,
             stall_travel_m: float = 0.0, stall_push_n: float = 0.0) -> Evaluation:
        var = self.variance.step(rate_n_per_s)
        err = self.error.step(abs_error_m)
        flow = math.sqrt(self.flow_sq.step(flow_mismatch_m_per_s * flow_mismatch_m_per_s))
        self._seen += 1
        warm = self._seen > self._warmup
        if self.method == "stall":  # per-sample evidence: no window to fill
            return Evaluation(var, err, flow, warm, self.latch.step(stall_push_n, stall_travel_m, warm))
        first, window = (flow, self.flow_sq) if self.method == "flow" else (var, self.variance)
        armed = warm and window.full and self.error.full
        return Evaluation(var, err, flow, armed, self.latch.step(first, err, armed))


def jam_margin(out: dict[str, np.ndarray], detection: DetectionParams) -> float:
    """How close a batch run (``Detector.run`` output) came to the jam flag: the maximum over
    armed samples of the smaller of the two indicator/threshold ratios the latch ANDs. The latch
    needs both at once, so the margin is >= 1 exactly when the flag rises (nan never counts);
    -inf if never armed."""
    first, first_tau, second, second_tau = LATCH_INPUTS[detection.method]
    ratio = np.minimum(out[first] / getattr(detection, first_tau), out[second] / getattr(detection, second_tau))
    return float(np.max(ratio[out["armed"] & ~np.isnan(ratio)], initial=-np.inf))


class Output(NamedTuple):
    estimate: Estimate
    evaluation: Evaluation


BATCH_FIELDS = ("disturbance_n", "rate_n_per_s", "abs_error_m", "velocity_m_per_s",
                "load_pressure_pa", "flow_mismatch_m_per_s", "stall_travel_m", "stall_push_n",
                "variance_n2_per_s2", "error_mean_m",
                "flow_rms_m_per_s", "armed", "detect", "confirm", "jam")


class Detector:
    """The whole method of Chapter 5 for one actuator."""

    def __init__(self, params: DetectorParams):
        self.params = params
        design = design_observer(params.eha, params.observer, params.detection.sample_time_s)
        self.estimator = Estimator(design, params.detection, params.eha)
        self.evaluator = Evaluator(params.detection)
        self.gaps = GapWatch(int(round(params.service.max_gap_s * 1e9)))

    def reset(self) -> None:
        """Back to the freshly built state, latch included."""
        self.estimator.reset()
        self.evaluator.restart()
        self.evaluator.latch.reset()

    def step(self, torque_n_m: float, position_m: float, speed_rad_per_s: float,
             reference_m: float) -> Output:
        est = self.estimator.step(torque_n_m, position_m, speed_rad_per_s, reference_m)
        return Output(est, self.evaluator.step(est.rate_n_per_s, est.abs_error_m, est.flow_mismatch_m_per_s,
                                               est.stall_travel_m, est.stall_push_n))

    def run(self, torque_n_m, position_m, speed_rad_per_s, reference_m, stamps_ns=None) -> dict[str, np.ndarray]:
        """Batch form: arrays in, a dict of arrays (``BATCH_FIELDS``) out, continuing from the
        current state. ``jam_index`` is the first sample with the flag raised, or -1. With
        ``stamps_ns``, a gap longer than ``service.max_gap_s`` restarts observer and windows
        (``pairing.GapWatch``), as the live nodes do."""
        cols = [np.asarray(a, dtype=float) for a in (torque_n_m, position_m, speed_rad_per_s, reference_m)]
        n = len(cols[0])
        if any(len(c) != n for c in cols):
            raise ValueError("run(): input arrays differ in length")
        rows = [None] * n
        est_step, eval_step = self.estimator.step, self.evaluator.step
        stamps = None if stamps_ns is None else np.asarray(stamps_ns, dtype=np.int64).tolist()
        for k, (u, y, w, r) in enumerate(zip(*(c.tolist() for c in cols))):
            if stamps is not None and self.gaps.check(stamps[k]):
                self.estimator.reset()
                self.evaluator.restart()
            e = est_step(u, y, w, r)
            v = eval_step(e.rate_n_per_s, e.abs_error_m, e.flow_mismatch_m_per_s, e.stall_travel_m, e.stall_push_n)
            rows[k] = (*e, v.variance_n2_per_s2, v.error_mean_m, v.flow_rms_m_per_s, v.armed, *v.decision)
        table = np.array(rows, dtype=float).reshape(n, len(BATCH_FIELDS))
        out = {name: table[:, i] for i, name in enumerate(BATCH_FIELDS)}
        for name in ("armed", "detect", "confirm", "jam"):
            out[name] = out[name].astype(bool)
        hits = np.flatnonzero(out["jam"])
        out["jam_index"] = int(hits[0]) if hits.size else -1
        return out
