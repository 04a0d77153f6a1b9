"""eha-fdd replay: Run the detector over a recording; print the contract's JSON verdict."""
from __future__ import annotations

import sys


NAME = "replay"
HELP = "run the detector over a recording"


def add_arguments(parser) -> None:
    parser.add_argument("bag", metavar="BAG_DIR")
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object (interface contract)")
    parser.add_argument("--publish", action="store_true",
                        help="publish the recording onto its topics instead (like ros2 bag play)")
    parser.add_argument("--rate", type=float, metavar="R",
                        help="with --publish: recorded pace x R (default 1; 0 = as fast as possible)")
    parser.add_argument("--report", metavar="OUT_DIR",
                        help="also write <bag>.png and a self-contained <bag>.html (verdict, parameters, inputs)")
    parser.add_argument("--annotate", metavar="OUT_BAG",
                        help="also write a copy of the recording with the detector's outputs as topics (MCAP)")


def main(args) -> int:
    """Run the detector over a recording; print the contract's JSON verdict."""
    if args.publish or args.rate is not None:   # live: publish the recording (live_io)
        from ..ros.record_play import cmd_play
        return cmd_play(args)
    import json

    from ..io import param_file

    from ..io.replay import replay_verdict

    det_params, _ = param_file.load(args.params_file)
    if args.report or args.annotate:   # both need the whole output
        from ..io.replay import replay_whole, verdict_of
        if args.annotate:
            from .. import contract
            from ..core.pipeline import METHOD_INPUTS
            from ..io.annotate import check_target, write_annotated
            check_target(args.annotate)  # before the work, not after
        s, out = replay_whole(args.bag, det_params)
        verdict = verdict_of([(s, out)], det_params.detection.sample_time_s)
        if args.report:
            from .report import write_report
            print(f"wrote {write_report(args.report, args.bag, s, out, verdict, det_params)}", file=sys.stderr)
        if args.annotate:
            prefix = write_annotated(args.bag, args.annotate, s, out, det_params.service.status_period_s,
                                     det_params.service.indicator_decimation,
                                     contract.disturbance_layout(METHOD_INPUTS[det_params.detection.method]))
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
