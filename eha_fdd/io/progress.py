"""Progress bars (tqdm) on stderr for the long commands: shown only on a terminal and never with
``--json``, so piped and scripted output stays exactly what it was.
"""
from __future__ import annotations

import sys

_enabled = False


def enable(on: bool) -> None:
    """Called once by the CLI: bars appear only if ``on`` and stderr is a terminal."""
    global _enabled
    _enabled = on and sys.stderr.isatty()


def bar(iterable=None, total: int | None = None, desc: str | None = None, unit: str = "it"):
    """``tqdm`` over ``iterable`` when enabled; a disabled one (no output, no cost to speak of) otherwise."""
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=not _enabled, file=sys.stderr,
                leave=False, mininterval=0.25, dynamic_ncols=True)
