"""Worst-case false-alarm search: the jam margin agrees with the latch."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.bench.table import detect
from eha_fdd.core.params import DetectorParams
from eha_fdd.core.pipeline import LATCH_INPUTS, jam_margin


@pytest.fixture(scope="module")
def runs():
    """Case 5 jammed and free at the same 14 kN, shortened to 3 s of motion."""
    return [simulate(with_(table_case(5, counterpart=c), end_s=23.0)) for c in (False, True)]


def _params(method: str, **thresholds) -> DetectorParams:
    d = DetectorParams()
    return replace(d, detection=replace(d.detection, method=method, **thresholds))


@pytest.mark.parametrize("method", sorted(LATCH_INPUTS))
def test_margin_is_at_least_one_exactly_when_the_latch_rises(runs, method):
    outcomes = set()
    for sig in runs:
        p = _params(method)
        out = detect(sig, p)
        margin = jam_margin(out, p.detection)
        assert (margin >= 1.0) == bool(out["jam"].any())
        outcomes.add(margin >= 1.0)
        # thresholds at the indicators of the closest sample: margin exactly 1, and the flag rises;
        # one ulp higher on the first threshold, margin and latch agree again
        first, first_tau, second, second_tau = LATCH_INPUTS[method]
        ratio = np.minimum(out[first] / getattr(p.detection, first_tau), out[second] / getattr(p.detection, second_tau))
        k = int(np.nanargmax(np.where(out["armed"], ratio, np.nan)))
        if out[first][k] <= 0 or out[second][k] <= 0:
            continue
        edge = {first_tau: float(out[first][k]), second_tau: float(out[second][k])}
        for taus, expect_one in ((edge, True), ({**edge, first_tau: np.nextafter(edge[first_tau], np.inf)}, None)):
            q = _params(method, **taus)
            out_q = detect(sig, q)
            margin_q = jam_margin(out_q, q.detection)
            if expect_one:
                assert margin_q == 1.0 and out_q["jam"].any()
            assert (margin_q >= 1.0) == bool(out_q["jam"].any())
    assert outcomes == {True, False}, "the runs should give one flag and one quiet run"

