"""Which motor inertia, torque scale and load spring explain nominal recordings best: checks of the model.

A drive unlike the model (a motor and pump of another inertia, a torque command off scale) makes the
disturbance estimate follow the motor's acceleration, and methods cusum and scaled then false-alarm on
fast moves (README, Drives and loads unlike the model). On free runs the estimate's fast variation is
least at the drive's own inertia: 2 Hz high-passed, on 10 free bench runs, its RMS is 219 N at the
model's inertia against 551 N at 1.5x; on the rig of twice the inertia, 223 N at 2x against 1272 N at
1x. A torque command scaled by g shows as an inertia of 1/g the drive's.

A load that rises with the rod's excursion (a spring-like load) shows as a disturbance estimate that
changes with the rod's move. Over 0.25 s spans, one free bench run with no spring gives -0.7 to 0.26 kN/mm
(5-95 %; 260 runs of seeds 10000-10299 move 0.1 mm RMS or more; 1 % beyond 1.04), and one run on the
bench's spring-like loads 0.53-1.45x its rate (89 runs): pooled over recordings, the loads' own changes
average out.

Where the recordings have the chamber pressures, the motor's torque balance (Eq. 3.56) tells the two
apart: the command is a sum of the acceleration's, the pressure's and the friction's torque, and the
pump displacement (a geometric constant) fixes the pressure's share, so the fit gives the drive's torque
per unit of command and its inertia. Pooled over 6 free bench runs (seeds 20000-20005): 1.00 and 1.01x
nominal, 0.80 and 1.01x on a drive making 0.8x its command, 1.00 and 2.01x on twice the inertia; run by run
the gain stays within 0.95-1.0 of the pooled one, the inertia strays to 1.4x on a run with few accelerations.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import butter, sosfiltfilt

from ..core.params import DetectorParams, EhaParams
from ..core.pipeline import Detector

HIGH_PASS_HZ = 2.0                  # chosen: above the loads' slow changes, below the moves' accelerations
SEARCH_FACTORS = (0.25, 4.0)        # chosen: the inertia factors searched, around the model's
TOLERANCE = 0.02                    # chosen: of ln(factor), ~2 %
BALANCE_LOW_PASS_HZ = 20.0          # chosen: keeps the moves' accelerations, drops the speed's quantization noise
BALANCE_MIN_SAMPLES = 2000          # chosen: 2 s of recording
COULOMB_SPEED_RAD_PER_S = 1.0       # chosen: the speed over which the fitted Coulomb friction changes sign
SPRING_SPAN_S = 0.25                # chosen: longer than a move's acceleration, shorter than a 2 Hz half period
SPRING_EVERY_S = 0.025              # chosen: the spans' spacing
SPRING_MIN_MOVE_M = 1e-4            # chosen: a recording is used where the rod moves >= 0.1 mm RMS over the spans


def disturbance_rms_n(det_params: DetectorParams, recordings: list[tuple], factor: float) -> float:
    """RMS of the high-passed disturbance estimate over ``recordings`` (each: torque [N*m], position [m],
    speed [rad/s], reference [m], stamps [ns]; where armed) with the model's motor inertia times ``factor``.
    """
    eha = det_params.eha
    p = replace(det_params, eha=replace(eha, motor_inertia_kg_m2=eha.motor_inertia_kg_m2 * factor))
    sos = butter(2, HIGH_PASS_HZ, "high", fs=1.0 / det_params.detection.sample_time_s, output="sos")
    total, n = 0.0, 0
    for torque, position, speed, reference, stamps in recordings:
        out = Detector(p).run(torque, position, speed, reference, stamps, fast=True)
        d = np.asarray(out["disturbance_n"])
        keep = out["armed"] & np.isfinite(d)
        if keep.sum() < 2 * len(sos) * 3 + 1:    # too short for the filter's edges
            continue
        fast = sosfiltfilt(sos, d[keep])
        total, n = total + float(np.sum(fast ** 2)), n + len(fast)
    return math.sqrt(total / n) if n else math.nan


def inertia_fit(det_params: DetectorParams, recordings: list[tuple]) -> tuple[float, float, float]:
    """The factor on ``eha.motor_inertia_kg_m2`` whose disturbance estimate varies least over the nominal
    ``recordings`` (as ``disturbance_rms_n`` takes them), that least RMS [N] and the RMS at the model's own [N];
    nan for all three where the recordings are too short to filter.
    """
    own = disturbance_rms_n(det_params, recordings, 1.0)
    if math.isnan(own):
        return math.nan, math.nan, math.nan
    lo, hi = (math.log(f) for f in SEARCH_FACTORS)
    best = minimize_scalar(lambda x: disturbance_rms_n(det_params, recordings, math.exp(x)), bounds=(lo, hi),
                           method="bounded", options=dict(xatol=TOLERANCE))
    return math.exp(best.x), float(best.fun), own


def torque_balance_fit(eha: EhaParams, recordings: list[tuple], sample_time_s: float) -> tuple[float, float]:
    """The drive's torque per unit of command and its motor inertia [kg*m^2] that explain the torque command
    of ``recordings`` (each: torque [N*m], speed [rad/s], pressure a, pressure b [Pa]) by the torque balance
    u g = J w' + D_p (p_a - p_b) + b'_M w + c tanh(w / ``COULOMB_SPEED_RAD_PER_S``) + offset, least squares over
    ``BALANCE_LOW_PASS_HZ`` low-passed signals, with D_p the model's; nan for both where fewer than
    ``BALANCE_MIN_SAMPLES`` samples have both pressures (a recording is used only where every sample has them).
    """
    sos = butter(2, BALANCE_LOW_PASS_HZ, "low", fs=1.0 / sample_time_s, output="sos")
    rows, commands = [], []
    for torque, speed, pressure_a, pressure_b in recordings:
        if pressure_a is None or pressure_b is None:
            continue
        cols = [np.asarray(c, dtype=float) for c in (torque, speed, pressure_a, pressure_b)]
        if len(cols[0]) < BALANCE_MIN_SAMPLES or not all(np.isfinite(c).all() for c in cols):
            continue
        u, w, pa, pb = (sosfiltfilt(sos, c) for c in cols)
        # the motor's and pump's Coulomb friction and a transducer offset are fitted too, not read as torque scale
        rows.append(np.column_stack([np.gradient(w, sample_time_s), pa - pb, w, np.tanh(w / COULOMB_SPEED_RAD_PER_S),
                                     np.ones_like(w)]))
        commands.append(u)
    if not rows or sum(len(u) for u in commands) < BALANCE_MIN_SAMPLES:
        return math.nan, math.nan
    (per_accel, per_pressure, *_), *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(commands), rcond=None)
    gain = eha.pump_displacement_m3_per_rad / per_pressure
    return float(gain), float(per_accel * gain)


def load_spring_fit(det_params: DetectorParams, recordings: list[tuple]) -> tuple[float, int]:
    """The rate [N/m] at which the disturbance estimate rises with the rod's move over ``SPRING_SPAN_S`` spans of
    the nominal ``recordings`` (as ``disturbance_rms_n`` takes them; where armed), pooled by least squares
    through the origin, and how many recordings moved enough to be used (``SPRING_MIN_MOVE_M``); nan with none.
    """
    t = det_params.detection.sample_time_s
    w, every = max(1, round(SPRING_SPAN_S / t)), max(1, round(SPRING_EVERY_S / t))
    num = den = 0.0
    used = 0
    for torque, position, speed, reference, stamps in recordings:
        out = Detector(det_params).run(torque, position, speed, reference, stamps, fast=True)
        armed = np.flatnonzero(out["armed"])
        if len(armed) <= w:
            continue
        at = np.arange(armed[0] + w, armed[-1] + 1, every)
        d, y = np.asarray(out["disturbance_n"]), np.asarray(position, dtype=float)
        dd, dy = d[at] - d[at - w], y[at] - y[at - w]
        keep = np.isfinite(dd) & np.isfinite(dy)
        dd, dy = dd[keep], dy[keep]
        if not len(dy) or math.sqrt(float(np.mean(dy * dy))) < SPRING_MIN_MOVE_M:
            continue
        num, den, used = num + float(np.sum(dd * dy)), den + float(np.sum(dy * dy)), used + 1
    return (num / den if used else math.nan), used
