"""Properties of the core for arbitrary inputs (hypothesis; derandomized, so every run checks
the same examples and a failure reproduces).
"""
from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from eha_fdd.core.observers import design_observer
from eha_fdd.core.pairing import StampPairer
from eha_fdd.core.params import DetectionParams, DetectorParams, EhaParams, ObserverParams, PlausibilityParams
from eha_fdd.core.pipeline import BATCH_FIELDS, Detector, Estimator, Evaluator
from eha_fdd.core.residuals import WindowedVariance

PROPERTY = settings(max_examples=40, derandomize=True, deadline=None, database=None)
LIMITS = PlausibilityParams()
DESIGNS = {s: design_observer(EhaParams(), ObserverParams(structure=s), 1e-3) for s in ("augmented", "thesis")}


def bounded(limit: float):
    return st.floats(-limit, limit, allow_nan=False, allow_infinity=False)


# one input sample anywhere inside the plausibility bounds: torque, position, speed, reference
SAMPLE = st.tuples(bounded(LIMITS.torque_limit_n_m), bounded(LIMITS.position_limit_m),
                   bounded(LIMITS.speed_limit_rad_per_s), bounded(LIMITS.position_limit_m))


@PROPERTY
@given(structure=st.sampled_from(sorted(DESIGNS)), samples=st.lists(SAMPLE, min_size=1, max_size=300))
def test_observers_stay_finite_for_any_plausible_input(structure, samples):
    est = Estimator(DESIGNS[structure], DetectionParams(), EhaParams())
    for sample in samples:
        assert all(math.isfinite(v) for v in est.step(*sample))


@PROPERTY
@given(n=st.integers(2, 40), offset=st.floats(-1e6, 1e6), scale=st.floats(1e-6, 1e6),
       unit=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=200))
def test_welford_variance_equals_numpy_over_the_window(n, offset, scale, unit):
    x = offset + scale * np.array(unit)
    var = WindowedVariance(n)
    for k, xk in enumerate(x.tolist()):
        got = var.step(xk)
        window = x[max(0, k + 1 - n):k + 1]
        if len(window) < 2:
            assert math.isnan(got)
            continue
        # rounding of x itself (its magnitude, not its spread) bounds what any algorithm can resolve
        tol = 1e-12 * np.var(window, ddof=1) + 1e-9 * float(np.max(np.abs(window))) ** 2
        assert abs(got - np.var(window, ddof=1)) <= tol


SMALL_WINDOWS = DetectionParams(variance_window=5, error_window=3, flow_window=4, warmup_s=0.003,
                                variance_threshold_n2_per_s2=1e3, error_threshold_m=1e-4)


@PROPERTY
@given(samples=st.lists(SAMPLE, min_size=1, max_size=120))
def test_streaming_step_equals_batch_run(samples):
    params = DetectorParams(detection=SMALL_WINDOWS)
    cols = np.array(samples).T
    batch = Detector(params).run(*cols)
    stream = Detector(params)
    rows = [(*out.estimate, *out.evaluation[:-1], *out.evaluation.decision)     # BATCH_FIELDS' order
            for out in (stream.step(*s) for s in samples)]
    for i, name in enumerate(BATCH_FIELDS):
        np.testing.assert_array_equal(batch[name], np.array([r[i] for r in rows], dtype=batch[name].dtype),
                                      err_msg=name)


INDICATOR = st.one_of(st.floats(0.0, 1e12), st.just(math.nan), st.just(math.inf))


@PROPERTY
@given(residuals=st.lists(st.tuples(INDICATOR, st.floats(0.0, 1e-2) | st.just(math.nan)), min_size=1, max_size=80),
       restarts=st.sets(st.integers(0, 79), max_size=3))
def test_latch_rises_only_with_both_indicators_over_threshold(residuals, restarts):
    d = SMALL_WINDOWS
    ev = Evaluator(d)
    raised = False
    for k, (rate, err) in enumerate(residuals):
        if k in restarts:
            ev.restart()
        out = ev.step(rate, err)
        if out.decision.jam and not raised:   # the sample that raised it
            assert out.armed
            assert out.variance_n2_per_s2 >= d.variance_threshold_n2_per_s2
            assert out.error_mean_m >= d.error_threshold_m
        assert raised <= out.decision.jam    # once raised, held (restarts keep the latch)
        raised = out.decision.jam


@PROPERTY
@given(parts=st.lists(st.tuples(st.integers(0, 60), st.integers(0, 3),
                                st.floats(allow_nan=True, allow_infinity=True)), max_size=200))
def test_pairer_releases_in_stamp_order_only_complete_plausible_samples(parts):
    """Any order of parts, repeats, non-finite and implausible values: what comes out is complete,
    finite, within bounds and strictly increasing in stamp between restarts of the time base.
    """
    bounds = (1.0, 2.0, 3.0, 4.0)
    pairer = StampPairer(4, 5_000_000, 10, bounds, 20_000_000)
    out = []
    for stamp_ms, index, value in parts:
        out += pairer.add(stamp_ms * 1_000_000, index, value)
    out += pairer.finish()
    steps = np.diff([s for s, _ in out])
    assert np.count_nonzero(steps <= 0) <= pairer.restarts   # increasing, except where the source restarted
    for _, values in out:
        assert all(math.isfinite(v) and abs(v) <= b for v, b in zip(values, bounds))
    assert pairer.released == len(out)
    assert not pairer.pending


@PROPERTY
@given(n=st.integers(50, 400), latency=st.lists(st.integers(0, 4), min_size=4, max_size=4),
       damage=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 3),
                                 st.sampled_from(("lost", "again", "again later", "late"))), max_size=6),
       cuts=st.lists(st.floats(0.0, 1.0), max_size=4))
def test_add_many_equals_add_for_batches_with_a_few_irregular_parts(n, latency, damage, cuts):
    """A regular stream (each topic in stamp order, with its own latency) with a few parts lost,
    repeated or late at random places, in batches cut anywhere: ``add_many`` releases the samples
    ``add`` does part by part, with the same counts and pending state after every batch.
    """
    parts = [(k + latency[t], k, t) for k in range(n) for t in range(4)]   # (arrival, stamp, topic) [ms]
    for where, topic, kind in damage:
        k = int(where * (n - 1))
        if kind == "lost":
            parts = [p for p in parts if p[1:] != (k, topic)]
        else:   # repeated at once (sample still pending) or 2 ms later, or 30 ms late (past the window)
            parts.append((k + latency[topic] + {"again": 0, "again later": 2, "late": 30}[kind], k, topic))
    parts.sort()
    one, bulk = (StampPairer(4, 5_000_000, 40, (5.5,) * 4) for _ in range(2))
    bounds = sorted({0, len(parts), *(int(c * len(parts)) for c in cuts)})
    for a, b in zip(bounds[:-1], bounds[1:]):
        batch = [(k * 1_000_000, t, float(k % 13 - 6)) for _, k, t in parts[a:b]]   # 2 in 13 implausible
        rows = [r for s, i, v in batch for r in one.add(s, i, v)]
        got_s, got_v = bulk.add_many(*zip(*batch))
        np.testing.assert_array_equal(got_s, [r[0] for r in rows])
        np.testing.assert_array_equal(got_v, np.array([r[1] for r in rows], dtype=float).reshape(-1, 4))
        assert ((bulk.pending, bulk.complete, bulk.last, bulk.released, bulk.dropped, bulk.implausible)
                == (one.pending, one.complete, one.last, one.released, one.dropped, one.implausible))
