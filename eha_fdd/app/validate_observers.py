"""eha-fdd validate-observers: Section 5.1.3's observer validation run: figures and the error table, both EHA modes."""
from __future__ import annotations

import sys
from pathlib import Path


NAME = "validate-observers"
HELP = "Section 5.1.3 observer validation: figures, error table"


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="out/validation", metavar="DIR")


def main(args) -> int:
    """Section 5.1.3's observer validation run: figures and the error table, both EHA modes."""
    from ..io import param_file
    from ..studies.validation import validate

    det_params, bench_params = param_file.load(args.params_file)
    out = Path(args.out)
    result = validate(det_params, bench_params, out)
    print((out / "validation.md").read_text(), end="")
    print(f"\nwrote validation.md, validation.json and {len(result['figures'])} figures in {out}", file=sys.stderr)
    return 0
