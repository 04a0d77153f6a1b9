"""eha-fdd calibrate: Choose the thresholds from nominal (unjammed) recordings only; write a parameter file."""
from __future__ import annotations

import math
from pathlib import Path

from ..core.spec import ParameterError
from ..io.recordings import RecordingError, read_pressures, recorded_lock

NAME = "calibrate"
HELP = "choose both thresholds from nominal recordings"


def add_arguments(parser) -> None:
    parser.add_argument("bags", nargs="+", metavar="NOMINAL_BAG")
    parser.add_argument("--out", required=True, metavar="FILE.yaml")
    parser.add_argument("--variance-factor", type=float, default=3.0)
    parser.add_argument("--error-factor", type=float, default=1.25)
    parser.add_argument("--push-factor", type=float, default=1.25,
                        help="stall push threshold = factor x the largest push seen while the stall travel was over "
                        "its threshold (kept when it never was)")
    parser.add_argument("--target-hours", type=float, default=1000.0,
                        help="cusum thresholds: for this mean time between false alarms [h], each of the k "
                        "CUSUMs for 1/k of its rate, from the tail of the recordings' excursions of each (a "
                        "threshold is kept when they have too few)")


def main(args) -> int:
    """Choose the thresholds from nominal (unjammed) recordings only; write a parameter file."""
    from dataclasses import replace

    import numpy as np

    from ..io import param_file
    from ..io.progress import bar
    from ..io.replay import replay_verdict, replay_whole
    from ..studies.false_alarms import CUSUMS, calibrated, excursion_maxima
    from ..studies.model_check import inertia_fit, load_spring_fit, torque_balance_fit

    det_params, bench_params = param_file.load(args.params_file)
    out = Path(args.out)
    if out.exists():
        raise ParameterError(f"parameter file '{out}': already exists, not overwritten")
    outputs, recordings, balances, flagged = [], [], [], []
    d = det_params.detection
    # the thesis indicators are judged where the thesis latch is armed (windows full); the stall
    # evidence does not depend on the method
    thesis = replace(det_params, detection=replace(d, method="thesis"))
    for bag in bar(args.bags, desc="calibrate", unit="bag"):
        # a jam in the recordings would raise the thresholds above itself: refused where the
        # recording says so, and where the detector as configured flags one, named below
        lock = recorded_lock(bag)
        if lock:
            raise RecordingError(f"recording '{bag}': {lock}: calibrate takes nominal (unjammed) recordings only")
        s, o = replay_whole(bag, thesis)
        if not o["armed"].any():
            raise RecordingError(f"recording '{bag}': shorter than the warm-up and windows, cannot calibrate")
        outputs.append(o)
        recordings.append((s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m, s.stamp_ns))
        balances.append((s.torque_n_m, s.speed_rad_per_s, *(read_pressures(bag, s.stamp_ns) or (None, None))))
        verdict = replay_verdict(bag, det_params)
        if verdict["jam"]:
            flagged.append((bag, verdict["jam_stamp"]))
    # the CUSUMs are fed from the warm-up on whatever the method: their excursions in every recording
    hours = sum(int(o["armed"].sum()) for o in outputs) * d.sample_time_s / 3600.0
    excursions = {tau: np.concatenate([excursion_maxima(o[field]) for o in outputs]) for field, tau in CUSUMS}
    det_params, report = calibrated(det_params, outputs, excursions, hours, args.variance_factor,
                                    args.error_factor, args.push_factor, args.target_hours)
    out.write_text(param_file.render(det_params, bench_params))
    print(f"{report}; wrote {out}")
    for bag, stamp_s in flagged:
        print(f"WARNING: recording '{bag}': the detector as configured (method {d.method}) flags a jam at stamp "
              f"{stamp_s:.3f} s; if its rod was locked there, it is not nominal and the thresholds written miss "
              "that jam: calibrate without it")
    print(_model_check(det_params, *inertia_fit(det_params, recordings)))
    print(_torque_check(det_params, *torque_balance_fit(det_params.eha, balances, d.sample_time_s)))
    print(_load_check(det_params, *load_spring_fit(det_params, recordings)))
    return 0


MODEL_BAND = (0.8, 1.25)   # chosen: a torque constant 20 % off made cusum and scaled false-alarm (README)


def _model_check(det_params, factor: float, least_rms_n: float, own_rms_n: float) -> str:
    """The line of ``eha-fdd calibrate`` on the model's motor inertia (``studies.model_check``), a WARNING
    outside ``MODEL_BAND``.
    """
    from ..studies.model_check import HIGH_PASS_HZ

    j = det_params.eha.motor_inertia_kg_m2
    if math.isnan(factor):
        return "model check: the recordings are too short to check the motor inertia"
    line = (f"model check: the disturbance estimate varies least (RMS above {HIGH_PASS_HZ:g} Hz {least_rms_n:.0f} N, "
            f"{own_rms_n:.0f} N as configured) with eha.motor_inertia_kg_m2 = {j * factor:.4g} kg*m^2, "
            f"{factor:.2f}x the configured {j:.4g}")
    if MODEL_BAND[0] <= factor <= MODEL_BAND[1]:
        return line
    return (f"WARNING: {line}: set it, or check the torque command's scale (a drive making g x its command "
            "shows as 1/g the inertia); a drive unlike the model makes methods cusum and scaled false-alarm "
            "on fast moves")


def _torque_check(det_params, gain: float, inertia_kg_m2: float) -> str:
    """The line of ``eha-fdd calibrate`` on the drive's torque scale and inertia from the torque balance
    (``studies.model_check.torque_balance_fit``), a WARNING where the torque scale is outside ``MODEL_BAND`` of the
    model's.
    """
    from ..studies.model_check import BALANCE_MIN_SAMPLES

    e = det_params.eha
    if math.isnan(gain):
        return (f"torque check: the recordings have no chamber pressures on every sample for "
                f"{BALANCE_MIN_SAMPLES * det_params.detection.sample_time_s:g} s, not checked")
    line = (f"torque check: the torque balance with the chamber pressures gives eha.torque_gain = {gain:.3g} "
            f"({e.torque_gain:.3g} configured) and eha.motor_inertia_kg_m2 = {inertia_kg_m2:.4g} kg*m^2 "
            f"({e.motor_inertia_kg_m2:.4g} configured)")
    # the inertia is reported only: fitted on few accelerations it strays (1.0-1.4x on single bench runs, the
    # gain 0.95-1.0), and the model check above is the inertia's
    if MODEL_BAND[0] <= gain / e.torque_gain <= MODEL_BAND[1]:
        return line
    return (f"WARNING: {line}: set eha.torque_gain; a drive unlike the model makes methods cusum and scaled "
            "false-alarm on fast moves")


SPRING_WARN_N_PER_M = 5e5   # chosen: 0.5 kN/mm, above the 0.26 kN/mm 95 % of single spring-free bench runs stay under
SPRING_WARN_ONE_N_PER_M = 1.1e6   # chosen: from a single recording, above the 1.04 kN/mm 99 % of them stay under


def _load_check(det_params, rate_n_per_m: float, used: int) -> str:
    """The line of ``eha-fdd calibrate`` on a spring-like load (``studies.model_check.load_spring_fit``), a WARNING
    where the load rises by more than ``SPRING_WARN_N_PER_M`` (from one recording: ``SPRING_WARN_ONE_N_PER_M``)
    and by more than twice the configured rate.
    """
    from ..studies.model_check import SPRING_MIN_MOVE_M

    k = det_params.detection.load_stiffness_n_per_m
    if math.isnan(rate_n_per_m):
        return f"load check: no recording moves the rod {SPRING_MIN_MOVE_M * 1e3:g} mm RMS or more, not checked"
    line = (f"load check: the disturbance estimate rises by {rate_n_per_m / 1e6:.2f} kN/mm of the rod's move "
            f"({used} recording{'s' if used != 1 else ''}; detection.load_stiffness_n_per_m = {k:.3g} configured)")
    if rate_n_per_m <= (SPRING_WARN_N_PER_M if used > 1 else SPRING_WARN_ONE_N_PER_M) or rate_n_per_m <= 2.0 * k:
        return line
    return (f"WARNING: {line}: a spring-like load makes every method false-alarm; set "
            "detection.load_stiffness_n_per_m to the rig's spring rate")
