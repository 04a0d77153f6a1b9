"""eha-fdd: the command line for machines without the ros2 CLI.

Every sub-command reports bad input as one line on stderr and exits non-zero.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .core.params import DetectionParams, ParameterError
from .recordings import RecordingError

METHODS = DetectionParams.__dataclass_fields__["method"].metadata["choices"]
REPO_CONFIG = Path(__file__).resolve().parent.parent / "config" / "eha_fdd.yaml"


def _fail(message: str) -> int:
    print(f"eha-fdd: {message}", file=sys.stderr)
    return 2


def cmd_demo(args) -> int:
    """Table 5.1 case N jammed, and the same run free at the same load: live over ROS 2
    (bench, detector, evaluator processes) unless --offline; the offline verdict beside it."""
    import io

    from . import config_file
    from .bench.scenarios import MOTION_START_S, table_case, with_
    from .bench.simulate import simulate
    from .bench.table import detect

    det_params, bench_params = config_file.load(args.params_file)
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
        from .live import run

        overrides = {"scenario.case": number, "scenario.counterpart": scenario is pair[1]}
        result = run(args.params_file, 60.0, overrides, out=io.StringIO(), until_stamp_s=end_s)
        ev = next(v for n, v in result["diagnostics"].items() if n.endswith("evaluator: jam"))
        det = next(v for n, v in result["diagnostics"].items() if n.endswith("detector: inputs"))
        live = f"JAM at stamp {ev[2]['jam stamp [s]']} s" if result["jam"] else "no jam"
        print(f"{label} live: {live} (/diagnostics {ev[0]}; {det[2]['samples']} samples, "
              f"{det[2]['dropped']} dropped) | offline: {offline}")
    return 0


def cmd_simulate(args) -> int:
    """Simulate one Table 5.1 case and write it as a contract recording plus ground truth."""
    from dataclasses import asdict

    from . import config_file
    from .bench.scenarios import table_case, with_
    from .bench.simulate import simulate
    from .recordings import write_recording

    _, bench_params = config_file.load(args.params_file)
    scenario = table_case(args.case, counterpart=args.counterpart)
    if args.duration is not None:
        scenario = with_(scenario, end_s=scenario.start_s + args.duration)
    out = Path(args.out)
    if out.exists():
        return _fail(f"recording '{out}': already exists, not overwritten")
    sig = simulate(scenario, bench_params)
    truth = dict(scenario=asdict(scenario), jammed=scenario.jammed, jam_stamp=scenario.jam_s,
                 motion_start_stamp=scenario.motion_start_s,
                 note="jam_stamp: header.stamp (s) at which the mechanical lock engaged; null if free")
    write_recording(out, sig, storage=args.storage, ground_truth=truth, with_optional=not args.contract_only,
                    compress=args.compress)
    print(f"wrote {out} ({scenario.name}, {len(sig['t'])} samples, {args.storage})", file=sys.stderr)
    return 0


def cmd_replay(args) -> int:
    """Run the detector over a recording; print the contract's JSON verdict."""
    if args.publish or args.rate is not None:   # live: publish the recording (live_io)
        from .live_io import cmd_play
        return cmd_play(args)
    import json

    from . import config_file

    from .replay import replay_verdict

    det_params, _ = config_file.load(args.params_file)
    if args.report or args.annotate:   # both need the whole output
        from .replay import replay_whole, verdict_of
        if args.annotate:
            from .annotate import check_target, write_annotated
            check_target(args.annotate)  # before the work, not after
        s, out = replay_whole(args.bag, det_params)
        verdict = verdict_of([(s, out)], det_params.detection.sample_time_s)
        if args.report:
            from .report import write_report
            print(f"wrote {write_report(args.report, args.bag, s, out, verdict, det_params)}", file=sys.stderr)
        if args.annotate:
            prefix = write_annotated(args.bag, args.annotate, s, out, det_params.service.status_period_s)
            print(f"wrote {args.annotate} (outputs on {prefix}/eha_fdd/*)", file=sys.stderr)
    else:
        verdict = replay_verdict(args.bag, det_params)
    if args.json:
        print(json.dumps(verdict))
    else:
        when = f"at stamp {verdict['jam_stamp']:.3f} s" if verdict["jam"] else "never"
        print(f"{args.bag}: jam {when}; {verdict['samples']} samples, {verdict['dropped']} dropped, "
              f"{verdict['duration_s']:.3f} s")
    return 0


def cmd_record(args) -> int:
    """Live: record the contract topics into a new rosbag2 directory (live_io)."""
    from .live_io import record

    return record(args.out_dir, duration_s=args.duration, topics=args.topics, storage=args.storage)


def cmd_table(args) -> int:
    """Tables 5.2/5.3 on the bench beside the thesis, plus the counterparts."""
    from . import config_file
    from .bench.table import format_csv, format_markdown, run_table

    det_params, bench_params = config_file.load(args.params_file)
    results = run_table(det_params, bench_params, counterparts=not args.no_counterparts, workers=args.workers)
    md = format_markdown(results)
    sys.stdout.write(md)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "table.md").write_text(md)
        (out / "table.csv").write_text(format_csv(results))
    return 0


def cmd_plot(args) -> int:
    """Thesis-style figures (Figs. 5.23-5.28) of a jammed/free case pair."""
    from . import config_file
    from .bench.plots import plot_case_pair

    det_params, bench_params = config_file.load(args.params_file)
    path = plot_case_pair(args.case, det_params, bench_params, Path(args.out), counterpart=args.counterpart)
    print(f"wrote {path}", file=sys.stderr)
    return 0


def cmd_validate_observers(args) -> int:
    """Section 5.1.3's observer validation run: figures and the error table, both EHA modes."""
    from . import config_file
    from .bench.validation import validate

    det_params, bench_params = config_file.load(args.params_file)
    out = Path(args.out)
    result = validate(det_params, bench_params, out)
    print((out / "validation.md").read_text(), end="")
    print(f"\nwrote validation.md, validation.json and {len(result['figures'])} figures in {out}", file=sys.stderr)
    return 0


def cmd_calibrate(args) -> int:
    """Choose the thresholds from nominal (unjammed) recordings only; write a parameter file."""
    from dataclasses import replace

    from . import config_file
    from .bench.table import calibrate
    from .progress import bar
    from .replay import replay_whole

    det_params, bench_params = config_file.load(args.params_file)
    out = Path(args.out)
    if out.exists():
        return _fail(f"parameter file '{out}': already exists, not overwritten")
    outputs = []
    d = det_params.detection
    # the thesis indicators are judged where the thesis latch is armed (windows full); the stall
    # evidence does not depend on the method
    thesis = replace(det_params, detection=replace(d, method="thesis"))
    for bag in bar(args.bags, desc="calibrate", unit="bag"):
        _, o = replay_whole(bag, thesis)
        if not o["armed"].any():
            return _fail(f"recording '{bag}': shorter than the warm-up and windows, cannot calibrate")
        outputs.append(o)
    tau_v, tau_e, tau_p, report = calibrate(outputs, [o["armed"] for o in outputs], args.variance_factor,
                                            args.error_factor, args.push_factor, d.stall_travel_threshold_m)
    fields = {**d.__dict__, "variance_threshold_n2_per_s2": tau_v, "error_threshold_m": tau_e}
    if tau_p is not None and tau_p > 0:
        fields["stall_push_threshold_n"] = tau_p
    det_params.detection = DetectionParams(**fields)
    out.write_text(config_file.render(det_params, bench_params))
    push = (f"max stall push with travel >= {d.stall_travel_threshold_m * 1e3:g} mm "
            f"{report['max_push_with_travel_n']:.4g} N -> tau {tau_p:.4g} N" if tau_p else
            f"stall travel never reached {d.stall_travel_threshold_m * 1e3:g} mm: stall push threshold kept "
            f"({d.stall_push_threshold_n:g} N)")
    print(f"{report['rule']}: {report['nominal_runs']} runs, max variance {report['max_variance_n2_per_s2']:.4g} "
          f"(N/s)^2 -> tau {tau_v:.4g}; max moving average |e| {report['max_error_mean_m'] * 1e3:.4f} mm -> "
          f"tau {tau_e * 1e3:.4f} mm; {push}; wrote {out}")
    return 0


def cmd_run(args) -> int:
    """Live: bench, detector and evaluator over DDS on this machine; print the jam flag."""
    from .live import run

    # the bench's scenario lasts the whole run (Table 5.1 cases otherwise end at stamp 30 s)
    overrides = {"scenario.case": args.case, "scenario.counterpart": args.counterpart,
                 "scenario.duration_s": args.duration + 60.0}
    if args.jam_at is not None:
        overrides["scenario.jam_s"] = args.jam_at
    if args.load is not None:
        overrides["scenario.load_n"] = args.load
    print(f"eha-fdd run: bench (Table 5.1 case {args.case}{' counterpart' if args.counterpart else ''}), "
          f"detector, evaluator for {args.duration:g} s; stamps start at 17 s, motion at 20 s")
    result = run(args.params_file, args.duration, overrides, foxglove_port=args.foxglove)
    for name, (level, message, values) in sorted(result["diagnostics"].items()):
        keys = ", ".join(f"{k}={v}" for k, v in values.items() if v != "")
        print(f"  {name}: {level} {message} ({keys})")
    print(f"jam: {result['jam']}")
    return 0


def cmd_evaluate(args) -> int:
    """Monte-Carlo verification: N jammed + N free randomized bench runs per method."""
    import json
    from dataclasses import replace

    from . import config_file
    from .bench.evaluation import evaluate, failure_features, write_report

    det_params, bench_params = config_file.load(args.params_file)
    names = args.method or [det_params.detection.method]
    feedback = args.pressure_feedback or [det_params.observer.pressure_feedback]
    methods = {m if len(feedback) == 1 else f"{m}-pressure-{pf}": replace(
        det_params, detection=replace(det_params.detection, method=m),
        observer=replace(det_params.observer, pressure_feedback=pf)) for m in names for pf in feedback}
    results = evaluate(args.runs, args.seed, methods, bench_params, workers=args.workers)
    out = Path(args.out)
    summaries = {m: write_report(r, out / m, f"method {m}: {args.runs} jammed + {args.runs} free runs, "
                                 f"seeds {args.seed}-{args.seed + args.runs - 1}") for m, r in results.items()}
    if args.json:
        print(json.dumps(summaries))
        return 0
    keys = ("detection_rate", "false_alarms", "false_alarm_rate_95_upper", "false_alarms_per_hour",
            "max_free_margin", "delay_p50_s", "delay_p95_s", "delay_max_s", "demand_delay_p95_s",
            "demand_delay_max_s")
    print("| method | detectable jams | " + " | ".join(keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for m, s in summaries.items():
        print(f"| {m} | {s['detectable_jams']} | " + " | ".join(
            f"{s[k]:.4g}" if isinstance(s[k], float) else str(s[k]) for k in keys) + " |")
    for m, r in results.items():
        lines = failure_features(r)
        print(f"\n{m}: {len(lines)} failures" + "".join(f"\n  {ln}" for ln in lines[:20]))
    print(f"\nreports (runs.json, summary.md, evaluation.png) in {out}/<method>/")
    return 0


def cmd_worst_case(args) -> int:
    """Worst-case search for false alarms over free bench runs, per method."""
    from dataclasses import replace

    from . import config_file
    from .bench.worst_case import describe, search, write_report

    det_params, bench_params = config_file.load(args.params_file)
    names = args.method or [det_params.detection.method]
    methods = {m: replace(det_params, detection=replace(det_params.detection, method=m)) for m in names}
    if args.budget < 1:
        return _fail(f"--budget {args.budget}: needs at least one run")
    log = (lambda msg: print(f"  {msg}", file=sys.stderr, flush=True)) if sys.stderr.isatty() else None
    records = search(methods, args.budget, args.seed, bench_params, workers=args.workers, log=log)
    out = Path(args.out)
    worst = write_report(records, methods, out, args.budget, args.seed)
    print("| method | worst margin | false alarm | worst scenario |")
    print("|---|---|---|---|")
    for m, r in worst.items():
        margin = r["margins"][m]
        print(f"| {m} | {margin:.4g} | {'YES' if margin >= 1.0 else 'no'} | {describe(r['point'])} |")
    print(f"\n{len(records)} runs; report (worst_case.json, worst_case.md, worst_case.png) in {out}/")
    return 0


def cmd_params(args) -> int:
    """Print (or write) the parameter file, and with --markdown the reference table, from the declarations."""
    from . import config_file

    det, bench = config_file.load(args.params_file)
    text = config_file.render(det, bench)
    if args.markdown:
        Path(args.markdown).write_text(config_file.render_markdown(det, bench))
    if args.write:
        Path(args.write).write_text(text)
    elif not args.markdown:
        sys.stdout.write(text)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eha-fdd", description="Jam detection for electro-hydrostatic actuators.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate a jam and the same run free, and detect")
    demo.add_argument("--case", type=int, default=5, choices=range(1, 13), metavar="N",
                      help="Table 5.1 case (1-12); its jammed/free pair is run (default 5)")
    demo.add_argument("--offline", action="store_true", help="no ROS: simulate and detect in this process")
    demo.set_defaults(func=cmd_demo)
    params = sub.add_parser("params", help="print the parameter file with units and sources")
    params.add_argument("--write", metavar="FILE", help="write it to FILE instead")
    params.add_argument("--markdown", metavar="FILE.md", help="write the parameter reference table (docs/parameters.md)")
    params.set_defaults(func=cmd_params)
    sim = sub.add_parser("simulate", help="simulate a Table 5.1 case into a rosbag2 recording")
    sim.add_argument("--case", type=int, required=True, choices=range(1, 13), metavar="N")
    sim.add_argument("--counterpart", action="store_true", help="odd cases free at 14 kN, even jammed at 4 kN")
    sim.add_argument("--out", required=True, metavar="DIR", help="new recording directory (never overwritten)")
    sim.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    sim.add_argument("--duration", type=float, metavar="S", help="seconds from the start (default: the case's 13 s)")
    sim.add_argument("--contract-only", action="store_true", help="only the required topics and /eha/load_force")
    sim.add_argument("--compress", action="store_true", help="zstd-compress the storage file (rosbag2 file mode)")
    sim.set_defaults(func=cmd_simulate)
    replay = sub.add_parser("replay", help="run the detector over a recording")
    replay.add_argument("bag", metavar="BAG_DIR")
    replay.add_argument("--json", action="store_true", help="print exactly one JSON object (interface contract)")
    replay.add_argument("--publish", action="store_true",
                        help="publish the recording onto its topics instead (like ros2 bag play)")
    replay.add_argument("--rate", type=float, metavar="R",
                        help="with --publish: recorded pace x R (default 1; 0 = as fast as possible)")
    replay.add_argument("--report", metavar="OUT_DIR",
                        help="also write <bag>.png and a self-contained <bag>.html (verdict, parameters, inputs)")
    replay.add_argument("--annotate", metavar="OUT_BAG",
                        help="also write a copy of the recording with the detector's outputs as topics (MCAP)")
    replay.set_defaults(func=cmd_replay)
    rec = sub.add_parser("record", help="live: record the contract topics into a rosbag2 recording")
    rec.add_argument("out_dir", metavar="OUT_DIR", help="new recording directory (never overwritten)")
    rec.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: SIGINT/SIGTERM)")
    rec.add_argument("--topics", nargs="+", metavar="T", help="only these contract topics (default: all)")
    rec.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    rec.set_defaults(func=cmd_record)
    table = sub.add_parser("table", help="Tables 5.2/5.3 on the bench, beside the thesis")
    table.add_argument("--out", metavar="DIR", help="also write table.md and table.csv there")
    table.add_argument("--no-counterparts", action="store_true", help="only the thesis's 12 cases")
    table.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    table.set_defaults(func=cmd_table)
    plot = sub.add_parser("plot", help="thesis-style figures of a case pair (PNG)")
    plot.add_argument("--case", type=int, required=True, choices=range(1, 13), metavar="N")
    plot.add_argument("--counterpart", action="store_true", help="plot the counterpart pair instead")
    plot.add_argument("--out", default="out", metavar="DIR")
    plot.set_defaults(func=cmd_plot)
    val = sub.add_parser("validate-observers", help="Section 5.1.3 observer validation: figures, error table")
    val.add_argument("--out", default="out/validation", metavar="DIR")
    val.set_defaults(func=cmd_validate_observers)
    cal = sub.add_parser("calibrate", help="choose both thresholds from nominal recordings")
    cal.add_argument("bags", nargs="+", metavar="NOMINAL_BAG")
    cal.add_argument("--out", required=True, metavar="FILE.yaml")
    cal.add_argument("--variance-factor", type=float, default=3.0)
    cal.add_argument("--error-factor", type=float, default=1.25)
    cal.add_argument("--push-factor", type=float, default=1.25,
                     help="stall push threshold = factor x the largest push seen while the stall travel was over "
                          "its threshold (kept when it never was)")
    cal.set_defaults(func=cmd_calibrate)
    live = sub.add_parser("run", help="live: bench + detector + evaluator nodes, print the jam flag")
    live.add_argument("--case", type=int, default=5, choices=range(1, 13), metavar="N",
                      help="Table 5.1 case for the bench (default 5: jammed at 19.7 s)")
    live.add_argument("--counterpart", action="store_true")
    live.add_argument("--jam-at", type=float, metavar="STAMP_S", help="engage the lock at this stamp")
    live.add_argument("--load", type=float, metavar="N", help="counter load [N] (free cases)")
    live.add_argument("--duration", type=float, default=8.0, metavar="S", help="wall time to run (default 8)")
    live.add_argument("--foxglove", type=int, nargs="?", const=8765, metavar="PORT",
                      help="also serve the signals to Foxglove on ws://127.0.0.1:PORT (default 8765)")
    live.set_defaults(func=cmd_run)
    ev = sub.add_parser("evaluate", help="Monte-Carlo verification on randomized bench runs")
    ev.add_argument("--runs", type=int, default=200, help="jammed and as many free runs (default 200)")
    ev.add_argument("--seed", type=int, default=0, help="first seed (runs are reproducible from it)")
    ev.add_argument("--method", action="append", choices=METHODS,
                    help="method(s) to compare on the same runs (default: the parameter file's)")
    ev.add_argument("--pressure-feedback", action="append", choices=("off", "on"),
                    help="observer.pressure_feedback; repeat to compare on the same runs (default: the file's)")
    ev.add_argument("--out", default="out/evaluation", metavar="DIR")
    ev.add_argument("--workers", type=int, default=2)
    ev.add_argument("--json", action="store_true", help="print the summaries as one JSON object")
    ev.set_defaults(func=cmd_evaluate)
    wc = sub.add_parser("worst-case", help="search the free bench runs for the one closest to a false alarm")
    wc.add_argument("--method", action="append", choices=METHODS,
                    help="method(s) to search for (default: the parameter file's)")
    wc.add_argument("--budget", type=int, default=200, help="simulated runs in all (default 200)")
    wc.add_argument("--seed", type=int, default=0, help="seed of the random stage (the search follows from it)")
    wc.add_argument("--out", default="out/worst-case", metavar="DIR")
    wc.add_argument("--workers", type=int, default=2)
    wc.set_defaults(func=cmd_worst_case)
    for p in (demo, params, sim, replay, table, plot, val, cal, live, ev, wc):
        p.add_argument("--params-file", metavar="FILE.yaml", help="ROS 2 parameter file (node: ros__parameters:)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from . import progress

    progress.enable(not getattr(args, "json", False))
    try:
        return args.func(args)
    except (ParameterError, RecordingError) as exc:
        return _fail(str(exc))
    except OSError as exc:  # writing an output file
        return _fail(f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": "))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
