"""The vectorised batch path (``Detector.run(fast=True)``, ``core.batch``) against ``step()``.

Not bit for bit: every output within ``FAST_RTOL`` of its peak magnitude, the same
decisions and jam stamps, state carried over between calls and into ``step()``.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from eha_fdd.bench.scenarios import table_case, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.batch import FAST_RTOL, window_stats
from eha_fdd.core.params import DetectionParams, DetectorParams, ObserverParams
from eha_fdd.core.pipeline import BATCH_FIELDS, Detector
from eha_fdd.core.residuals import MovingAverage, WindowedVariance
from eha_fdd.io.recordings import read_recording

KEYS = ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")
DECISIONS = ("armed", "detect", "confirm", "jam")
BAGS = Path(__file__).resolve().parent.parent / "bags"
GAP = 800
METHODS = ("thesis", "flow", "stall", "cusum", "scaled", "stall_or_scaled")
COMBINATIONS = [(s, m) for s in ("augmented", "thesis") for m in METHODS]


def params(structure="augmented", method="thesis"):
    return DetectorParams(observer=ObserverParams(structure=structure), detection=DetectionParams(method=method))


def assert_close(exact: dict, fast: dict):
    for name in BATCH_FIELDS:
        x, y = np.asarray(exact[name], dtype=float), np.asarray(fast[name], dtype=float)
        assert x.shape == y.shape, name
        if name in DECISIONS:
            assert np.array_equal(x, y), name
            continue
        finite = np.isfinite(x)
        assert np.array_equal(finite, np.isfinite(y)), name
        assert np.array_equal(x[~finite], y[~finite], equal_nan=True), name
        scale = np.max(np.abs(x[finite]), initial=0.0)
        assert np.max(np.abs(x[finite] - y[finite]), initial=0.0) <= FAST_RTOL * scale, name
    assert exact["jam_index"] == fast["jam_index"]


@pytest.fixture(scope="module")
def case5():
    """Table 5.1's case 5: jammed at 19.7 s, motion from 20 s, cut to 18.5-22 s, with a 2 s stamp
    gap at 19.3 s (the windows and warm-up refill before the motion starts).
    """
    sig = simulate(with_(table_case(5), start_s=18.5, end_s=22.0))
    stamps = np.round(sig["t"] * 1e9).astype(np.int64)
    stamps[GAP:] += 2_000_000_000
    return [sig[k] for k in KEYS], stamps


@pytest.mark.parametrize("structure,method", COMBINATIONS)
def test_fast_equals_step_within_tolerance_with_gaps(case5, structure, method):
    cols, stamps = case5
    det_exact, det_fast = Detector(params(structure, method)), Detector(params(structure, method))
    exact = det_exact.run(*cols, stamps_ns=stamps)
    fast = det_fast.run(*cols, stamps_ns=stamps, fast=True)
    assert_close(exact, fast)
    assert det_fast.gaps.gaps == det_exact.gaps.gaps == 1
    if method != "flow":       # not trivial: the flag rises in the run
        assert fast["jam_index"] > GAP


@pytest.mark.parametrize("method", ["stall", "cusum"])
def test_fast_equals_step_with_a_load_spring(case5, method):
    """The load spring's lagged force is taken off the same way on both paths, restarted at the gap; a lock is
    still flagged with it (the rod stays put, so the spring takes off next to nothing).
    """
    cols, stamps = case5
    p = params(method=method)
    p = replace(p, detection=replace(p.detection, load_stiffness_n_per_m=2e6, load_lag_s=0.04))
    exact = Detector(p).run(*cols, stamps_ns=stamps)
    fast = Detector(p).run(*cols, stamps_ns=stamps, fast=True)
    assert_close(exact, fast)
    assert fast["jam_index"] > GAP


def test_fast_restarts_on_a_stamp_jump_back_as_the_exact_path(case5):
    """Issue 13: a 5 s jump back restarts the exact path (``GapWatch.check`` takes |difference|)
    and did not restart the fast one, whose armed mask then differed on 500 samples.
    """
    cols, stamps = case5
    back = stamps.copy()
    back[GAP:] -= 5_000_000_000
    det_exact, det_fast = Detector(params(method="stall")), Detector(params(method="stall"))
    exact = det_exact.run(*cols, stamps_ns=back)
    fast = det_fast.run(*cols, stamps_ns=back, fast=True)
    assert det_exact.gaps.gaps == det_fast.gaps.gaps == 1
    assert det_exact.gaps.last == det_fast.gaps.last == int(back[-1])
    assert not exact["armed"][GAP:GAP + 500].any()      # warm-up again after the restart
    assert_close(exact, fast)


@pytest.mark.parametrize("method", ["thesis", "stall", "cusum", "scaled", "stall_or_scaled"])
def test_fast_in_chunks_continues_and_hands_over_to_step(case5, monkeypatch, method):
    """Calls chunk after chunk (internal blocks smaller than a window or the stall lag, too)
    give the one-call result, and step() continues from the state the fast path leaves.
    """
    import eha_fdd.core.batch as batch

    cols, stamps = case5
    exact = Detector(params(method=method)).run(*cols, stamps_ns=stamps)
    monkeypatch.setattr(batch, "CHUNK", 37)
    det = Detector(params(method=method))
    cuts = [0, 5, GAP, GAP + 1, 1555, 3000]
    parts = [det.run(*(c[a:b] for c in cols), stamps_ns=stamps[a:b], fast=True) for a, b in zip(cuts, cuts[1:])]
    tail = det.run(*(c[3000:] for c in cols), stamps_ns=stamps[3000:])      # exact loop, same state
    joined = {name: np.concatenate([p[name] for p in parts + [tail]]) for name in BATCH_FIELDS}
    joined["jam_index"] = exact["jam_index"]
    assert_close(exact, joined)
    k = next(i for i, p in enumerate(parts + [tail]) if p["jam_index"] >= 0)
    assert cuts[k] + (parts + [tail])[k]["jam_index"] == exact["jam_index"]


def test_fast_takes_over_from_the_pressure_feedback_observer_as_step():
    """A fast run after samples with chamber pressures starts the sensorless observer where
    step() does (from the pressure-feedback estimate), not at equilibrium.
    """
    sig = simulate(with_(table_case(5), start_s=19.0, end_s=20.5))
    cols = [sig[k] for k in KEYS]
    p = DetectorParams(observer=ObserverParams(pressure_feedback="auto"), detection=DetectionParams(method="stall"))
    det_exact, det_fast = Detector(p), Detector(p)
    for det in (det_exact, det_fast):
        det.run(*(c[:700] for c in cols), pressure_a_pa=sig["pressure_a_pa"][:700],
                pressure_b_pa=sig["pressure_b_pa"][:700])
    exact = det_exact.run(*(c[700:] for c in cols))
    fast = det_fast.run(*(c[700:] for c in cols), fast=True)
    assert_close(exact, fast)
    assert det_fast.estimator.last_state == pytest.approx(det_exact.estimator.last_state, rel=1e-9)


def test_fast_on_empty_input():
    out = Detector(params()).run([], [], [], [], fast=True)
    assert out["jam_index"] == -1 and all(len(out[name]) == 0 for name in BATCH_FIELDS)


def test_fast_same_decisions_on_all_table_cases():
    """All 24 Table 5.1 runs (cut to 19.6-21 s: load on, lock engaged, 1 s of motion),
    both structures and methods: the same decisions sample by sample, hence the same jam stamp.
    """
    flagged = 0
    detectors = {c: (Detector(params(*c)), Detector(params(*c))) for c in COMBINATIONS}
    for number in range(1, 13):
        for counterpart in (False, True):
            sig = simulate(with_(table_case(number, counterpart), start_s=19.6, end_s=21.0))
            cols = [sig[k] for k in KEYS]
            for (structure, method), (det_exact, det_fast) in detectors.items():
                det_exact.reset()
                det_fast.reset()
                exact = det_exact.run(*cols)
                fast = det_fast.run(*cols, fast=True)
                for name in DECISIONS:
                    assert np.array_equal(exact[name], fast[name]), (number, counterpart, structure, method, name)
                assert exact["jam_index"] == fast["jam_index"]
                flagged += exact["jam_index"] >= 0
    assert flagged >= 24        # the comparison covers raised flags, not only quiet runs


@pytest.mark.parametrize("name", sorted(json.loads((BAGS / "expected.json").read_text())))
def test_fast_reproduces_the_reference_bag_verdicts(name):
    expected = json.loads((BAGS / "expected.json").read_text())[name]
    s = read_recording(BAGS / name)
    out = Detector(DetectorParams()).run(s.torque_n_m, s.position_m, s.speed_rad_per_s, s.reference_m,
                                         s.stamp_ns, fast=True)
    k = out["jam_index"]
    assert (k >= 0) == expected["jam"]
    assert (round(float(s.stamp_s[k]), 3) if k >= 0 else None) == expected["jam_stamp"]


@pytest.mark.parametrize("offset", [0.0, 1e6, -3e8])
@pytest.mark.parametrize("n", [2, 7, 200])
def test_window_stats_match_welford_on_signals_with_large_offset(offset, n):
    """Against the streaming Welford and numpy's two-pass variance of each window, on noise with
    a large offset and a drift (where sum-of-squares formulas lose every digit).
    """
    rng = np.random.default_rng(n)
    x = offset + np.linspace(0.0, 50.0, 3000) + rng.normal(0.0, 1.0, 3000)
    welford, windowed = WindowedVariance(n), WindowedVariance(n)
    stream = np.array([welford.step(float(v)) for v in x])
    count, mean, m2 = window_stats(windowed, x[:1234])
    count2, mean2, m2_2 = window_stats(windowed, x[1234:])            # continues from the contents
    count, mean, m2 = (np.concatenate(p) for p in ((count, count2), (mean, mean2), (m2, m2_2)))
    var = np.where(count >= 2, m2 / np.maximum(count - 1, 1), np.nan)[1:]
    two_pass = np.array([np.var(x[max(0, k - n + 1):k + 1], ddof=1) for k in range(1, len(x))])
    assert np.allclose(var, two_pass, rtol=1e-8, atol=0.0)
    # at least as close to the two-pass variance as the streaming Welford (which loses digits to the offset)
    error = np.max(np.abs(var - two_pass) / two_pass)
    assert error <= np.max(np.abs(stream[1:] - two_pass) / two_pass) + 1e-12
    means = np.array([np.mean(x[max(0, k - n + 1):k + 1]) for k in range(len(x))])
    assert np.allclose(mean, means, rtol=0.0, atol=1e-14 * np.max(np.abs(x)))
    assert windowed.history() == welford.history()


@pytest.mark.parametrize("n", [1, 3])
def test_window_stats_moving_average_in_two_calls(n):
    x = np.random.default_rng(n).normal(5.0, 1.0, 50)
    stream, windowed = MovingAverage(n), MovingAverage(n)
    expected = np.array([stream.step(float(v)) for v in x])
    means = [window_stats(windowed, part, squares=False)[1] for part in (x[:7], x[7:])]
    assert np.allclose(np.concatenate(means), expected, rtol=1e-14, atol=0.0)
    assert windowed.history() == stream.history()


def test_window_history_and_load_round_trip():
    ma = MovingAverage(5)
    for v in range(8):
        ma.step(float(v))
    assert ma.history() == [3.0, 4.0, 5.0, 6.0, 7.0]
    other = MovingAverage(5)
    other.load([0.0, 1.0] + ma.history())
    assert other.full and other.history() == ma.history() and other.step(8.0) == ma.step(8.0) == 6.0
    short = WindowedVariance(5)
    short.load([1.0, 3.0])
    assert not short.full and short.history() == [1.0, 3.0] and short.step(5.0) == 4.0


@pytest.mark.parametrize("chunks", [(4100, 900), (1, 9, 64, 65, 1000, 3861)])
def test_stall_travel_on_arrays_equals_step_bit_for_bit(chunks):
    """``StallMonitor.run``'s travel (anchors held for many samples decided on arrays) is ``step``'s,
    bit for bit, over a rod that follows (re-anchoring every few samples), stays put (one anchor for
    thousands of samples, its closest gap shrinking), is held while the reference turns back, and a
    NaN position (decided sample by sample), in chunks that split held anchors anywhere.
    """
    from eha_fdd.core.residuals import StallMonitor

    rng = np.random.default_rng(11)
    k = np.arange(5000)
    ref = 0.05 + 1e-3 * np.sin(2 * np.pi * k / 3000)
    pos = np.where((k > 1200) & (k < 3500), ref[1200], ref + rng.normal(0, 3e-6, k.size))
    pos[4200] = np.nan
    force = np.cumsum(rng.normal(0, 50.0, k.size))
    stepper = StallMonitor(30, 20e-6, 0.2, 100, 5e-6, (100, 300, 50))
    stepped = np.array([stepper.step(r, y, f) for r, y, f in zip(ref, pos, force)])
    m = StallMonitor(30, 20e-6, 0.2, 100, 5e-6, (100, 300, 50))
    ends = np.cumsum(chunks)
    ran = [m.run(ref[a:b], pos[a:b], force[a:b]) for a, b in zip(np.r_[0, ends[:-1]], ends)]
    assert np.array_equal(stepped[:, 0], np.concatenate([r[0] for r in ran]), equal_nan=True)
    assert m._anchor == stepper._anchor
    assert stepped[:1200, 0].max() < 50e-6 < 1e-4 < stepped[1200:3500, 0].max()   # re-anchoring; held
