"""Fast and exact ``Detector.run`` agree on any stamp sequence (issue 13): gaps forward, jumps back
within and beyond ``service.max_gap_s`` (both edges), repeated stamps, small and large, with the
fast run split in two calls at any sample. hypothesis, derandomized as in test_properties.py:
every run checks the same examples and a failure reproduces.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha_fdd.core.batch import FAST_RTOL
from eha_fdd.core.decision import JamLatch, jam_index
from eha_fdd.core.pairing import GapWatch
from eha_fdd.core.params import DetectionParams, DetectorParams, ObserverParams, ServiceParams
from eha_fdd.core.pipeline import BATCH_FIELDS, Detector

PROPERTY = settings(max_examples=60, derandomize=True, deadline=None, database=None)
DECISIONS = ("armed", "detect", "confirm", "jam")
MAX_GAP_NS = int(round(ServiceParams().max_gap_s * 1e9))
T_NS = 1_000_000
N = 1500                # 7.5-9 s of the run below: the lock engages at sample 500
LOCK = 500
# one stamp step: beyond max_gap either way (a restart), within it (none: repeats, small steps
# back, late samples), and the edges, where max_gap itself is no gap
STEP = st.one_of(st.integers(MAX_GAP_NS + 1, 10_000_000_000), st.integers(-10_000_000_000, -MAX_GAP_NS - 1),
                 st.integers(-MAX_GAP_NS, MAX_GAP_NS),
                 st.sampled_from([MAX_GAP_NS, MAX_GAP_NS + 1, -MAX_GAP_NS, -MAX_GAP_NS - 1]))


def detection(method: str) -> DetectionParams:
    """Short windows and warm-up, so the detector re-arms tens of samples after a restart and
    restarts anywhere change decisions; thresholds at which every method raises the flag after
    the lock, never before it, on the run without gaps (checked below).
    """
    return DetectionParams(method=method, variance_window=40, error_window=40, flow_window=20, warmup_s=0.04,
                           variance_threshold_n2_per_s2=3e7, flow_threshold_m_per_s=1.5e-3, error_threshold_m=3e-4)


def params(structure: str, method: str) -> DetectorParams:
    return DetectorParams(observer=ObserverParams(structure=structure), detection=detection(method))


@pytest.fixture(scope="module")
def locked(sim):
    """The linear plant at 14 kN with a 0.5 mm 1 Hz reference, locked at 8 s; 7.5-9 s of it."""
    run = sim.simulate(lambda t: 14e3 * np.clip((t - 1.0) / 0.5, 0.0, 1.0), 9.0,
                       reference=lambda t: 0.5e-3 * np.sin(2 * np.pi * (t - 2.0)) * (t >= 2.0),
                       position_noise=(1e-6, 0.3e-6), speed_noise=0.05, seed=2, jam_at_s=8.0)
    cols = [a[7500:7500 + N] for a in (run.torque_n_m, run.position_m, run.speed_rad_per_s, run.reference_m)]
    # not trivial: each method decides in the window
    for method in ("thesis", "flow", "stall", "cusum", "scaled", "stall_or_scaled"):
        k = Detector(params("augmented", method)).run(*cols)["jam_index"]
        assert LOCK < k < N, method
    return cols


@PROPERTY
@given(structure=st.sampled_from(["augmented", "thesis"]),
       method=st.sampled_from(["thesis", "flow", "stall", "cusum", "scaled", "stall_or_scaled"]),
       steps=st.dictionaries(st.integers(1, N - 1), STEP, max_size=8), cut=st.integers(0, N))
def test_fast_and_exact_agree_on_any_stamp_sequence(locked, structure, method, steps, cut):
    cols = locked
    step = np.full(N, T_NS, dtype=np.int64)
    for k, ns in steps.items():
        step[k] = ns
    stamps = 100_000_000_000 + np.cumsum(step)
    det_exact, det_fast = Detector(params(structure, method)), Detector(params(structure, method))
    exact = det_exact.run(*cols, stamps_ns=stamps)
    parts = [det_fast.run(*(c[a:b] for c in cols), stamps_ns=stamps[a:b], fast=True) for a, b in ((0, cut), (cut, N))]
    fast = {name: np.concatenate([p[name] for p in parts]) for name in BATCH_FIELDS}
    first, second = parts[0]["jam_index"], parts[1]["jam_index"]
    assert (first if first >= 0 else cut + second if second >= 0 else -1) == exact["jam_index"]
    for name in DECISIONS:
        assert np.array_equal(exact[name], fast[name]), name
    for name in set(BATCH_FIELDS) - set(DECISIONS):
        x, y = exact[name], fast[name]
        finite = np.isfinite(x)
        assert np.array_equal(finite, np.isfinite(y)), name
        scale = np.max(np.abs(x[finite]), initial=0.0)
        assert np.max(np.abs(x[finite] - y[finite]), initial=0.0) <= FAST_RTOL * scale, name
    # both restarted wherever consecutive stamps are more than max_gap apart, either way
    assert det_exact.gaps.gaps == det_fast.gaps.gaps == np.count_nonzero(np.abs(step[1:]) > MAX_GAP_NS)
    assert det_exact.gaps.last == det_fast.gaps.last == int(stamps[-1])
    assert det_exact.evaluator.latch.jam == det_fast.evaluator.latch.jam


@PROPERTY
@given(stamps=st.lists(st.integers(-10**12, 10**12) | st.integers(0, 3 * MAX_GAP_NS), max_size=60),
       cut=st.integers(0, 60))
def test_gap_restarts_equal_check_sample_by_sample(stamps, cut):
    """The array form of the gap rule gives check()'s answers and leaves the same last and gaps."""
    one, many = GapWatch(MAX_GAP_NS), GapWatch(MAX_GAP_NS)
    expected = [one.check(s) for s in stamps]
    got = np.concatenate([many.restarts(stamps[:cut]), many.restarts(stamps[cut:])])
    assert got.tolist() == expected
    assert (many.last, many.gaps) == (one.last, one.gaps)


INDICATOR = st.one_of(st.floats(0.0, 2.0), st.just(float("nan")), st.just(float("inf")))


@PROPERTY
@given(rows=st.lists(st.tuples(INDICATOR, INDICATOR, INDICATOR, st.booleans()), max_size=60),
       cut=st.integers(0, 60), held=st.booleans(), either=st.booleans(), tests=st.sampled_from([2, 3]))
def test_latch_run_equals_step_sample_by_sample(rows, cut, held, either, tests):
    """JamLatch.run decides and latches as step() does, from a raised flag too, in any cut, ANDing
    or ORing (``either``) its two or three tests.
    """
    one, many = JamLatch((1.0, 1.0, 0.5)[:tests], either), JamLatch((1.0, 1.0, 0.5)[:tests], either)
    one.jam = many.jam = held
    expected = [tuple(one.step(r[:tests], r[3])) for r in rows]
    cols = [np.array([r[i] for r in rows], dtype=float if i < 3 else bool) for i in range(4)]
    parts = [many.run([c[a:b] for c in cols[:tests]], cols[3][a:b]) for a, b in ((0, cut), (cut, len(rows)))]
    got = list(zip(*(np.concatenate([p[i] for p in parts]).tolist() for i in range(3))))
    assert got == expected
    assert many.jam == one.jam
    jam = np.array([e[2] for e in expected], dtype=bool)
    assert jam_index(jam) == next((k for k, e in enumerate(expected) if e[2]), -1)
