"""Pairing the four input topics by ``header.stamp``: one rule for live, replayed and offline input.

Parts arrive on separate topics in any order. Samples are released strictly in
stamp order as soon as they are complete; an incomplete sample is given up
(dropped) once a complete sample more than ``reorder_window_ns`` newer exists, or
when more than ``limit`` samples are pending. A part for a stamp at or before the
last released one is late and dropped; a second part for the same stamp and topic
is a duplicate and dropped (each late or duplicated sample counted once, however
many of its parts repeat); a complete sample with a non-finite value is dropped.
"""
from __future__ import annotations

import math
from collections import deque


class StampPairer:
    def __init__(self, n_parts: int, reorder_window_ns: int, limit: int):
        self.n = n_parts
        self.window = reorder_window_ns
        self.limit = limit
        self.pending: dict[int, list] = {}
        self.complete: set[int] = set()
        self.last: int | None = None
        self.released = 0
        self.dropped = 0
        self._rejected: set[int] = set()   # stamps already counted as dropped

    def add(self, stamp: int, index: int, value: float) -> list[tuple[int, list]]:
        """Record one part; return the samples (stamp, values) released by it, in stamp order."""
        if self.last is not None and stamp <= self.last:
            self._drop(stamp)
            return []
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
                if all(math.isfinite(v) for v in values):
                    self.released += 1
                    out.append((oldest, values))
                else:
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
        gap = self.last is not None and stamp - self.last > self.max_gap_ns
        self.last = stamp
        self.gaps += gap
        return gap


class OptionalJoin:
    """Joins optional parts (the chamber pressures) by stamp to samples the ``StampPairer`` has
    released, without ever blocking them: a sample waits for its optional parts only while
    those streams are live (a part arrived within ``timeout_ns`` of the caller's clock), and
    at most until a sample ``window_ns`` newer has been released -- then it goes on without
    them. Released in order as (stamp, values, optional values or None)."""

    def __init__(self, n_parts: int, window_ns: int, timeout_ns: int):
        self.parts: list[dict[int, float]] = [{} for _ in range(n_parts)]
        self.window = window_ns
        self.timeout = timeout_ns
        self.waiting: deque[tuple[int, list]] = deque()
        self.last_part_ns: int | None = None
        self.joined = 0        # samples released with their optional parts
        self.without = 0       # samples released without

    def live(self, now_ns: int) -> bool:
        return self.last_part_ns is not None and now_ns - self.last_part_ns <= self.timeout

    def add_part(self, stamp: int, index: int, value: float, now_ns: int) -> list[tuple[int, list, list | None]]:
        part = self.parts[index]
        if len(part) > 10_000:   # stamps that never match a sample (another clock): do not grow
            part.clear()
        part.setdefault(stamp, value)
        self.last_part_ns = now_ns
        return self.flush(now_ns)

    def add_sample(self, stamp: int, values: list, now_ns: int) -> list[tuple[int, list, list | None]]:
        self.waiting.append((stamp, values))
        return self.flush(now_ns)

    def flush(self, now_ns: int) -> list[tuple[int, list, list | None]]:
        """Release what may go now (also call it periodically: streams time out without a message)."""
        out = []
        live = self.live(now_ns)
        while self.waiting:
            stamp, values = self.waiting[0]
            optional = [p.get(stamp) for p in self.parts]
            complete = None not in optional
            if not (complete or not live or self.waiting[-1][0] - stamp > self.window):
                break
            self.waiting.popleft()
            if complete:
                self.joined += 1
            else:
                self.without += 1
            out.append((stamp, values, optional if complete else None))
        if out:   # parts at or before the last released stamp can never join
            last = out[-1][0]
            for p in self.parts:
                for s in [s for s in p if s <= last]:
                    del p[s]
        return out
