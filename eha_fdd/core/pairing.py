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
from collections import deque

import numpy as np


class StampPairer:
    """Pairs parts of samples by stamp, by the rules of the module docstring.

    Parameters
    ----------
    n_parts : int
        Parts per sample (topics).
    reorder_window_ns : int
        An incomplete sample is given up once a complete one this much newer [ns] exists.
    limit : int
        Most samples pending at once.
    bounds : tuple of float, optional
        One absolute plausibility limit per part, in its unit; none by default.
    restart_ns : int, optional
        A part this much older [ns] than the last released sample restarts pairing
        (new time base); without it such parts are late.

    Attributes
    ----------
    released, dropped, implausible, restarts : int
        Samples released, dropped (implausible ones among them), and time-base restarts.
    last : int or None
        Stamp [ns] of the last sample released or given up.

    """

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
        """Record one part.

        Parameters
        ----------
        stamp : int
            Its sample's stamp [ns].
        index : int
            Which part (0 .. n_parts - 1).
        value : float
            The part's value, in its topic's unit.

        Returns
        -------
        list of (int, list of float)
            The samples (stamp, n_parts values) it releases, in stamp order.

        """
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

    def add_many(self, stamps, indices, values) -> tuple[np.ndarray, np.ndarray]:
        """``add`` for many parts in arrival order.

        Where the batch is regular -- no part late or repeated, no sample given up (by the reorder
        window or the pending limit) -- the result is simply the completed samples in stamp order,
        computed on arrays. A batch that is not is halved, and each half added the same way, so
        that only the irregular parts' neighbourhoods (pieces of at most ``PIECE`` parts) go part
        by part through ``add``: a recording losing a part now and then pairs almost all on arrays.
        Both give the same samples, counts and state (tested).

        Parameters
        ----------
        stamps : array_like of int, shape (M,)
            [ns]
        indices : array_like of int, shape (M,)
            Which part each is (as ``add``'s ``index``).
        values : array_like of float, shape (M,)
            The parts' values.

        Returns
        -------
        stamps : ndarray of int64, shape (K,)
            The released samples' stamps [ns].
        values : ndarray, shape (K, n_parts)

        """
        pieces: list[tuple[np.ndarray, np.ndarray]] = []
        self._add_halves(np.asarray(stamps, dtype=np.int64), np.asarray(indices, dtype=np.int64),
                         np.asarray(values, dtype=float), pieces)
        if len(pieces) == 1:
            return pieces[0]
        return np.concatenate([p[0] for p in pieces]), np.concatenate([p[1] for p in pieces])

    PIECE = 64   # parts below which an irregular piece goes part by part rather than halved again

    def _add_halves(self, stamps, indices, values, pieces):
        """``add_many``'s rule: the parts on arrays if regular, else halved; releases appended to ``pieces``."""
        if not self.complete:   # (a complete sample waiting behind an incomplete one: not regular)
            fast = self._add_regular(stamps, indices, values)
            if fast is not None:
                pieces.append(fast)
                return
        if len(stamps) > self.PIECE:
            half = len(stamps) // 2
            self._add_halves(stamps[:half], indices[:half], values[:half], pieces)
            self._add_halves(stamps[half:], indices[half:], values[half:], pieces)
            return
        rows = [r for s, i, v in zip(stamps.tolist(), indices.tolist(), values.tolist()) for r in self.add(s, i, v)]
        pieces.append((np.array([r[0] for r in rows], dtype=np.int64),
                       np.array([r[1] for r in rows], dtype=float).reshape(len(rows), self.n)))

    def _add_regular(self, stamps, indices, values):
        """The batch on arrays, or None if it is not regular (see ``add_many``)."""
        # the pending parts first: fed again to an empty pairer they rebuild the same pending state
        held = [(s, i, v) for s, parts in self.pending.items() for i, v in enumerate(parts) if v is not None]
        if held:
            hs, hi, hv = (np.array(c) for c in zip(*held))
            stamps = np.concatenate([hs.astype(np.int64), stamps])
            indices = np.concatenate([hi.astype(np.int64), indices])
            values = np.concatenate([hv.astype(float), values])
        n_events = len(stamps)
        if n_events == 0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, self.n))
        if self.last is not None and stamps.min() <= self.last:
            return None   # late parts
        # (a stamp already counted dropped and newer than ``last`` is a pending sample given a repeated
        # part: counted once, it completes or not as any other, and a further repeat is found below)
        # one sort by (stamp, part) gives the samples, repeated parts, and each sample's first and last event:
        # of one key, stable (timsort: fast on parts arriving nearly in stamp order), where it fits in int64
        low = int(stamps.min())
        if (int(stamps.max()) - low) < (2**63 - 1) // self.n:
            order = np.argsort((stamps - low) * self.n + indices, kind="stable")
        else:
            order = np.lexsort((indices, stamps))
        st, ix = stamps[order], indices[order]
        new_stamp = np.empty(n_events, dtype=bool)
        new_stamp[0] = True
        np.not_equal(st[1:], st[:-1], out=new_stamp[1:])
        if np.any(~new_stamp[1:] & (ix[1:] == ix[:-1])):
            return None   # a repeated part
        starts = np.flatnonzero(new_stamp)
        uniq = st[starts]
        inverse = np.empty(n_events, dtype=np.int64)
        inverse[order] = np.cumsum(new_stamp) - 1
        counts = np.diff(np.append(starts, n_events))
        first = np.minimum.reduceat(order, starts)
        last_part = np.maximum.reduceat(order, starts)
        done = counts == self.n
        m = int(np.flatnonzero(done)[-1]) + 1 if done.any() else 0     # the complete samples: the first m
        if not done[:m].all():
            return None   # an incomplete sample older than a complete one: it waits, or is given up
        finish = last_part[:m]                         # event completing each complete sample
        release = np.maximum.accumulate(finish)        # released once it and all older ones are complete
        # no sample given up: none still incomplete while one more than the window newer is complete
        older = np.searchsorted(uniq[:m], uniq[:m] - self.window, side="left")
        if np.any((older > 0) & (release[np.maximum(older - 1, 0)] > finish)):
            return None
        # pending after each event (before its releases) within the limit: samples begun by then, less
        # those released before it
        begun = np.bincount(first, minlength=n_events).cumsum()
        released_by = np.bincount(release, minlength=n_events).cumsum()
        if (begun[0] > self.limit or (n_events > 1 and (begun[1:] - released_by[:-1]).max() > self.limit)):
            return None
        cell = inverse * self.n + indices             # (sample, part) in the tables, flat: 1-D indexing is faster
        table = np.full((len(uniq), self.n), np.nan)
        table.ravel()[cell] = values
        out_stamps, out_values = uniq[:m], table[:m]
        finite = np.isfinite(out_values).all(axis=1)
        ok = finite & (np.abs(out_values) <= np.asarray(self.bounds)).all(axis=1)
        self.implausible += int((finite & ~ok).sum())
        for s in out_stamps[~ok].tolist():
            self._drop(s)
        if len(out_stamps):
            self.last = int(out_stamps[-1])
        self.released += int(ok.sum())
        have = np.zeros((len(uniq), self.n), dtype=bool)
        have.ravel()[cell] = True
        self.pending = {int(s): [float(v) if h else None for v, h in zip(row, mask)]
                        for s, row, mask in zip(uniq[m:].tolist(), table[m:].tolist(), have[m:].tolist())}
        return out_stamps[ok], out_values[ok]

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
        """End of input: release what is complete, drop what never completed.

        Returns
        -------
        list of (int, list of float)
            As ``add``.

        """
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
    """Tells when consecutive sample stamps are more than ``max_gap_ns`` apart, either way:
    after such a gap (a sensor or node restart, a stamp jump forward or back) the observer state
    is stale and the windows hold data of another time, so both restart -- and no jam is raised
    until they have refilled.

    ``check`` takes one stamp (the live nodes, the exact ``Detector.run``), ``restarts`` an array
    (the fast path); both apply ``jumped`` and leave ``last`` and ``gaps`` alike.

    Parameters
    ----------
    max_gap_ns : int
        Largest |stamp difference| [ns] between consecutive samples that is not a gap.

    Attributes
    ----------
    last : int or None
        Stamp [ns] of the last sample seen, None before the first.
    gaps : int
        Gaps seen so far.

    """

    def __init__(self, max_gap_ns: int):
        self.max_gap_ns = max_gap_ns
        self.last: int | None = None
        self.gaps = 0

    def jumped(self, stamp_ns, previous_ns):
        """The gap rule: True where ``stamp_ns`` is more than ``max_gap_ns`` from ``previous_ns``.

        A jump back counts as one too (a restarted rig or replay with a new time base).

        Parameters
        ----------
        stamp_ns, previous_ns : int or ndarray of int64, shape (N,)
            Stamps [ns] and the stamps of the samples before them.

        Returns
        -------
        bool or ndarray of bool, shape (N,)

        """
        return abs(stamp_ns - previous_ns) > self.max_gap_ns

    def check(self, stamp: int) -> bool:
        """One sample: True if it follows a gap (never for the first sample).

        Parameters
        ----------
        stamp : int
            The sample's stamp [ns].

        Returns
        -------
        bool

        """
        gap = self.last is not None and self.jumped(stamp, self.last)
        self.last = stamp
        self.gaps += gap
        return gap

    def restarts(self, stamps_ns) -> np.ndarray:
        """``check`` over consecutive samples at once.

        Parameters
        ----------
        stamps_ns : array_like of int, shape (N,)
            The samples' stamps [ns], in arrival order.

        Returns
        -------
        ndarray of bool, shape (N,)
            True at each sample that follows a gap.

        """
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        if not len(stamps):
            return np.zeros(0, dtype=bool)
        previous = np.concatenate([[stamps[0] if self.last is None else self.last], stamps[:-1]])
        gap = self.jumped(stamps, previous)
        self.last = int(stamps[-1])
        self.gaps += int(gap.sum())
        return gap


class OptionalJoin:
    """Joins optional parts (the chamber pressures) by stamp to samples the ``StampPairer`` has
    released, without ever blocking them: a sample waits for its optional parts only while
    those streams are live (a part arrived within ``timeout_ns`` of the caller's clock), and
    at most until a sample ``window_ns`` newer has been released -- then it goes on without
    them. Released in order as (stamp, values, optional values or None).

    Parameters
    ----------
    n_parts : int
        Optional parts per sample.
    window_ns : int
        Longest wait [ns, in stamp time] for a sample's optional parts.
    timeout_ns : int
        A stream is live while a part arrived within this long [ns, caller's clock].

    """

    def __init__(self, n_parts: int, window_ns: int, timeout_ns: int):
        self.parts: list[dict[int, float]] = [{} for _ in range(n_parts)]
        self.window = window_ns
        self.timeout = timeout_ns
        self.waiting: deque[tuple[int, list]] = deque()
        self.last_part_ns: int | None = None
        self.joined = 0        # samples released with their optional parts
        self.without = 0       # samples released without

    def live(self, now_ns: int) -> bool:
        """Whether an optional part arrived within ``timeout_ns`` of ``now_ns`` [ns]."""
        return self.last_part_ns is not None and now_ns - self.last_part_ns <= self.timeout

    def add_part(self, stamp: int, index: int, value: float, now_ns: int) -> list[tuple[int, list, list | None]]:
        """Record an optional part.

        Parameters
        ----------
        stamp : int
            [ns]
        index : int
            Which optional part.
        value : float
            The part's value, in its topic's unit.
        now_ns : int
            The caller's clock [ns].

        Returns
        -------
        list of (int, list, list or None)
            Samples released now (see ``flush``).

        """
        part = self.parts[index]
        if len(part) > 10_000:   # stamps that never match a sample (another clock): do not grow
            part.clear()
        part.setdefault(stamp, value)
        self.last_part_ns = now_ns
        return self.flush(now_ns)

    def add_sample(self, stamp: int, values: list, now_ns: int) -> list[tuple[int, list, list | None]]:
        """Queue a sample the ``StampPairer`` released; see ``add_part`` for the arguments and result."""
        self.waiting.append((stamp, values))
        return self.flush(now_ns)

    def flush(self, now_ns: int) -> list[tuple[int, list, list | None]]:
        """Release what may go now (also call it periodically: streams time out without a message).

        Parameters
        ----------
        now_ns : int
            The caller's clock [ns].

        Returns
        -------
        list of (int, list, list or None)
            (stamp [ns], values, optional values or None), in stamp order.

        """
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
