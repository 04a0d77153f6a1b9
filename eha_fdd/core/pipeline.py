"""samples -> observers -> residuals -> decision, in one implementation.

``Estimator`` is what the detector node runs (observer, disturbance rate,
tracking error); ``Evaluator`` is what the evaluator node runs (windows,
thresholds, latch); ``Detector`` chains them. ``step`` processes one sample;
``run`` processes arrays by the very same ``step`` code, so both modes give
identical numbers (tested bit for bit). ``run(fast=True)`` solves the same
recursions array-wise (``core.batch``), but takes each rule -- gap restarts, first-sample
start-ups, arming, the latch, the jam index -- from the very methods ``step`` calls, so
the two paths cannot decide by different rules.
"""
from __future__ import annotations

import functools
import math
import operator
from typing import NamedTuple

import numpy as np

from .decision import Decision, JamLatch, jam_index
from .observers import (FeedbackDesign, ObserverDesign, design_load_sim_observer, design_observer,
                        design_pressure_observer)
from .pairing import GapWatch
from .params import DetectionParams, DetectorParams, EhaParams, LoadSimObserverParams, LoadSimParams, ObserverParams
from .residuals import (Cusum, FlowMismatch, LoadSpring, MovingAverage, PushScale, RateFilter, StallMonitor,
                        WindowedVariance)


class Estimate(NamedTuple):
    """One sample's estimates (``Estimator.step``); the same names are ``Detector.run`` fields."""

    disturbance_n: float
    rate_n_per_s: float
    abs_error_m: float
    velocity_m_per_s: float
    load_pressure_pa: float
    flow_mismatch_m_per_s: float
    stall_travel_m: float
    stall_push_n: float
    demand_push_n: float
    demand_push_long_n: float
    demand_push_short_n: float
    demand_push_scaled: float   # the scaled demand push, in units of PushScale (1)


class CusumSpec(NamedTuple):
    """One of method cusum's CUSUMs: where its evidence, its parameters and its output are named."""

    push: str        # Estimate field of its demand push [N; the scaled one: 1]
    window: str      # DetectionParams field of the push's span [s]
    drift: str       # ... of its drift nu [N; 1]
    g: str           # Evaluation and batch-output field of the CUSUM [N*s; s]
    threshold: str   # DetectionParams field of its threshold h [N*s; s]


# Method cusum's CUSUMs of the demand push over its spans, ORed by the latch, each threshold for
# its share of the target false-alarm rate (studies.false_alarms.share_hours): a span of its own
# (not method stall's force window) for rigid locks, a long span for those that build force slower
# (compliant, slipping), a short one for the first tens of ms, and the short span's push in units of the
# recent force variation (``PushScale``: a lock slipping under a quiet load; the spans and drifts:
# DetectionParams). The last one's push is the scaled one (``Estimator.stall_step``).
CUSUMS = (
    CusumSpec("demand_push_n", "cusum_window_s", "cusum_drift_n", "cusum_n_s", "cusum_threshold_n_s"),
    CusumSpec("demand_push_long_n", "cusum_long_window_s", "cusum_long_drift_n", "cusum_long_n_s",
              "cusum_long_threshold_n_s"),
    CusumSpec("demand_push_short_n", "cusum_short_window_s", "cusum_short_drift_n", "cusum_short_n_s",
              "cusum_short_threshold_n_s"),
    CusumSpec("demand_push_scaled", "cusum_scaled_window_s", "cusum_scaled_drift", "cusum_scaled_s",
              "cusum_scaled_threshold_s"),
)


def _samples(span_s: float, detection: DetectionParams) -> int:
    """A span [s] in whole samples, at least one."""
    return max(1, int(round(span_s / detection.sample_time_s)))


def _matrix(a) -> tuple:
    return tuple(tuple(float(v) for v in row) for row in a)


class Estimator:
    """Observer (Sec. 5.1.2-5.1.3), disturbance rate and |reference - position| (Eq. 5.24).

    With a ``pressure`` design (``observers.design_pressure_observer``) a sample that carries
    both chamber pressures is estimated with pressure feedback, one without them (None or NaN)
    with the sensorless ``design``. Only one observer runs at a time; the one taking over
    starts from the other's estimate (position, velocity, disturbance, and the last measured
    load pressure), so a switch moves the disturbance estimate by no step.

    Parameters
    ----------
    design : ObserverDesign
        The sensorless observer (``observers.design_observer``).
    detection : DetectionParams
        Sample time, rate and flow filters, stall monitor settings.
    eha : EhaParams
        Areas, pump displacement and capacitance of the flow mismatch.
    pressure : FeedbackDesign, optional
        The pressure-feedback observer; without it pressures are ignored.

    Attributes
    ----------
    pressure_feedback : bool
        Whether the pressure-feedback observer made the last estimate.
    last_state : list of float or None
        Its state at that sample, before the update: ``design.model.states`` + the
        disturbance variable, or ``pressure.states``.

    """

    def __init__(self, design: ObserverDesign, detection: DetectionParams, eha: EhaParams,
                 pressure: FeedbackDesign | None = None):
        self.design = design
        self.pressure = pressure
        self._phi, self._gamma = _matrix(design.phi), _matrix(design.gamma)
        self._h = tuple(float(v) for v in design.h)
        if pressure is not None:
            self._pphi, self._pgamma = _matrix(pressure.phi), _matrix(pressure.gamma)
        self._a = eha.area_ratio
        self.rate = RateFilter(detection.rate_cutoff_hz, detection.sample_time_s)
        self.flow = FlowMismatch(eha.pump_displacement_m3_per_rad, eha.piston_area_m2, eha.area_ratio,
                                 eha.capacitance_m3_per_pa, detection.flow_cutoff_hz,
                                 detection.flow_leak_time_constant_s, detection.sample_time_s)
        self.stall = StallMonitor(int(round(detection.stall_lag_s / detection.sample_time_s)),
                                  detection.stall_band_m, detection.stall_follow_ratio,
                                  _samples(detection.stall_force_window_s, detection), detection.cusum_demand_m,
                                  tuple(_samples(getattr(detection, c.window), detection) for c in CUSUMS),
                                  detection.demand_push_stiffness_n_per_m)
        self.scale = PushScale(_samples(detection.cusum_scaled_window_s, detection),
                               _samples(detection.cusum_scale_window_s, detection), detection.cusum_scale_floor_n)
        self.spring = (LoadSpring(detection.load_stiffness_n_per_m, detection.load_lag_s, detection.sample_time_s)
                       if detection.load_stiffness_n_per_m else None)
        self._area = eha.piston_area_m2
        self.reset()

    def reset(self) -> None:
        """Forget the observer state: the next sample re-initialises it at equilibrium."""
        self._z: list[float] | None = None
        self._zp: list[float] | None = None
        self._p_l = math.nan
        self.pressure_feedback = False
        self.last_state: list[float] | None = None
        self.rate.reset()
        self.flow.reset()
        self.stall.reset()
        self.scale.reset()
        if self.spring:
            self.spring.reset()

    def stall_step(self, reference_m: float, position_m: float, disturbance_n: float) -> tuple[float, ...]:
        """``StallMonitor.step``'s travel, push and demand pushes, the last (``CUSUMS``' scaled one) in units
        of ``PushScale`` [m, N, N..., 1]; with a load spring, of the disturbance less its force (``LoadSpring``).
        """
        if self.spring:
            disturbance_n = disturbance_n - self.spring.step(position_m)
        *out, last = self.stall.step(reference_m, position_m, disturbance_n)
        return (*out, last / self.scale.step(disturbance_n))

    def stall_run(self, reference: np.ndarray, position: np.ndarray, disturbance: np.ndarray) -> list[np.ndarray]:
        """``stall_step`` over consecutive samples (``StallMonitor.run``, ``PushScale.run``, ``LoadSpring.run``)."""
        if self.spring:
            disturbance = disturbance - self.spring.run(position)
        *out, last = self.stall.run(reference, position, disturbance)
        return [*out, last / self.scale.run(disturbance)]

    def step(self, torque_n_m: float, position_m: float, speed_rad_per_s: float,
             reference_m: float, pressure_a_pa: float | None = None, pressure_b_pa: float | None = None) -> Estimate:
        """Estimate at one sample, then advance the observer over the sample time.

        Parameters
        ----------
        torque_n_m : float
            Motor torque command u_M [N*m], held over the sample.
        position_m : float
            Measured rod position [m].
        speed_rad_per_s : float
            Measured motor speed [rad/s].
        reference_m : float
            Position reference [m].
        pressure_a_pa, pressure_b_pa : float, optional
            Chamber pressures [Pa]; with both finite and a ``pressure`` design, that observer runs.

        Returns
        -------
        Estimate
            Disturbance [N] (positive opposing extension), its rate [N/s], |e| [m], velocity [m/s],
            load pressure [Pa], flow mismatch [m/s], stall travel [m], push [N], the demand pushes of
            ``CUSUMS`` [N; the last, scaled: 1].

        """
        if (self.pressure is not None and pressure_a_pa is not None and pressure_b_pa is not None
                and math.isfinite(pressure_a_pa) and math.isfinite(pressure_b_pa)):
            return self._step_pressure(position_m, speed_rad_per_s, reference_m, pressure_a_pa, pressure_b_pa)
        z = self.sensorless_state(torque_n_m, position_m, speed_rad_per_s)
        # estimate at this sample's instant (from data up to the previous one) ...
        d = sum(hi * zi for hi, zi in zip(self._h, z))     # d_hat = h . z; thesis structure: Eq. 5.18 solved for d_hat
        # z[2] follows the pump's torque balance, i.e. p_a - p_b: its sign says which chamber is loaded
        out = Estimate(d, self.rate.step(d), abs(reference_m - position_m), z[1], z[2],   # |e|, Eq. 5.24
                       self.flow.step(speed_rad_per_s, position_m, z[2]),
                       *self.stall_step(reference_m, position_m, d))
        # ... then the exact-ZOH update with this sample's inputs held over the step:
        # z[k+1] = phi z[k] + gamma w[k], the Sec. 5.1.2 observer with Eq. 5.19 (or the augmented one)
        self.sensorless_advance(z, [p0 * z[0] + p1 * z[1] + p2 * z[2] + p3 * z[3] + p4 * z[4]
                                    + g0 * torque_n_m + g1 * position_m + g2 * speed_rad_per_s
                                    for (p0, p1, p2, p3, p4), (g0, g1, g2) in zip(self._phi, self._gamma)])
        return out

    def sensorless_state(self, torque_n_m: float, position_m: float, speed_rad_per_s: float) -> list[float]:
        """The sensorless observer's state at this sample, before its update.

        The observer's one start-up rule, for ``step`` and the fast path alike: at its first
        sample (after ``reset``) it starts at equilibrium (``ObserverDesign.initial_state``), so
        a recording that starts under load has no 10 kN transient; taking over from the
        pressure-feedback observer it starts from that one's estimate, so the switch is smooth.

        Parameters
        ----------
        torque_n_m, position_m, speed_rad_per_s : float
            This sample's inputs [N*m, m, rad/s] (used only when starting).

        Returns
        -------
        list of float, length 5
            z, in ``design``'s state order.

        """
        z = self._z
        if z is None:
            zp = self._zp
            if zp is None or not math.isfinite(self._p_l):
                z = [float(v) for v in self.design.initial_state(torque_n_m, position_m, speed_rad_per_s)]
            else:   # take over from the pressure-feedback observer
                z = [zp[0], zp[1], self._p_l, speed_rad_per_s, 0.0]
                h = self._h
                z[4] = (zp[2] - sum(hi * zi for hi, zi in zip(h[:4], z[:4]))) / h[4]
            self._z, self._zp = z, None
        return z

    def sensorless_advance(self, z_last: list[float], z_next: list[float]) -> None:
        """Record that the sensorless observer estimated up to a sample, as ``step`` leaves it.

        Parameters
        ----------
        z_last : list of float, length 5
            Its state at that sample, before the update (becomes ``last_state``).
        z_next : list of float, length 5
            Its state after the update: where the next sample continues.

        """
        self.pressure_feedback = False
        self.last_state = z_last
        self._z = z_next

    def _step_pressure(self, position_m: float, speed_rad_per_s: float, reference_m: float,
                       pressure_a_pa: float, pressure_b_pa: float) -> Estimate:
        p_l = pressure_a_pa - self._a * pressure_b_pa    # the model's load pressure (piston force / A_p)
        zp = self._zp
        if zp is None:
            z = self._z
            zp = ([position_m, 0.0, self._area * p_l, 0.0] if z is None
                  else [z[0], z[1], sum(hi * zi for hi, zi in zip(self._h, z)), 0.0])
            self._z = None
        self._p_l = p_l
        self.pressure_feedback = True
        self.last_state = zp
        d = zp[2]
        dp = pressure_a_pa - pressure_b_pa
        out = Estimate(d, self.rate.step(d), abs(reference_m - position_m), zp[1], dp,
                       self.flow.step(speed_rad_per_s, position_m, dp), *self.stall_step(reference_m, position_m, d))
        self._zp = [p0 * zp[0] + p1 * zp[1] + p2 * zp[2] + p3 * zp[3] + g0 * p_l + g1 * position_m
                    for (p0, p1, p2, p3), (g0, g1) in zip(self._pphi, self._pgamma)]
        return out


def make_estimator(eha: EhaParams, observer: ObserverParams, detection: DetectionParams) -> Estimator:
    """The configured Estimator: with the pressure-feedback observer unless ``pressure_feedback: off``.

    Parameters
    ----------
    eha : EhaParams
        The EHA's physical parameters (SI).
    observer : ObserverParams
        Poles and the pressure-feedback choice.
    detection : DetectionParams
        Sample time, filters and windows of the residuals.

    Returns
    -------
    Estimator

    """
    t = detection.sample_time_s
    pressure = None if observer.pressure_feedback == "off" else design_pressure_observer(eha, observer, t)
    return Estimator(design_observer(eha, observer, t), detection, eha, pressure)


class LoadSimEstimator:
    """The load simulator's observer (``observers.design_load_sim_observer``) on its measured
    signals: estimated force on its rod, positive opposing its extension -- on the bench the
    spring force the load cell measures.

    Parameters
    ----------
    design : FeedbackDesign
        ``observers.design_load_sim_observer``'s design.
    load_sim : LoadSimParams
        Its areas.
    p : LoadSimObserverParams
        Its valve's full-scale voltage.

    """

    def __init__(self, design: FeedbackDesign, load_sim: LoadSimParams, p: LoadSimObserverParams):
        self.design = design
        self._phi, self._gamma = _matrix(design.phi), _matrix(design.gamma)
        self._ratio = load_sim.rod_area_m2 / load_sim.piston_area_m2
        self._area = load_sim.piston_area_m2
        self._volts = p.valve_full_scale_v
        self.reset()

    @classmethod
    def from_params(cls, load_sim: LoadSimParams, p: LoadSimObserverParams, sample_time_s: float):
        return cls(design_load_sim_observer(load_sim, p, sample_time_s), load_sim, p)

    def reset(self) -> None:
        self._z: list[float] | None = None
        self.last_state: list[float] | None = None

    def step(self, valve_command: float, position_m: float, pressure_a_pa: float, pressure_b_pa: float) -> float:
        """Estimate the force at one sample, then advance the observer.

        Parameters
        ----------
        valve_command : float
            Normalised -1..1.
        position_m : float
            Along the EHA's axis [m] (the contract's load_sim/position; its extension is the opposite).
        pressure_a_pa, pressure_b_pa : float
            Chamber pressures [Pa].

        Returns
        -------
        float
            Force on the rod [N], positive opposing its extension.

        """
        u, ext = valve_command * self._volts, -position_m
        p_l = pressure_a_pa - self._ratio * pressure_b_pa
        z = self._z
        if z is None:   # at rest: the force balance gives the disturbance
            z = [ext, 0.0, p_l, u, self._area * p_l]
        self.last_state = z
        self._z = [sum(pi * zi for pi, zi in zip(row, z)) + g0 * u + g1 * ext + g2 * p_l
                   for row, (g0, g1, g2) in zip(self._phi, self._gamma)]
        return z[4]


class Evaluation(NamedTuple):
    """One sample's indicators and decision (``Evaluator.step``)."""

    variance_n2_per_s2: float
    error_mean_m: float
    flow_rms_m_per_s: float
    cusum_n_s: float     # CUSUM of the demand push (0 until the warm-up is over)
    cusum_long_n_s: float   # CUSUM of the long demand push (likewise)
    cusum_short_n_s: float  # CUSUM of the short demand push (likewise)
    cusum_scaled_s: float   # CUSUM of the scaled demand push [s] (likewise)
    armed: bool          # warm-up passed and windows full: the decision may raise the flag
    decision: Decision


# The Estimate fields each method's evaluation needs (what a transport to the evaluator must carry).
METHOD_INPUTS = {
    "thesis": ("rate_n_per_s", "abs_error_m"),
    "flow": ("flow_mismatch_m_per_s", "abs_error_m"),
    "stall": ("stall_travel_m", "stall_push_n"),
    "cusum": tuple(c.push for c in CUSUMS),
    "scaled": (CUSUMS[-1].push,),
    "stall_or_scaled": ("stall_travel_m", "stall_push_n", CUSUMS[-1].push),
}

# the Estimate fields ``Evaluator.step`` takes, in its argument order
EVALUATOR_INPUTS = ("rate_n_per_s", "abs_error_m", "flow_mismatch_m_per_s", "stall_travel_m", "stall_push_n",
                    *(c.push for c in CUSUMS))

# The latch's tests for each method: (indicator, its threshold) pairs as batch-output fields
# (``BATCH_FIELDS``) and ``DetectionParams`` fields; the first is ``Decision.detect``, the rest
# ``confirm``.
LATCH_INPUTS = {
    "thesis": (("variance_n2_per_s2", "variance_threshold_n2_per_s2"), ("error_mean_m", "error_threshold_m")),
    "flow": (("flow_rms_m_per_s", "flow_threshold_m_per_s"), ("error_mean_m", "error_threshold_m")),
    "stall": (("stall_push_n", "stall_push_threshold_n"), ("stall_travel_m", "stall_travel_threshold_m")),
    "cusum": tuple((c.g, c.threshold) for c in CUSUMS),
    # cusum's scaled CUSUM alone: the one whose push is in units of the recent force variation, so
    # larger load dynamics than the bench's raise its scale with its push (README, Beyond the bench's spread)
    "scaled": ((CUSUMS[-1].g, CUSUMS[-1].threshold),),
    # stall's kinematic AND force test, or the scaled CUSUM alone (its push less a stiffness's force for the rod's
    # move): stall's every flag, and the locks that give, which stall re-anchors on
    "stall_or_scaled": (("stall_push_n", "stall_push_threshold_n"), ("stall_travel_m", "stall_travel_threshold_m"),
                        (CUSUMS[-1].g, CUSUMS[-1].threshold)),
}
# methods whose latch ORs its tests: the CUSUMs, each with its threshold for its share of the
# target false-alarm rate, so together they are at most the target's (the union bound)
LATCH_EITHER = frozenset({"cusum"})
# methods whose last tests each raise the flag alone, ORed with the rule over the others: how many
LATCH_ALONE = {"stall_or_scaled": 1}


# an Estimate's values ``Evaluator.step`` takes, in its argument order
_evaluated = operator.itemgetter(*(Estimate._fields.index(name) for name in EVALUATOR_INPUTS))

# the indicators ``Evaluator.latch_inputs`` picks from, in its argument order
INDICATORS = ("variance_n2_per_s2", "error_mean_m", "flow_rms_m_per_s", "stall_travel_m", "stall_push_n",
              *(c.g for c in CUSUMS))


class Evaluator:
    """Windowed variance of the rate (Eq. 5.26-5.28), RMS flow mismatch, moving average of |e|,
    the CUSUMs of the demand pushes (``CUSUMS``), and the latch on (variance, or flow RMS with
    ``method: flow``) AND |e|; with ``method: stall`` on the stall push AND the stall travel; with
    ``method: cusum`` on any of the CUSUMs (``LATCH_INPUTS``, ``LATCH_EITHER``); with ``method:
    stall_or_scaled`` on stall's two, or the scaled CUSUM alone (``LATCH_ALONE``).

    Parameters
    ----------
    detection : DetectionParams
        Windows, warm-up, method and thresholds.

    Attributes
    ----------
    variance, error, flow_sq : WindowedVariance, MovingAverage, MovingAverage
        The windows of the rate, of |e| and of the squared flow mismatch.
    cusums : list of Cusum
        One per ``CUSUMS``, fed with its demand push once the warm-up is over.
    latch : JamLatch

    """

    def __init__(self, detection: DetectionParams):
        self.latch = JamLatch(())
        self.cusums = [Cusum(getattr(detection, c.drift), detection.sample_time_s) for c in CUSUMS]
        self.configure(detection)

    def configure(self, detection: DetectionParams) -> None:
        """Apply new thresholds at once; new windows, warm-up or method restart the windows.

        Parameters
        ----------
        detection : DetectionParams
            The new detection section.

        """
        self.method = detection.method
        tests = LATCH_INPUTS[self.method]
        self.latch.thresholds = tuple(getattr(detection, tau) for _, tau in tests)
        self.latch.either = self.method in LATCH_EITHER
        self.latch.alone = LATCH_ALONE.get(self.method, 0)
        for cusum, c in zip(self.cusums, CUSUMS):
            cusum.drift = getattr(detection, c.drift)
        picked = [INDICATORS.index(name) for name, _ in tests]
        # (itemgetter of one index gives the item, not a 1-tuple: a method of one test)
        self._pick = operator.itemgetter(*picked) if len(picked) > 1 else (lambda values, i=picked[0]: (values[i],))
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
            for cusum in self.cusums:
                cusum.reset()

    def restart(self) -> None:
        """Inputs restarted (gap, observer reset): refill windows before deciding again; keep the latch."""
        for window in (self.variance, self.error, self.flow_sq, *self.cusums):
            window.reset()
        self._seen = 0

    def count(self, n: int) -> np.ndarray:
        """Count ``n`` more samples since the restart, as ``step`` counts one (the fast path).

        Parameters
        ----------
        n : int
            Samples to count.

        Returns
        -------
        ndarray of int, shape (n,)
            Each sample's count since the restart, 1-based: what ``arm`` takes as ``seen``.

        """
        seen = self._seen + np.arange(1, n + 1)
        self._seen += n
        return seen

    def warm(self, seen):
        """Whether the warm-up (the observer's start-up transient) is over at these samples:
        the CUSUMs are fed from there on.

        Parameters
        ----------
        seen : int or ndarray of int, shape (N,)
            Samples since the restart, this one included.

        Returns
        -------
        bool or ndarray of bool, shape (N,)

        """
        return seen > self._warmup

    def arm(self, seen, variance_count, error_count, flow_count):
        """The arming rule: may the decision raise the flag at these samples?

        Not before the warm-up is over (``warm``) and, except with ``method: stall`` or
        ``cusum`` (per-sample evidence, no window to fill), not before the method's two
        windows are full: no jam on a partial window, whatever it says.

        Parameters
        ----------
        seen : int or ndarray of int, shape (N,)
            Samples since the restart, this one included.
        variance_count, error_count, flow_count : int or ndarray, shape (N,)
            Values in each window after this sample (``count``).

        Returns
        -------
        bool or ndarray of bool, shape (N,)

        """
        warm = self.warm(seen)
        if self.method in ("stall", "cusum", "scaled", "stall_or_scaled"):
            return warm
        first = flow_count >= self.flow_sq.n if self.method == "flow" else variance_count >= self.variance.n
        return warm & first & (error_count >= self.error.n)

    def latch_inputs(self, *indicators) -> tuple:
        """The indicators the latch takes for the method, as ``LATCH_INPUTS`` names them.

        Parameters
        ----------
        *indicators : float or ndarray, shape (N,)
            ``INDICATORS``, in that order [(N/s)^2, m, m/s, m, N, then N*s per CUSUM].

        Returns
        -------
        tuple of float or ndarray, shape (N,)
            ``JamLatch``'s ``indicators``.

        """
        return self._pick(indicators)

    def step(self, rate_n_per_s: float, abs_error_m: float, flow_mismatch_m_per_s: float = 0.0,
             stall_travel_m: float = 0.0, stall_push_n: float = 0.0, *demand_pushes_n: float) -> Evaluation:
        """Add one sample's residuals to the windows and decide.

        Parameters
        ----------
        rate_n_per_s : float
            Disturbance rate [N/s].
        abs_error_m : float
            |e| [m].
        flow_mismatch_m_per_s, stall_travel_m, stall_push_n : float, optional
            The ``flow`` and ``stall`` methods' residuals [m/s, m, N].
        *demand_pushes_n : float, optional
            Method cusum's demand pushes, one per ``CUSUMS`` [N] (missing ones: 0).

        Returns
        -------
        Evaluation

        """
        var = self.variance.step(rate_n_per_s)   # sigma over the last n rates, Eq. 5.21-5.23 by Eq. 5.26-5.28
        err = self.error.step(abs_error_m)       # x_bar|e|, the moving average of Eq. 5.25
        flow = math.sqrt(self.flow_sq.step(flow_mismatch_m_per_s * flow_mismatch_m_per_s))
        self._seen += 1
        cusums = self.cusums
        if len(demand_pushes_n) < len(cusums):
            demand_pushes_n += (0.0,) * (len(cusums) - len(demand_pushes_n))
        g = list(map(Cusum.step, cusums, demand_pushes_n)) if self.warm(self._seen) else [c.g for c in cusums]
        armed = self.arm(self._seen, self.variance.count, self.error.count, self.flow_sq.count)
        tests = self._pick((var, err, flow, stall_travel_m, stall_push_n, *g))
        return Evaluation(var, err, flow, *g, armed, self.latch.step(tests, armed))


def latch_ratio(out: dict[str, np.ndarray], detection: DetectionParams) -> np.ndarray:
    """Per sample, how close the latch is to the flag: the smallest of its indicator/threshold
    ratios where it ANDs them, the largest where it ORs them (``LATCH_EITHER``), and the largest of
    that and the ratios of tests deciding alone (``LATCH_ALONE``); >= 1 where the latch's rule
    passes. Scaling every threshold by c moves the flag to where this reaches c.

    Parameters
    ----------
    out : dict of ndarray, each shape (N,), or of float
        ``Detector.run``'s output, or one sample's indicators by their ``LATCH_INPUTS`` names.
    detection : DetectionParams
        The method and thresholds it ran with.

    Returns
    -------
    ndarray, shape (N,), or float
        nan where an indicator is nan.

    """
    pick = np.fmax if detection.method in LATCH_EITHER else np.minimum   # fmax: a nan indicator never decides
    tests = LATCH_INPUTS[detection.method]
    cut = len(tests) - LATCH_ALONE.get(detection.method, 0)
    with np.errstate(invalid="ignore"):
        ratios = [out[name] / getattr(detection, tau) for name, tau in tests]
        return functools.reduce(np.fmax, ratios[cut:], functools.reduce(pick, ratios[:cut]))


def jam_margin(out: dict[str, np.ndarray], detection: DetectionParams) -> float:
    """How close a batch run came to the jam flag.

    The maximum over armed samples of ``latch_ratio``: >= 1 exactly when the flag rises (nan
    never counts).

    Parameters
    ----------
    out : dict of ndarray, each shape (N,)
        ``Detector.run``'s output.
    detection : DetectionParams
        The method and thresholds it ran with.

    Returns
    -------
    float
        The margin (1: at threshold), -inf if never armed.

    """
    ratio = latch_ratio(out, detection)
    return float(np.max(ratio[out["armed"] & ~np.isnan(ratio)], initial=-np.inf))


class Output(NamedTuple):
    """``Detector.step``'s result."""

    estimate: Estimate
    evaluation: Evaluation


# a sample's estimate, indicators and decision, in the order ``step`` gives them
BATCH_FIELDS = (*Estimate._fields, *Evaluation._fields[:-1], *Decision._fields)


class Detector:
    """The whole method of Chapter 5 for one actuator.

    Parameters
    ----------
    params : DetectorParams

    Attributes
    ----------
    estimator : Estimator
    evaluator : Evaluator
    gaps : GapWatch
        Watches the stamps ``run`` is given (``service.max_gap_s``).

    """

    def __init__(self, params: DetectorParams):
        self.params = params
        self.estimator = make_estimator(params.eha, params.observer, params.detection)
        self.evaluator = Evaluator(params.detection)
        self.gaps = GapWatch(int(round(params.service.max_gap_s * 1e9)))

    def reset(self) -> None:
        """Back to the freshly built state, latch included."""
        self.restart()
        self.evaluator.latch.reset()

    def restart(self) -> None:
        """After a stamp gap: observer and windows start again; the latch holds."""
        self.estimator.reset()
        self.evaluator.restart()

    def step(self, torque_n_m: float, position_m: float, speed_rad_per_s: float,
             reference_m: float, pressure_a_pa: float | None = None, pressure_b_pa: float | None = None) -> Output:
        """One sample through estimator and evaluator (stamps and gaps are the caller's).

        Parameters
        ----------
        torque_n_m, position_m, speed_rad_per_s, reference_m : float
            [N*m, m, rad/s, m], as ``Estimator.step``.
        pressure_a_pa, pressure_b_pa : float, optional
            Chamber pressures [Pa].

        Returns
        -------
        Output

        """
        est = self.estimator.step(torque_n_m, position_m, speed_rad_per_s, reference_m, pressure_a_pa, pressure_b_pa)
        return Output(est, self.evaluator.step(*_evaluated(est)))

    def run(self, torque_n_m, position_m, speed_rad_per_s, reference_m, stamps_ns=None,
            pressure_a_pa=None, pressure_b_pa=None, fast: bool = False) -> dict[str, np.ndarray]:
        """Batch form: ``step`` over arrays, continuing from the current state.

        With ``stamps_ns``, consecutive stamps more than ``service.max_gap_s`` apart, either
        way, restart observer and windows (``GapWatch``), as the live nodes do. Chamber
        pressures (NaN where absent) are used as ``step`` uses them.

        Parameters
        ----------
        torque_n_m, position_m, speed_rad_per_s, reference_m : array_like, shape (N,)
            [N*m, m, rad/s, m].
        stamps_ns : array_like of int, shape (N,), optional
            Sample stamps [ns].
        pressure_a_pa, pressure_b_pa : array_like, shape (N,), optional
            Chamber pressures [Pa].
        fast : bool
            The vectorised path (``core.batch``, ~13x faster, equal to ``step()`` within
            ``batch.FAST_RTOL`` of each output's peak, same decisions, not bit for bit);
            sensorless only: with pressures the exact loop runs.

        Returns
        -------
        dict
            ``BATCH_FIELDS`` as ndarrays of shape (N,) (float, or bool for armed, detect,
            confirm, jam), ``pressure_feedback`` (bool, shape (N,)), and ``jam_index`` (int:
            the first sample with the flag raised, or -1).

        """
        cols = [np.asarray(a, dtype=float) for a in (torque_n_m, position_m, speed_rad_per_s, reference_m)]
        n = len(cols[0])
        pressures = [np.asarray(a, dtype=float).tolist() if a is not None else [None] * n
                     for a in (pressure_a_pa, pressure_b_pa)]
        if any(len(c) != n for c in cols + pressures):
            raise ValueError("run(): input arrays differ in length")
        if fast and pressure_a_pa is None and pressure_b_pa is None:
            from .batch import run_fast  # batch builds on this module's classes
            return run_fast(self, cols, stamps_ns, BATCH_FIELDS)
        rows = [None] * n
        est_step, eval_step = self.estimator.step, self.evaluator.step
        stamps = None if stamps_ns is None else np.asarray(stamps_ns, dtype=np.int64).tolist()
        fed = [False] * n
        evaluated = _evaluated
        for k, (u, y, w, r, pa, pb) in enumerate(zip(*(c.tolist() for c in cols), *pressures)):
            if stamps is not None and self.gaps.check(stamps[k]):
                self.restart()
            e = est_step(u, y, w, r, pa, pb)
            fed[k] = self.estimator.pressure_feedback
            v = eval_step(*evaluated(e))
            rows[k] = (*e, *v[:-1], *v.decision)     # BATCH_FIELDS' order
        table = np.array(rows, dtype=float).reshape(n, len(BATCH_FIELDS))
        out = {name: table[:, i] for i, name in enumerate(BATCH_FIELDS)}
        for name in ("armed", "detect", "confirm", "jam"):
            out[name] = out[name].astype(bool)
        out["pressure_feedback"] = np.array(fed, dtype=bool)
        out["jam_index"] = jam_index(out["jam"])
        return out
