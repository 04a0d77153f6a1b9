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
    """``tqdm`` over ``iterable`` when enabled; otherwise a disabled one (no output, no cost to speak
    of), without importing tqdm (~25 ms of a replay's start-up).
    """
    if not _enabled:
        return _Off(iterable)
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr,
                leave=False, mininterval=0.25, dynamic_ncols=True)


class _Off:
    """What a disabled ``tqdm`` does: iterates ``iterable``, counts nothing, shows nothing."""

    def __init__(self, iterable):
        self.iterable = iterable

    def __iter__(self):
        return iter(self.iterable)

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass
