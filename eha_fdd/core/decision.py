"""The jam decision of Section 5.1.4: two thresholds, their AND (or, for sequential tests, the OR
of two or more; or the AND of some ORed with tests that decide alone), and a latch.

Each rule is written once and serves both paths: ``JamLatch.decide`` compares one sample (floats,
``step``) or many (arrays, ``run``); ``jam_index`` finds the first raised sample in either path's
output.
"""
from __future__ import annotations

import operator
from typing import NamedTuple

import numpy as np


class Decision(NamedTuple):
    detect: bool    # i(t), Eq. 5.20: variance of the disturbance rate >= tau (or the method's first test)
    confirm: bool   # mu(t), Eq. 5.25: moving average of |e| >= tau_j (or the method's other tests, AND / OR)
    jam: bool       # latched i AND mu (i OR mu with ``JamLatch.either``); a test deciding alone passes both


class JamLatch:
    """Raise the jam flag when every indicator (with ``either``: one of them) is at or over its
    threshold, or any of the last ``alone`` is; hold it until reset.

    ``armed`` is False while windows fill or the observer settles: no jam is raised
    on a partial window, whatever the indicators say.

    Parameters
    ----------
    thresholds : tuple of float
        One per test, in its indicator's unit: tau of Eq. 5.20 ((N/s)^2 for the variance of the
        rate), then tau_j of Eq. 5.25 (m for the moving average of |e|), or the method's.
    either : bool
        OR the tests instead of ANDing them (the CUSUMs: ``pipeline.LATCH_EITHER``).
    alone : int
        How many of the last tests raise the flag on their own, ORed with the rule over the others
        (``pipeline.LATCH_ALONE``: stall's two tests, or the scaled CUSUM).

    Attributes
    ----------
    jam : bool
        The latched flag.

    """

    def __init__(self, thresholds: tuple[float, ...], either: bool = False, alone: int = 0):
        self.thresholds = tuple(thresholds)
        self.either = either
        self.alone = alone
        self.jam = False

    def reset(self) -> None:
        """Lower the flag (a service call; restarts after gaps keep it)."""
        self.jam = False

    def decide(self, indicators, armed):
        """The threshold tests, unlatched: one sample (floats) or many (arrays).

        Parameters
        ----------
        indicators : sequence of float or of ndarray, shape (N,)
            One per threshold (``pipeline.LATCH_INPUTS``); nan never passes.
        armed : bool or ndarray of bool, shape (N,)
            Whether each sample may decide at all.

        Returns
        -------
        detect, confirm : bool or ndarray of bool, shape (N,)
            i(t), the first test, and mu(t), the others (ANDed, with ``either`` ORed), each False
            where not armed; a test deciding alone (``alone``) that passes sets both.

        """
        # comparisons with nan are False: a nan indicator never raises the flag
        passed = list(map(operator.ge, indicators, self.thresholds))   # Eq. 5.20, Eq. 5.25
        cut = len(passed) - self.alone
        first, *others = passed[:cut]
        confirm = others[0] if others else first    # a method of one test (scaled) confirms itself
        for other in others[1:]:
            confirm = (confirm | other) if self.either else (confirm & other)
        for other in passed[cut:]:
            first, confirm = first | other, confirm | other
        return armed & first, armed & confirm

    def step(self, indicators, armed: bool) -> Decision:
        """One sample: ``decide``, then latch i AND mu (i OR mu with ``either``).

        Parameters
        ----------
        indicators : sequence of float
            One per threshold (see ``decide``).
        armed : bool
            False while windows fill or the observer settles (no decision).

        Returns
        -------
        Decision
            detect, confirm, and the flag after this sample.

        """
        detect, confirm = self.decide(indicators, armed)
        if (detect or confirm) if self.either else (detect and confirm):
            self.jam = True
        return Decision(detect, confirm, self.jam)

    def run(self, indicators, armed: np.ndarray):
        """``step`` over consecutive samples at once (identical results), leaving the same flag.

        Parameters
        ----------
        indicators : sequence of ndarray, shape (N,)
            One per threshold, per sample (see ``decide``).
        armed : ndarray of bool, shape (N,)
            Per sample, as in ``step``.

        Returns
        -------
        detect, confirm, jam : ndarray of bool, shape (N,)

        """
        detect, confirm = self.decide(indicators, armed)
        # the latch: raised at the first sample with both (either), held from there (and from before)
        jam = np.logical_or.accumulate((detect | confirm) if self.either else (detect & confirm)) | self.jam
        if len(jam):
            self.jam = bool(jam[-1])
        return detect, confirm, jam


def jam_index(jam: np.ndarray) -> int:
    """The first sample with the flag raised, or -1 if it never is.

    Parameters
    ----------
    jam : ndarray of bool, shape (N,)
        The latched flag per sample (``Detector.run``'s ``jam``).

    Returns
    -------
    int

    """
    first = int(np.argmax(jam)) if len(jam) else 0
    return first if len(jam) and jam[first] else -1
