"""eha-fdd: the command line for machines without the ros2 CLI.

One module per command in this package (``NAME``, ``HELP``, ``add_arguments``, ``main``); this
one builds the parser from them and turns bad input into one line on stderr and exit 2.
"""
from __future__ import annotations

import argparse
import sys

from ..core.spec import ParameterError
from ..io.recordings import RecordingError
from . import (calibrate, demo, evaluate, operating, params, plot, record, reindex, replay, run, screen, simulate,
               table, tail_study, validate_observers, worst_case)

# in the order of ``eha-fdd --help``
COMMANDS = (demo, params, simulate, replay, screen, record, reindex, table, plot, validate_observers, calibrate, run,
            evaluate, worst_case, operating, tail_study)
# commands that take no parameter file: they only move messages
WITHOUT_PARAMS = (record, reindex)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eha-fdd", description="Jam detection for electro-hydrostatic actuators.")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        p = sub.add_parser(command.NAME, help=command.HELP)
        command.add_arguments(p)
        if command not in WITHOUT_PARAMS:
            p.add_argument("--params-file", metavar="FILE.yaml", help="ROS 2 parameter file (node: ros__parameters:)")
        p.set_defaults(func=command.main)
    return parser


def fail(message: str) -> int:
    print(f"eha-fdd: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from ..io import progress

    progress.enable(not getattr(args, "json", False))
    try:
        return args.func(args)
    except (ParameterError, RecordingError) as exc:
        return fail(str(exc))
    except OSError as exc:  # writing an output file
        return fail(f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": "))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
