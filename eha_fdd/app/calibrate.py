"""eha-fdd calibrate: Choose the thresholds from nominal (unjammed) recordings only; write a parameter file."""
from __future__ import annotations

from pathlib import Path

from ..core.spec import ParameterError
from ..io.recordings import RecordingError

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
    from ..studies.false_alarms import (CHECK_RANKS, CUSUMS, UNDERSTATES, excursion_maxima, fit_cusums, share_hours,
                                        threshold_units)
    from ..studies.table import calibrate
    from ..io.progress import bar
    from ..io.replay import replay_whole

    det_params, bench_params = param_file.load(args.params_file)
    out = Path(args.out)
    if out.exists():
        raise ParameterError(f"parameter file '{out}': already exists, not overwritten")
    outputs = []
    d = det_params.detection
    # the thesis indicators are judged where the thesis latch is armed (windows full); the stall
    # evidence does not depend on the method
    thesis = replace(det_params, detection=replace(d, method="thesis"))
    for bag in bar(args.bags, desc="calibrate", unit="bag"):
        _, o = replay_whole(bag, thesis)
        if not o["armed"].any():
            raise RecordingError(f"recording '{bag}': shorter than the warm-up and windows, cannot calibrate")
        outputs.append(o)
    tau_v, tau_e, tau_p, report = calibrate(outputs, [o["armed"] for o in outputs], args.variance_factor,
                                            args.error_factor, args.push_factor, d.stall_travel_threshold_m)
    # the CUSUMs are fed from the warm-up on whatever the method: their excursions in every recording
    hours = sum(int(o["armed"].sum()) for o in outputs) * d.sample_time_s / 3600.0
    each = share_hours(args.target_hours)
    maxima = {tau: np.concatenate([excursion_maxima(o[field]) for o in outputs]) for field, tau in CUSUMS}
    fits, unfit = fit_cusums(maxima, hours)
    taus, notes = {}, []
    units = threshold_units()
    for field, tau_name in CUSUMS:
        unit = units[tau_name]
        if tau_name in fits:
            fit = fits[tau_name]
            taus[tau_name] = fit.threshold(each)
            ratio = fit.stated_over_counted(maxima[tau_name])
            warn = (f" WARNING: the tail states only {ratio:.2f} of the rate counted at its {CHECK_RANKS[0]}th/"
                    f"{CHECK_RANKS[1]}th largest excursion (heavier than exponential): this threshold is likely "
                    f"too low" if ratio < UNDERSTATES else "")
            notes.append(f"{field}: {len(maxima[tau_name])} excursions in {hours:.3g} h, tail from "
                         f"{fit.start_n_s:.4g} {unit} at {fit.start_rate_per_h:.4g}/h, scale {fit.scale_n_s:.4g} "
                         f"{unit} -> {tau_name} {taus[tau_name]:.4g} {unit}{warn}")
        else:
            taus[tau_name] = getattr(d, tau_name)
            notes.append(f"{field}: {unfit[tau_name]}: {tau_name} kept ({taus[tau_name]:g} {unit})")
    cusum = "; ".join(notes) + (f" (each for one false alarm in {each:g} h: together one in "
                                f"{args.target_hours:g} h)")
    det_params = replace(det_params, detection=replace(
        d, variance_threshold_n2_per_s2=tau_v, error_threshold_m=tau_e,
        stall_push_threshold_n=tau_p if tau_p is not None and tau_p > 0 else d.stall_push_threshold_n, **taus))
    out.write_text(param_file.render(det_params, bench_params))
    push = (f"max stall push with travel >= {d.stall_travel_threshold_m * 1e3:g} mm "
            f"{report['max_push_with_travel_n']:.4g} N -> tau {tau_p:.4g} N" if tau_p else
            f"stall travel never reached {d.stall_travel_threshold_m * 1e3:g} mm: stall push threshold kept "
            f"({d.stall_push_threshold_n:g} N)")
    print(f"{report['rule']}: {report['nominal_runs']} runs, max variance {report['max_variance_n2_per_s2']:.4g} "
          f"(N/s)^2 -> tau {tau_v:.4g}; max moving average |e| {report['max_error_mean_m'] * 1e3:.4f} mm -> "
          f"tau {tau_e * 1e3:.4f} mm; {push}; {cusum}; wrote {out}")
    return 0
