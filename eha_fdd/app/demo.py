"""eha-fdd demo: Table 5.1 case N jammed, and the same run free at the same load: live over ROS 2"""
from __future__ import annotations

NAME = "demo"
HELP = "simulate a jam and the same run free, and detect"


def add_arguments(parser) -> None:
    parser.add_argument("--case", type=int, default=5, choices=range(1, 13), metavar="N",
                        help="Table 5.1 case (1-12); its jammed/free pair is run (default 5)")
    parser.add_argument("--offline", action="store_true", help="no ROS: simulate and detect in this process")


def main(args) -> int:
    """Table 5.1 case N jammed, and the same run free at the same load: live over ROS 2
    (bench, detector, evaluator processes) unless --offline; the offline verdict beside it.
    """
    import io

    from ..io import param_file
    from ..bench.scenarios import MOTION_START_S, table_case, with_
    from ..bench.simulate import simulate
    from ..studies.table import detect

    det_params, bench_params = param_file.load(args.params_file)
    number = args.case if args.case % 2 else args.case - 1
    end_s = MOTION_START_S + 4.0
    pair = [with_(table_case(number), end_s=end_s), with_(table_case(number, counterpart=True), end_s=end_s)]
    sc = pair[0]
    print(f"eha-fdd demo: Table 5.1 case {number} ({sc.reference}, {sc.amplitude_m * 1e3:g} mm, "
          f"{sc.frequency_hz:g} Hz, {sc.load_n / 1e3:g} kN) jammed (lock at stamp {sc.jam_s:g} s) and free; "
          f"1 ms bench with RK4, motion from stamp {MOTION_START_S:g} s")
    for scenario in pair:
        sig = simulate(scenario, bench_params)
        out = detect(sig, det_params)
        k = out["jam_index"]
        offline = f"JAM at stamp {sig['t'][k]:.3f} s" if k >= 0 else "no jam"
        label = f"  {'jammed' if scenario.jammed else 'free  '} ({scenario.name}):"
        if args.offline:
            print(f"{label} offline: {offline} over stamps {sig['t'][0]:g}-{sig['t'][-1]:.3f} s")
            continue
        from ..ros.run import run

        overrides = {"scenario.case": number, "scenario.counterpart": scenario is pair[1]}
        result = run(args.params_file, 60.0, overrides, out=io.StringIO(), until_stamp_s=end_s)
        live = f"JAM at stamp {result['jam_stamp_s']:.3f} s" if result["jam"] else "no jam"
        statuses = "; ".join(f"{name.rsplit('/', 1)[-1]} {level}: {message}"
                             for name, (level, message, _) in sorted(result["diagnostics"].items())
                             if not name.startswith("/bench"))
        print(f"{label} live: {live} ({statuses}) | offline: {offline}")
    return 0
