"""samples -> Estimator -> Evaluator -> JamLatch: streaming equals batch, and the decision rules."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from eha_fdd.core.decision import Decision, JamLatch
from eha_fdd.core.params import DetectionParams, DetectorParams, ObserverParams
from eha_fdd.core.pipeline import BATCH_FIELDS, CUSUMS, Detector, Evaluator, latch_ratio

T = 1e-3
JAM_AT = 8.0


def reference(t):
    return 0.5e-3 * np.sin(2 * np.pi * 1.0 * (t - 2.0)) * (t >= 2.0)


def load(t):
    return 14e3 * np.clip((t - 1.0) / 0.5, 0.0, 1.0)      # counter load ramped up over 0.5 s


@pytest.fixture(scope="module")
def jammed(sim):
    """12 s at 1 ms: 14 kN ramp from 1 s, 0.5 mm 1 Hz reference from 2 s, noise, lock at 8 s."""
    return sim.simulate(load, 12.0, reference=reference, position_noise=(1e-6, 0.3e-6),
                        speed_noise=0.05, seed=2, jam_at_s=JAM_AT)


@pytest.fixture(scope="module")
def free(sim):
    return sim.simulate(load, 12.0, reference=reference, position_noise=(1e-6, 0.3e-6),
                        speed_noise=0.05, seed=2)


def inputs(r):
    return r.torque_n_m, r.position_m, r.speed_rad_per_s, r.reference_m


def params(structure="augmented", method="thesis"):
    return DetectorParams(observer=ObserverParams(structure=structure), detection=DetectionParams(method=method))


def step_columns(det, cols):
    rows = []
    for u, y, w, r in zip(*cols):          # numpy float64 scalars, as a node might pass them
        out = det.step(u, y, w, r)
        ev = out.evaluation
        rows.append((*out.estimate, *ev[:-1], *ev.decision))     # BATCH_FIELDS' order
    table = np.array(rows, dtype=float)
    return {name: table[:, i] for i, name in enumerate(BATCH_FIELDS)}


def assert_bit_identical(a: dict, b: dict):
    for name in BATCH_FIELDS:
        x = np.asarray(a[name], dtype=float)
        y = np.asarray(b[name], dtype=float)
        assert x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=True) and x.tobytes() == y.tobytes(), name


# --- streaming == batch -------------------------------------------------------------------
@pytest.mark.parametrize("structure,method", [("augmented", "thesis"), ("thesis", "thesis"), ("augmented", "flow"),
                                              ("augmented", "stall")])
def test_run_equals_step_loop_bit_for_bit(jammed, structure, method):
    cols = inputs(jammed)
    assert len(cols[0]) >= 10_000
    batch = Detector(params(structure, method)).run(*cols)
    stream = step_columns(Detector(params(structure, method)), cols)
    assert_bit_identical(batch, stream)
    for name in ("detect", "confirm", "jam"):
        assert batch[name].dtype == bool
    hits = np.flatnonzero(stream["jam"])
    assert batch["jam_index"] == (int(hits[0]) if hits.size else -1)
    if method in ("thesis", "stall"):  # the run is not trivial: the flag rises during it, after the lock
        assert JAM_AT <= jammed.t[batch["jam_index"]] < JAM_AT + 0.3


def test_run_in_chunks_continues_from_the_current_state(jammed):
    cols = inputs(jammed)
    whole = Detector(params()).run(*cols)
    det = Detector(params())
    parts = [det.run(*(c[:3001] for c in cols)), det.run(*(c[3001:7777] for c in cols)),
             det.run(*(c[7777:] for c in cols))]
    joined = {name: np.concatenate([p[name] for p in parts]) for name in BATCH_FIELDS}
    assert_bit_identical(whole, joined)
    assert parts[0]["jam_index"] == parts[1]["jam_index"] == -1
    assert parts[2]["jam_index"] == whole["jam_index"] - 7777


def test_reset_returns_to_the_freshly_built_state(jammed):
    cols = inputs(jammed)
    det = Detector(params())
    first = det.run(*cols)
    assert first["jam"][-1]
    det.reset()
    assert_bit_identical(det.run(*cols), first)


def test_run_rejects_arrays_of_different_length():
    with pytest.raises(ValueError):
        Detector(params()).run(np.zeros(5), np.zeros(5), np.zeros(4), np.zeros(5))


# --- the whole chain on the linear plant --------------------------------------------------
@pytest.mark.parametrize("structure", ["augmented", "thesis"])
def test_jam_detected_after_the_lock_and_never_on_the_free_run(jammed, free, structure):
    out_free = Detector(params(structure)).run(*inputs(free))
    assert out_free["jam_index"] == -1
    assert not out_free["jam"].any()
    out = Detector(params(structure)).run(*inputs(jammed))
    t_jam = jammed.t[out["jam_index"]]
    assert JAM_AT < t_jam < JAM_AT + 0.3          # measured: 0.118 s (augmented), 0.113 s (thesis)
    assert out["jam"][out["jam_index"]:].all()    # latched to the end
    # identical inputs up to the lock give identical outputs up to it
    k = int(round(JAM_AT / T))
    assert np.array_equal(out["disturbance_n"][:k], out_free["disturbance_n"][:k])
    # the estimated disturbance tracks the true load on the free run once the ramp is over
    # (measured max error after 2 s: 8.7 N augmented, 230 N thesis -- its slow mode)
    keep = free.t > 2.0
    err = np.abs(out_free["disturbance_n"][keep] - free.disturbance_n[keep]).max()
    assert err < (20.0 if structure == "augmented" else 300.0)


# --- JamLatch -------------------------------------------------------------------------------
def test_latch_rises_only_when_both_at_or_over_threshold_and_armed():
    latch = JamLatch((10.0, 1.0))
    assert latch.step((9.999, 5.0), True) == Decision(False, True, False)
    assert latch.step((50.0, 0.999), True) == Decision(True, False, False)
    assert latch.step((50.0, 5.0), False) == Decision(False, False, False)   # not armed: nothing
    assert not latch.jam
    assert latch.step((10.0, 1.0), True) == Decision(True, True, True)      # >= : at threshold
    assert latch.jam


def test_latch_with_either_rises_on_one_test_alone():
    """Two sequential tests (method cusum's CUSUMs): either at or over its threshold raises the flag."""
    for first, second, expect in ((10.0, 0.0, True), (0.0, 1.0, True), (9.999, 0.999, False)):
        latch = JamLatch((10.0, 1.0), either=True)
        assert latch.step((first, second), True).jam == expect
        assert not JamLatch((10.0, 1.0), either=True).step((first, second), False).jam   # not armed: nothing
    latch = JamLatch((10.0, 1.0), either=True)
    assert latch.step((math.nan, 1.0), True) == Decision(False, True, True)    # a nan test does not block the other


def test_latch_of_three_tests_ors_or_ands_them_all():
    """Method cusum's three CUSUMs: any one at its threshold raises the flag, detect is the first
    test, confirm the others; ANDed, all three are needed.
    """
    for values, expect in (((1.0, 0.0, 0.0), Decision(True, False, True)),
                           ((0.0, 2.0, 0.0), Decision(False, True, True)),
                           ((0.0, 0.0, 3.0), Decision(False, True, True)),
                           ((0.99, 1.99, 2.99), Decision(False, False, False)),
                           ((math.nan, math.nan, 3.0), Decision(False, True, True))):
        assert JamLatch((1.0, 2.0, 3.0), either=True).step(values, True) == expect
        assert not JamLatch((1.0, 2.0, 3.0), either=True).step(values, False).jam      # not armed: nothing
    both = JamLatch((1.0, 2.0, 3.0))
    assert both.step((1.0, 2.0, 2.99), True) == Decision(True, False, False)        # the third blocks the AND
    assert both.step((1.0, 2.0, 3.0), True) == Decision(True, True, True)


def test_latch_with_a_test_alone_ands_the_others_or_takes_it():
    """Method stall_or_scaled: stall's push AND travel, or the scaled CUSUM on its own (which then
    sets detect and confirm both); run equals step on the same rows.
    """
    rows = (((5.0, 1.0, 0.0), Decision(True, True, True)),     # stall's two
            ((5.0, 0.99, 0.0), Decision(True, False, False)),  # push without travel
            ((0.0, 0.0, 2.0), Decision(True, True, True)),     # the scaled CUSUM alone
            ((4.99, 0.99, 1.99), Decision(False, False, False)),
            ((math.nan, 1.0, 2.0), Decision(True, True, True)))
    for values, expect in rows:
        assert JamLatch((5.0, 1.0, 2.0), alone=1).step(values, True) == expect
        assert not JamLatch((5.0, 1.0, 2.0), alone=1).step(values, False).jam      # not armed: nothing
    detect, confirm, jam = JamLatch((5.0, 1.0, 2.0), alone=1).run(
        [np.array([v[i] for v, _ in rows]) for i in range(3)], np.ones(len(rows), bool))
    assert detect.tolist() == [e.detect for _, e in rows] and confirm.tolist() == [e.confirm for _, e in rows]
    assert jam.tolist() == [True] * len(rows)      # latched from the first row


def test_latch_ratio_of_a_test_alone_is_the_larger_of_it_and_the_and():
    """latch_ratio for stall_or_scaled: max(min(push, travel), scaled)."""
    d = DetectionParams(method="stall_or_scaled", stall_push_threshold_n=5e3, stall_travel_threshold_m=1e-4,
                        cusum_scaled_threshold_s=0.3)
    out = {"stall_push_n": np.array([5e3, 1e4, 0.0]), "stall_travel_m": np.array([5e-5, 2e-4, 0.0]),
           "cusum_scaled_s": np.array([0.15, 0.0, 0.6])}
    np.testing.assert_allclose(latch_ratio(out, d), [0.5, 2.0, 2.0])


def test_latch_holds_until_reset():
    latch = JamLatch((10.0, 1.0))
    latch.step((20.0, 2.0), True)
    for args in [((0.0, 0.0), True), ((math.nan, math.nan), True), ((0.0, 0.0), False)]:
        assert latch.step(*args).jam
    latch.reset()
    assert not latch.jam
    assert latch.step((0.0, 0.0), True) == Decision(False, False, False)
    assert latch.step((20.0, 2.0), True).jam


@pytest.mark.parametrize("variance, error", [(math.nan, 5.0), (50.0, math.nan), (math.nan, math.nan)])
def test_latch_nan_never_raises(variance, error):
    latch = JamLatch((10.0, 1.0))
    for _ in range(3):
        d = latch.step((variance, error), True)
        assert not d.jam
    assert d.detect == (variance == variance) and d.confirm == (error == error)


# --- Evaluator --------------------------------------------------------------------------------
def huge_rates(n):
    return np.where(np.arange(n) % 2 == 0, 1e5, -1e5)     # variance ~1e10 (N/s)^2


def detection(**kw):
    """The thesis method's windows and thresholds (what these tests are about), scaled down."""
    base = dict(method="thesis", variance_window=50, error_window=30, warmup_s=0.1,
                variance_threshold_n2_per_s2=2e5, error_threshold_m=4e-5)
    base.update(kw)
    return DetectionParams(**base)


def eval_run(ev, rates, errors):
    return [ev.step(float(r), float(e)) for r, e in zip(rates, errors)]


@pytest.mark.parametrize("kw, first", [
    (dict(), 100),                                         # warm-up 100 samples is the longest
    (dict(warmup_s=0.0), 49),                              # variance window 50
    (dict(warmup_s=0.0, error_window=120), 119),           # error window 120
    (dict(warmup_s=0.5, variance_window=200, error_window=200), 500),  # defaults
])
def test_no_jam_while_windows_fill_or_during_warmup(kw, first):
    ev = Evaluator(detection(**kw))
    out = eval_run(ev, huge_rates(700), np.full(700, 1.0))
    jam = np.array([o.decision.jam for o in out])
    assert not jam[:first].any()
    assert jam[first:].all()
    assert not any(o.decision.detect or o.decision.confirm for o in out[:first])
    assert out[first].variance_n2_per_s2 > 1e9 and out[first - 1].variance_n2_per_s2 > 1e9


def test_defaults_arm_half_a_second_after_the_first_sample():
    d = DetectionParams(method="thesis")   # the windows' defaults
    ev = Evaluator(d)
    out = eval_run(ev, huge_rates(600), np.full(600, 1.0))
    first = next(k for k, o in enumerate(out) if o.decision.jam)
    assert first * d.sample_time_s == pytest.approx(d.warmup_s)


def test_default_method_stall_or_scaled_arms_after_the_warm_up_alone():
    """Method stall's two tests raise it at the end of the warm-up; so does the scaled push alone, once its
    CUSUM has climbed to its threshold (2 scales over the drift: 1 ms of CUSUM a sample).
    """
    d = DetectionParams()
    assert d.method == "stall_or_scaled"
    ev = Evaluator(d)
    out = [ev.step(0.0, 0.0, 0.0, 1e-3, 1e4) for _ in range(600)]   # 1 mm travel, 10 kN push
    first = next(k for k, o in enumerate(out) if o.decision.jam)
    assert first * d.sample_time_s == pytest.approx(d.warmup_s)
    ev.restart()
    ev.latch.reset()
    assert not any(ev.step(0.0, 0.0, 0.0, 1e-3, 4e3).decision.jam for _ in range(600))   # push below 5 kN
    ev.restart()
    scaled = (0.0, 0.0, 0.0, d.cusum_scaled_drift + 2.0)    # the demand pushes, the scaled one last
    out = [ev.step(0.0, 0.0, 0.0, 0.0, 0.0, *scaled) for _ in range(1000)]
    first = next(k for k, o in enumerate(out) if o.decision.jam)
    warm = round(d.warmup_s / d.sample_time_s)
    assert first - warm + 1 == math.ceil(d.cusum_scaled_threshold_s / (2.0 * d.sample_time_s))


def test_cusum_method_flags_on_each_of_its_cusums_alone():
    """Method cusum ORs its CUSUMs (pipeline.CUSUMS): a demand push 1 kN over its own drift, the
    others 0, raises the flag through that CUSUM alone, at the sample its g (1 N*s more a sample)
    reaches its threshold; at its drift nothing accumulates.
    """
    d = DetectionParams(method="cusum", warmup_s=0.0)
    assert [c.threshold for c in CUSUMS] == ["cusum_threshold_n_s", "cusum_long_threshold_n_s",
                                             "cusum_short_threshold_n_s", "cusum_scaled_threshold_s"]
    samples = math.ceil(max(getattr(d, c.threshold) for c in CUSUMS)) + 100    # past the highest threshold
    for k, c in enumerate(CUSUMS):
        for over, flags in ((1000.0, True), (0.0, False)):
            ev = Evaluator(d)
            pushes = [0.0] * len(CUSUMS)
            pushes[k] = getattr(d, c.drift) + over
            out = [ev.step(0.0, 0.0, 0.0, 0.0, 0.0, *pushes) for _ in range(samples)]
            first = next((i for i, o in enumerate(out) if o.decision.jam), None)
            if not flags:
                assert first is None and getattr(out[-1], c.g) == 0.0, c.g
                continue
            assert first == math.ceil(getattr(d, c.threshold)) - 1, c.g
            assert all(getattr(out[first], o.g) == 0.0 for o in CUSUMS if o != c)


def test_nan_indicators_never_raise_the_flag():
    ev = Evaluator(detection(warmup_s=0.0))
    out = eval_run(ev, np.full(300, np.nan), np.full(300, 1.0))
    assert all(math.isnan(o.variance_n2_per_s2) for o in out)
    assert not any(o.decision.jam or o.decision.detect for o in out)
    ev = Evaluator(detection(warmup_s=0.0))
    out = eval_run(ev, huge_rates(300), np.full(300, np.nan))
    assert not any(o.decision.jam or o.decision.confirm for o in out)


def test_configure_new_thresholds_take_effect_at_once_without_restarting_windows():
    d = detection(warmup_s=0.0, variance_threshold_n2_per_s2=1e20)
    ev, ref = Evaluator(d), Evaluator(d)
    rates, errors = huge_rates(400), np.full(400, 1.0)
    a = eval_run(ev, rates[:200], errors[:200])
    eval_run(ref, rates[:200], errors[:200])  # the reference evaluator sees the same first 200
    assert not any(o.decision.jam for o in a)
    ev.configure(dataclasses.replace(d, variance_threshold_n2_per_s2=1e6))
    nxt = ev.step(float(rates[200]), float(errors[200]))
    same = ref.step(float(rates[200]), float(errors[200]))
    assert nxt.decision.jam and nxt.decision.detect and nxt.decision.confirm
    assert nxt.variance_n2_per_s2 == same.variance_n2_per_s2      # windows kept, bit for bit
    assert nxt.error_mean_m == same.error_mean_m
    # a higher error threshold too: confirm drops at once, the latched flag stays
    ev.configure(dataclasses.replace(d, variance_threshold_n2_per_s2=1e6, error_threshold_m=2.0))
    nxt = ev.step(float(rates[201]), float(errors[201]))
    assert not nxt.decision.confirm and nxt.decision.jam


@pytest.mark.parametrize("change", [dict(variance_window=80), dict(error_window=80),
                                    dict(warmup_s=0.08)])
def test_configure_new_windows_restarts_them(change):
    d = detection(warmup_s=0.0, variance_threshold_n2_per_s2=1e20)
    ev = Evaluator(d)
    eval_run(ev, huge_rates(300), np.full(300, 1.0))
    new = dataclasses.replace(d, variance_threshold_n2_per_s2=1e6, **change)
    ev.configure(new)
    out = eval_run(ev, huge_rates(300), np.full(300, 3.0))
    assert math.isnan(out[0].variance_n2_per_s2)                   # variance window restarted
    assert out[0].error_mean_m == 3.0                              # error window restarted
    refill = max(new.variance_window, new.error_window, int(round(new.warmup_s / T)) + 1)
    jam = np.array([o.decision.jam for o in out])
    assert not jam[:refill - 1].any() and jam[refill - 1:].all()
    assert ev.variance.n == new.variance_window and ev.error.n == new.error_window


def test_configure_with_identical_parameters_keeps_everything():
    d = detection(warmup_s=0.0)
    ev, ref = Evaluator(d), Evaluator(d)
    rates, errors = huge_rates(120), np.full(120, 1e-6)
    eval_run(ev, rates[:60], errors[:60])
    eval_run(ref, rates[:60], errors[:60])
    ev.configure(dataclasses.replace(d))
    assert eval_run(ev, rates[60:], errors[60:]) == eval_run(ref, rates[60:], errors[60:])


def test_restart_refills_windows_but_keeps_the_latch():
    ev = Evaluator(detection(warmup_s=0.0))
    out = eval_run(ev, huge_rates(100), np.full(100, 1.0))
    assert out[-1].decision.jam
    ev.restart()
    out = eval_run(ev, huge_rates(60), np.full(60, 0.0))
    assert math.isnan(out[0].variance_n2_per_s2)
    assert all(o.decision.jam for o in out)                        # latched
    assert not any(o.decision.detect for o in out[:49])            # not armed while refilling


def test_stamp_gap_restarts_observer_and_windows_without_false_jam():
    """Samples of two different runs joined by a 2 s stamp gap (a rig restart under another load):
    with the stamps, observer and windows restart and nothing is flagged; without them the
    stale observer state produces the disturbance transient the restart avoids.
    """
    from eha_fdd.bench.scenarios import table_case, with_
    from eha_fdd.bench.simulate import simulate

    a = simulate(with_(table_case(6), end_s=23.0))                       # free, 4 kN
    b = simulate(with_(table_case(5, counterpart=True), end_s=26.0))     # free, 14 kN
    keys = ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")
    cols = [np.concatenate([a[k], b[k][3000:]]) for k in keys]
    stamps = np.concatenate([np.round(a["t"] * 1e9), np.round(b["t"][3000:] * 1e9) + 5e9]).astype(np.int64)
    det = Detector(params())
    out = det.run(*cols, stamps_ns=stamps)
    assert det.gaps.gaps == 1 and out["jam_index"] == -1
    n = len(a["t"])
    after = slice(n, n + 500)
    blind = Detector(params()).run(*cols)
    assert np.max(np.abs(blind["rate_n_per_s"][after])) > 10 * np.max(np.abs(out["rate_n_per_s"][after]))
    # after the restart the decision waits for the warm-up and full windows again
    assert not out["detect"][n:n + 499].any() and not out["confirm"][n:n + 499].any()
    assert not out["armed"][n:n + 499].any() and out["armed"][n + 500:].all()


def test_a_load_spring_set_to_the_rigs_keeps_a_spring_loaded_free_rod_from_false_alarms():
    """A free run on the bench's spring-like load (seed 20017: 2.2 kN/mm, 1.3 mm steps at 1.4 Hz, -14 kN): the
    load's rise along each step reads as a lock's to stall and cusum; with detection.load_stiffness_n_per_m set
    to its rate (and the load simulator's lag) neither flags it.
    """
    from eha_fdd.bench.scenarios import random_scenario, with_
    from eha_fdd.bench.simulate import simulate

    scenario, rig = random_scenario(20017, False, stress="spring-load")
    sig = simulate(with_(scenario, end_s=24.0), rig)
    cols = [sig[k] for k in ("torque_n_m", "position_m", "speed_rad_per_s", "reference_m")]
    for method in ("stall", "cusum"):
        p = DetectorParams(detection=DetectionParams(method=method))
        assert Detector(p).run(*cols, fast=True)["jam_index"] >= 0
        spring = dict(load_stiffness_n_per_m=scenario.load_spring_n_per_m, load_lag_s=0.04)
        sprung = DetectorParams(detection=DetectionParams(method=method, **spring))
        assert Detector(sprung).run(*cols, fast=True)["jam_index"] < 0
