"""eha-fdd params: print (or write) the parameter file, and with --markdown the reference table."""
from __future__ import annotations

import sys
from pathlib import Path


NAME = "params"
HELP = "print the parameter file with units and sources"


def add_arguments(parser) -> None:
    parser.add_argument("--write", metavar="FILE", help="write it to FILE instead")
    parser.add_argument("--markdown", metavar="FILE.md",
                        help="write the parameter reference table (docs/parameters.md)")


def main(args) -> int:
    """Print (or write) the parameter file, and with --markdown the reference table, from the declarations."""
    from ..io import param_file

    det, bench = param_file.load(args.params_file)
    text = param_file.render(det, bench)
    if args.markdown:
        Path(args.markdown).write_text(param_file.render_markdown(det, bench))
    if args.write:
        Path(args.write).write_text(text)
    elif not args.markdown:
        sys.stdout.write(text)
    return 0
