"""Pairing the four input topics by ``header.stamp``: one rule for live, replayed and offline input.

Parts arrive on separate topics in any order. Samples are released strictly in
stamp order as soon as they are complete; an incomplete sample is given up
(dropped) once a complete sample more than ``reorder_window_ns`` newer exists, or
when more than ``limit`` samples are pending. A part for a stamp at or before the
last released one is late and dropped; a second part for the same stamp and topic
is a duplicate and dropped (each late or duplicated sample counted once, however
many of its parts repeat); a complete sample with a non-finite value, or one beyond its
plausibility bound (``bounds``: one absolute limit per part), is dropped. A part more than
``restart_ns`` older than the last released sample means the source restarted with a new time
base (a rig or replay restart): what is pending is dropped and pairing starts afresh.
"""
from __future__ import annotations

import math


class StampPairer:
    def __init__(self, n_parts: int, reorder_window_ns: int, limit: int,
                 bounds: tuple[float, ...] | None = None, restart_ns: int | None = None):
        self.n = n_parts
        self.window = reorder_window_ns
        self.limit = limit
        self.bounds = bounds or (math.inf,) * n_parts
        self.restart_ns = restart_ns
        self.implausible = 0   # of dropped: finite but beyond a bound
        self.restarts = 0
        self.pending: dict[int, list] = {}
        self.complete: set[int] = set()
        self.last: int | None = None
        self.released = 0
        self.dropped = 0
        self._rejected: set[int] = set()   # stamps already counted as dropped

    def add(self, stamp: int, index: int, value: float) -> list[tuple[int, list]]:
        """Record one part; return the samples (stamp, values) released by it, in stamp order."""
        if self.last is not None and stamp <= self.last:
            if self.restart_ns is None or self.last - stamp <= self.restart_ns:
                self._drop(stamp)
                return []
            for old in list(self.pending):   # samples of the old time base never complete now
                self._drop(old)
            self.pending.clear()
            self.complete.clear()
            self._rejected.clear()
            self.last = None
            self.restarts += 1
        parts = self.pending.get(stamp)
        if parts is None:
            parts = self.pending[stamp] = [None] * self.n
        elif parts[index] is not None:
            self._drop(stamp)
            return []
        parts[index] = value
        if None not in parts:
            self.complete.add(stamp)
        return self._release()

    def _drop(self, stamp: int) -> None:
        """Count a dropped sample once, however many of its parts arrive (late or again)."""
        if stamp not in self._rejected:
            if len(self._rejected) > 10_000:
                self._rejected.clear()
            self._rejected.add(stamp)
            self.dropped += 1

    def _release(self) -> list[tuple[int, list]]:
        out = []
        while self.pending:
            oldest = min(self.pending)
            if oldest in self.complete:
                values = self.pending.pop(oldest)
                self.complete.discard(oldest)
                self.last = oldest
                if all(math.isfinite(v) and abs(v) <= b for v, b in zip(values, self.bounds)):
                    self.released += 1
                    out.append((oldest, values))
                else:
                    self.implausible += all(math.isfinite(v) for v in values)
                    self._drop(oldest)
                continue
            newest = max(self.complete) if self.complete else None
            if len(self.pending) > self.limit or (newest is not None and newest - oldest > self.window):
                del self.pending[oldest]   # never completed in time
                self.last = oldest
                self._drop(oldest)
                continue
            break
        return out

    def finish(self) -> list[tuple[int, list]]:
        """End of input: release what is complete, drop what never completed."""
        out = []
        while self.pending:
            oldest = min(self.pending)
            if oldest in self.complete:
                out += self._release()
            else:
                del self.pending[oldest]
                self.last = oldest
                self._drop(oldest)
        return out


class GapWatch:
    """Tells when consecutive sample stamps are more than ``max_gap_ns`` apart: after such a gap
    (a sensor or node restart, a stamp jump) the observer state is stale and the windows hold
    data of another time, so both restart -- and no jam is raised until they have refilled."""

    def __init__(self, max_gap_ns: int):
        self.max_gap_ns = max_gap_ns
        self.last: int | None = None
        self.gaps = 0

    def check(self, stamp: int) -> bool:
        gap = self.last is not None and abs(stamp - self.last) > self.max_gap_ns   # a jump back too
        self.last = stamp
        self.gaps += gap
        return gap
