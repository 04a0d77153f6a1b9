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
    from ..io.progress import bar
    from ..io.replay import replay_whole
    from ..studies.false_alarms import CUSUMS, calibrated, excursion_maxima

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
    # the CUSUMs are fed from the warm-up on whatever the method: their excursions in every recording
    hours = sum(int(o["armed"].sum()) for o in outputs) * d.sample_time_s / 3600.0
    excursions = {tau: np.concatenate([excursion_maxima(o[field]) for o in outputs]) for field, tau in CUSUMS}
    det_params, report = calibrated(det_params, outputs, excursions, hours, args.variance_factor,
                                    args.error_factor, args.push_factor, args.target_hours)
    out.write_text(param_file.render(det_params, bench_params))
    print(f"{report}; wrote {out}")
    return 0
