"""eha-fdd: the command line for machines without the ros2 CLI.

Every sub-command reports bad input as one line on stderr and exits non-zero.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .core.params import ParameterError

REPO_CONFIG = Path(__file__).resolve().parent.parent / "config" / "eha_fdd.yaml"


def _fail(message: str) -> int:
    print(f"eha-fdd: {message}", file=sys.stderr)
    return 2


def cmd_demo(args) -> int:
    """Simulate Table 5.1 case 5 jammed and the same run free at the same 14 kN; detect."""
    from . import config_file
    from .bench.scenarios import MOTION_START_S, table_case
    from .bench.simulate import simulate
    from .core.pipeline import Detector

    det_params, bench_params = config_file.load(args.params_file)
    case = args.case
    jammed = table_case(case if case % 2 else case - 1)
    free = table_case(jammed_number := (case if case % 2 else case - 1), counterpart=True)
    print(f"eha-fdd demo: Table 5.1 case {jammed_number} ({jammed.reference}, "
          f"{jammed.amplitude_m * 1e3:g} mm, {jammed.frequency_hz:g} Hz, {jammed.load_n / 1e3:g} kN), "
          f"simulated at 1 ms with RK4; motion starts at t = {MOTION_START_S:g} s")
    for scenario in (jammed, free):
        sig = simulate(scenario, bench_params)
        out = Detector(det_params).run(sig["torque_n_m"], sig["position_m"], sig["speed_rad_per_s"],
                                       sig["reference_m"])
        label = f"  {'jammed' if scenario.jammed else 'free  '} ({scenario.name}):"
        k = out["jam_index"]
        if k >= 0:
            t = sig["t"][k]
            print(f"{label} JAM detected at t = {t:.3f} s ({t - MOTION_START_S:.3f} s after motion start"
                  + (f", lock engaged at {scenario.jam_s:g} s)" if scenario.jammed else ")"))
        else:
            print(f"{label} no jam detected over {sig['t'][-1] - sig['t'][0]:.0f} s")
    return 0


def cmd_params(args) -> int:
    """Print (or write) the parameter file generated from the declarations."""
    from . import config_file

    det, bench = config_file.load(args.params_file)
    text = config_file.render(det, bench)
    if args.write:
        Path(args.write).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eha-fdd", description="Jam detection for electro-hydrostatic actuators.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate a jam and the same run free, and detect")
    demo.add_argument("--case", type=int, default=5, choices=range(1, 13), metavar="N",
                      help="Table 5.1 case (1-12); its jammed/free pair is run (default 5)")
    demo.set_defaults(func=cmd_demo)
    params = sub.add_parser("params", help="print the parameter file with units and sources")
    params.add_argument("--write", metavar="FILE", help="write it to FILE instead")
    params.set_defaults(func=cmd_params)
    for p in (demo, params):
        p.add_argument("--params-file", metavar="FILE.yaml", help="ROS 2 parameter file (node: ros__parameters:)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ParameterError as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
