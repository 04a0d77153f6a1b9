"""The jam decision of Section 5.1.4: two thresholds, their AND (or, for two sequential tests, their
OR), and a latch.

Each rule is written once and serves both paths: ``JamLatch.decide`` compares one sample (floats,
``step``) or many (arrays, ``run``); ``jam_index`` finds the first raised sample in either path's
output.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Decision(NamedTuple):
    detect: bool    # i(t), Eq. 5.20: variance of the disturbance rate >= tau (or method flow's indicator)
    confirm: bool   # mu(t), Eq. 5.25: moving average of |e| >= tau_j
    jam: bool       # latched i AND mu (i OR mu with ``JamLatch.either``)


class JamLatch:
    """Raise the jam flag when both indicators (with ``either``: one of them) are at or over
    threshold; hold it until reset.

    ``armed`` is False while windows fill or the observer settles: no jam is raised
    on a partial window, whatever the indicators say.

    Parameters
    ----------
    detect_threshold : float
        tau of Eq. 5.20, in the first indicator's unit ((N/s)^2 for the variance of the rate).
    error_threshold : float
        tau_j of Eq. 5.25, in the second indicator's unit (m for the moving average of |e|).
    either : bool
        OR the two tests instead of ANDing them (two CUSUMs: ``pipeline.LATCH_EITHER``).

    Attributes
    ----------
    jam : bool
        The latched flag.

    """

    def __init__(self, detect_threshold: float, error_threshold: float, either: bool = False):
        self.detect_threshold = detect_threshold
        self.error_threshold = error_threshold
        self.either = either
        self.jam = False

    def reset(self) -> None:
        """Lower the flag (a service call; restarts after gaps keep it)."""
        self.jam = False

    def decide(self, indicator, error_mean, armed):
        """The two threshold tests, unlatched: one sample (floats) or many (arrays).

        Parameters
        ----------
        indicator : float or ndarray, shape (N,)
            First indicator (``pipeline.LATCH_INPUTS``); nan never passes.
        error_mean : float or ndarray, shape (N,)
            Second indicator; nan never passes.
        armed : bool or ndarray of bool, shape (N,)
            Whether each sample may decide at all.

        Returns
        -------
        detect, confirm : bool or ndarray of bool, shape (N,)
            i(t) and mu(t), each False where not armed.

        """
        # comparisons with nan are False: a nan indicator never raises the flag
        detect = armed & (indicator >= self.detect_threshold)     # i(t), Eq. 5.20
        confirm = armed & (error_mean >= self.error_threshold)    # mu(t), Eq. 5.25
        return detect, confirm

    def step(self, indicator: float, error_mean: float, armed: bool) -> Decision:
        """One sample: ``decide``, then latch i AND mu (i OR mu with ``either``).

        Parameters
        ----------
        indicator, error_mean : float
            The two indicators (see ``decide``).
        armed : bool
            False while windows fill or the observer settles (no decision).

        Returns
        -------
        Decision
            detect, confirm, and the flag after this sample.

        """
        detect, confirm = self.decide(indicator, error_mean, armed)
        if (detect or confirm) if self.either else (detect and confirm):
            self.jam = True
        return Decision(detect, confirm, self.jam)

    def run(self, indicator: np.ndarray, error_mean: np.ndarray, armed: np.ndarray):
        """``step`` over consecutive samples at once (identical results), leaving the same flag.

        Parameters
        ----------
        indicator, error_mean : ndarray, shape (N,)
            The two indicators per sample (see ``decide``).
        armed : ndarray of bool, shape (N,)
            Per sample, as in ``step``.

        Returns
        -------
        detect, confirm, jam : ndarray of bool, shape (N,)

        """
        detect, confirm = self.decide(indicator, error_mean, armed)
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
