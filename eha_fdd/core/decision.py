"""The jam decision of Section 5.1.4: two thresholds, their AND, and a latch."""
from __future__ import annotations

from typing import NamedTuple


class Decision(NamedTuple):
    detect: bool    # i(t), Eq. 5.20: variance of the disturbance rate >= tau (or method flow's indicator)
    confirm: bool   # mu(t), Eq. 5.25: moving average of |e| >= tau_j
    jam: bool       # latched i AND mu


class JamLatch:
    """Raise the jam flag when both indicators are at or over threshold; hold it until reset.

    ``armed`` is False while windows fill or the observer settles: no jam is raised
    on a partial window, whatever the indicators say.
    """

    def __init__(self, detect_threshold: float, error_threshold: float):
        self.detect_threshold = detect_threshold
        self.error_threshold = error_threshold
        self.jam = False

    def reset(self) -> None:
        self.jam = False

    def step(self, indicator: float, error_mean: float, armed: bool) -> Decision:
        # comparisons with nan are False: a nan indicator never raises the flag
        detect = armed and indicator >= self.detect_threshold
        confirm = armed and error_mean >= self.error_threshold
        if detect and confirm:
            self.jam = True
        return Decision(detect, confirm, self.jam)
