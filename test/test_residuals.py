"""Residual statistics of Section 5.1.4 against direct numpy computations."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from eha_fdd.core.residuals import (Cusum, LoadSpring, MovingAverage, PushScale, RateFilter, StallMonitor,
                                    WindowedVariance, run)

N = 20_000


def data_sets():
    rng = np.random.default_rng(42)
    return {
        "randn": rng.standard_normal(N),
        "offset_1e6": 1e6 + rng.standard_normal(N),         # large mean, small spread
        "spread_1e3": rng.normal(0.0, 1e3, N),              # variance ~1e6
        "rate_like": rng.normal(0.0, 300.0, N) * (1 + (np.arange(N) > N // 2) * 4.0),  # a step in spread
    }


DATA = data_sets()


def trailing_var(x, n):
    return np.var(sliding_window_view(x, n), axis=1, ddof=1)


# --- WindowedVariance -------------------------------------------------------------------
@pytest.mark.parametrize("name", list(DATA))
@pytest.mark.parametrize("n", [200, 1000])
def test_windowed_variance_equals_numpy_var(name, n):
    x = DATA[name]
    v = run(WindowedVariance(n), x)
    assert math.isnan(v[0])
    # filling: the variance of everything so far, for >= 2 samples
    fill = np.array([np.var(x[:k], ddof=1) for k in range(2, n)])
    np.testing.assert_allclose(v[1:n - 1], fill, rtol=1e-9, atol=0)
    # full: the trailing window, for every sample (N/n re-anchorings at wraps)
    np.testing.assert_allclose(v[n - 1:], trailing_var(x, n), rtol=1e-9, atol=0)


@pytest.mark.parametrize("n", [3, 7, 50])
def test_windowed_variance_short_windows(n):
    x = DATA["randn"]
    v = run(WindowedVariance(n), x)
    np.testing.assert_allclose(v[n - 1:], trailing_var(x, n), rtol=1e-9, atol=1e-12)
    x = DATA["spread_1e3"]
    np.testing.assert_allclose(run(WindowedVariance(n), x)[n - 1:], trailing_var(x, n),
                               rtol=1e-9, atol=1e-6)


def test_windowed_variance_precision_on_short_windows_with_offset():
    """Documented limit: the sliding update carries rounding of order eps*|mean|/sigma, so on
    1e6 + N(0,1) the relative error grows as the window shrinks (measured: n=200 4e-10,
    n=50 1e-9, n=10 5e-9) while numpy's two-pass is exact to 1e-15. Irrelevant for the
    disturbance rate (mean ~0); bounded here so it cannot get worse unnoticed.
    """
    x = DATA["offset_1e6"]
    v = run(WindowedVariance(10), x)
    np.testing.assert_allclose(v[9:], trailing_var(x, 10), rtol=2e-8, atol=0)


def test_windowed_variance_window_two_and_constants():
    v = run(WindowedVariance(2), [1.0, 3.0, 7.0, 7.0, -1.0])
    np.testing.assert_allclose(v[1:], [2.0, 8.0, 0.0, 32.0], rtol=1e-12)
    v = run(WindowedVariance(50), np.full(500, 3.3))
    assert np.all(v[1:] == 0.0)                    # never negative from rounding
    with pytest.raises(ValueError):
        WindowedVariance(1)


def test_windowed_variance_full_flag_and_reset():
    w = WindowedVariance(4)
    for k, u in enumerate([1.0, 2.0, 3.0, 4.0, 5.0]):
        w.step(u)
        assert w.full == (k >= 3)
    w.reset()
    assert not w.full and math.isnan(w.step(10.0))
    assert w.step(12.0) == pytest.approx(2.0, rel=1e-15)   # old buffer content is forgotten


def test_windowed_variance_recovers_after_nan():
    """A nan poisons the window only while it is inside it (plus up to one re-anchoring)."""
    n = 20
    x = DATA["randn"][:200].copy()
    x[30] = np.nan
    v = run(WindowedVariance(n), x)
    assert np.isnan(v[30:30 + n]).all()
    ref = trailing_var(x, n)
    np.testing.assert_allclose(v[80:], ref[80 - n + 1:], rtol=1e-9)


# --- MovingAverage ----------------------------------------------------------------------
@pytest.mark.parametrize("name", list(DATA))
@pytest.mark.parametrize("n", [1, 7, 200])
def test_moving_average_equals_numpy_mean(name, n):
    x = np.abs(DATA[name])
    m = run(MovingAverage(n), x)
    fill = np.cumsum(x[:n - 1]) / np.arange(1, n)
    np.testing.assert_allclose(m[:n - 1], fill, rtol=1e-12)
    np.testing.assert_allclose(m[n - 1:], sliding_window_view(x, n).mean(axis=1), rtol=1e-12)


def test_moving_average_full_and_invalid():
    a = MovingAverage(3)
    assert [a.step(u) for u in (3.0, 6.0, 9.0, 12.0)] == [3.0, 4.5, 6.0, 9.0]
    assert a.full
    a.reset()
    assert not a.full and a.step(1.0) == 1.0
    with pytest.raises(ValueError):
        MovingAverage(0)


# --- RateFilter -------------------------------------------------------------------------
T = 1e-3


def test_rate_of_constant_is_zero():
    rng = np.random.default_rng(3)
    for u in [0.0, 14e3, -3.7, 1e6 + 0.3, *rng.normal(0, 1e4, 50)]:
        r = RateFilter(20.0, T)
        rates = run(r, np.full(300, u))
        assert rates[0] == 0.0                     # starts settled
        # at most rounding of the filter state (a u + (1 - a) u may differ from u by 1 ulp)
        assert np.abs(rates).max() <= 4 * np.finfo(float).eps * abs(u) / T


@pytest.mark.parametrize("slope", [1.0, -2.5e4, 3e5])
@pytest.mark.parametrize("cutoff", [5.0, 20.0, 100.0])
def test_rate_of_ramp_converges_to_slope(slope, cutoff):
    t = np.arange(3000) * T
    rates = run(RateFilter(cutoff, T), 1234.0 + slope * t)
    # the first-order lag decays as exp(-2 pi f_c t): after 20 time constants, exact
    settled = t > 20 / (2 * np.pi * cutoff)
    np.testing.assert_allclose(rates[settled], slope, rtol=1e-6)
    # and early on it is still catching up (it is a filter, not a bare difference)
    assert abs(rates[1]) < abs(slope)


def test_rate_filter_is_exact_discretised_first_order_lag():
    a = math.exp(-2 * math.pi * 20.0 * T)
    r = RateFilter(20.0, T)
    assert r.alpha == pytest.approx(a, rel=1e-15)
    rates = run(r, [0.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(rates, [0.0, (1 - a) / T, (1 - a) * a / T, (1 - a) * a * a / T],
                               rtol=1e-12)


@pytest.mark.parametrize("cutoff", [5.0, 20.0, 50.0])
def test_rate_filter_gain_at_cutoff(cutoff):
    """|rate| / (2 pi f A) at f = f_c is the low-pass gain: 1/sqrt(2) within a few %."""
    t = np.arange(20000) * T
    amp = 500.0
    rates = run(RateFilter(cutoff, T), amp * np.sin(2 * np.pi * cutoff * t))
    keep = t >= 1.0
    m = np.column_stack([np.sin(2 * np.pi * cutoff * t[keep]), np.cos(2 * np.pi * cutoff * t[keep])])
    a, b = np.linalg.lstsq(m, rates[keep], rcond=None)[0]
    gain = np.hypot(a, b) / (2 * np.pi * cutoff * amp)
    assert gain == pytest.approx(1 / math.sqrt(2), rel=0.03)
    # and well below cut-off it passes the derivative unattenuated, well above it blocks
    low = run(RateFilter(cutoff, T), amp * np.sin(2 * np.pi * cutoff / 50 * t))[keep]
    assert np.abs(low).max() == pytest.approx(2 * np.pi * cutoff / 50 * amp, rel=0.01)


def test_rate_filter_reset():
    r = RateFilter(20.0, T)
    run(r, np.arange(100.0))
    r.reset()
    assert r.step(5e3) == 0.0 and r.step(5e3) == 0.0


def _stall(ref, pos, force, lag=30, band=20e-6, ratio=0.2, window=100, demand=5e-6, spans=(100, 300, 50),
           stiffness=0.0):
    m = StallMonitor(lag, band, ratio, window, demand, spans, stiffness)
    return np.array([m.step(r, y, f) for r, y, f in zip(ref, pos, force)])


def test_stall_travel_grows_while_the_rod_stays_and_resets_when_it_follows():
    k = np.arange(2000)
    ref = 0.05 + 1e-3 * np.sin(2 * np.pi * k / 1000)            # 1 mm, 1 Hz
    free = _stall(ref, np.concatenate([np.full(20, ref[0]), ref[:-20]]), np.zeros(k.size))
    # a rod 20 ms behind keeps re-anchoring (30 ms lag); what is left is the turn-around at the peaks
    assert free[:, 0].max() < 50e-6
    locked = _stall(ref, np.full(k.size, ref[0]), np.zeros(k.size))
    # the lagged reference travels 1 mm from the lock point within a quarter period
    assert locked[280, 0] == pytest.approx(1e-3 * np.sin(2 * np.pi * 250 / 1000), rel=1e-9)
    assert locked[:, 0].max() == pytest.approx(1e-3, rel=1e-3)   # the sine is centred on the lock


def test_stall_push_is_the_force_change_towards_the_reference():
    n = 400
    ref = np.full(n, 0.05)
    ramp = 10.0 * np.arange(n)                                 # 10 kN/s
    above = _stall(ref, np.full(n, 0.049), ramp)               # reference above the rod: push +
    below = _stall(ref, np.full(n, 0.051), ramp)
    assert above[-1, 1] == pytest.approx(1000.0, rel=1e-9)     # 0.1 s of 10 kN/s
    assert below[-1, 1] == pytest.approx(-1000.0, rel=1e-9)
    assert above[0, 1] == 0.0 and above[0, 0] == 0.0           # starts as if at rest


def test_stall_partial_following_below_the_ratio_is_a_stall():
    n = 1500
    ref = 0.05 + np.linspace(0.0, 1e-3, n)                     # 1 mm in 1.5 s
    compliant = 0.05 + 0.1 * (ref - 0.05)                      # the rod gives 10 % of it
    out = _stall(ref, compliant, np.zeros(n))
    assert out[-1, 0] > 0.9e-3
    following = 0.05 + 0.5 * (ref - 0.05)
    # re-anchors once 0.5 x travel > band + 0.2 x travel, i.e. after band / 0.3 = 67 um of travel
    assert _stall(ref, following, np.zeros(n))[:, 0].max() < 20e-6 / 0.3 * 1.05


def test_stall_reference_closing_in_on_a_rod_that_got_there_first_is_no_travel():
    """A saturated fast step: the rod overshoots to the plateau before the lagged reference
    arrives and stays there; the reference's last millimetres approach the rod.
    """
    n = 400
    ref = np.concatenate([0.05 + np.linspace(0.0, 2e-3, 100), np.full(n - 100, 0.052)])
    rod = np.concatenate([0.05 + np.linspace(0.0, 2.3e-3, 60), np.full(n - 60, 0.0523)])
    assert _stall(ref, rod, np.zeros(n))[:, 0].max() < 1e-12
    # the same rod locked while the reference goes on past it is a stall
    ref_on = np.concatenate([ref[:100], 0.052 + np.linspace(0.0, 1e-3, n - 100)])
    assert _stall(ref_on, rod, np.zeros(n))[-1, 0] > 0.5e-3


def test_stall_reset_forgets_the_anchor():
    m = StallMonitor(0, 0.0, 0.0, 1, 0.0, (1, 3))
    m.step(0.0, 0.0, 0.0)
    assert m.step(1e-3, 0.0, 0.0)[0] == pytest.approx(1e-3)
    m.reset()
    assert m.step(1e-3, 0.0, 0.0) == (0.0, 0.0, 0.0, 0.0)


def test_demand_push_is_the_force_change_along_the_lagged_reference_both_ways():
    """A lock turns the demand's change into force of its sign, out and back, whether the rod
    gives (compliant) or not, over each span; a force change while the demand holds still is no
    evidence.
    """
    k = np.arange(3000)
    ref = 0.05 + 0.5e-3 * np.sin(2 * np.pi * k / 1000)             # 0.5 mm, 1 Hz
    lagged = np.concatenate([np.full(30, ref[0]), ref[:-30]])
    for give in (0.0, 0.9):                                         # rigid; the rod follows 90 %
        pos = 0.05 + give * (lagged - 0.05)
        force = 3e7 * (lagged - 0.05)                                # the drive's force tracks the demand
        out = _stall(ref, pos, force, spans=(100, 300, 50))
        for column, span in ((2, 100), (3, 300), (4, 50)):
            moved = lagged - np.concatenate([np.full(span, lagged[0]), lagged[:-span]])
            moving = np.abs(moved) > 5e-6
            assert out[moving, column].min() > 0.0                    # positive out and back
            change = force - np.concatenate([np.full(span, force[0]), force[:-span]])
            np.testing.assert_allclose(out[moving, column], np.abs(change[moving]), rtol=1e-12)
        # not the same quantity: over 0.3 s the 1 Hz demand moves further (or back) than over 0.1 s,
        # over 50 ms less far
        assert np.abs(out[:, 3] - out[:, 2]).max() > 1e3 and np.abs(out[:, 4] - out[:, 2]).max() > 1e3
    held = _stall(np.full(500, 0.05), np.full(500, 0.05), 10.0 * np.arange(500))
    assert np.all(held[:, 2:] == 0.0) and held[-1, 1] == pytest.approx(1000.0)


def test_demand_pushes_take_off_the_force_a_spring_of_the_stiffness_gives_for_the_rods_move():
    """A free rod against a spring-like load (2 kN/mm) follows its demand, and the load pushes back along it:
    every demand push is that spring's force change, so positive along the demand without the stiffness, and
    none with a stiffer one (the stall push unchanged). A rigid lock's pushes (the rod still) are the same with
    it or without.
    """
    k = np.arange(3000)
    ref = 0.05 + 0.5e-3 * np.sin(2 * np.pi * k / 1000)
    rod = np.concatenate([np.full(20, ref[0]), ref[:-20]])              # 20 ms behind
    spring = 2e6 * (rod - 0.05)
    plain = _stall(ref, rod, spring)
    gated = _stall(ref, rod, spring, stiffness=1e7)
    assert plain[:, 2:].max() > 500.0                                   # the load reads as a lock's push
    # along the demand the spring's 2e6 x move, less 1e7 x it; a move against the demand is not added back
    assert gated[:, 2:].max() <= 0.0
    assert np.array_equal(gated[:, :2], plain[:, :2])                    # travel and the stall push as they were
    along = plain[:, 2:] > 0.0
    np.testing.assert_allclose(gated[:, 2:][along], -4.0 * plain[:, 2:][along], rtol=1e-9)
    np.testing.assert_array_equal(gated[:, 2:][~along], plain[:, 2:][~along])
    still = np.full(k.size, 0.05)
    lock = 3e7 * (np.concatenate([np.full(30, ref[0]), ref[:-30]]) - 0.05)
    assert np.array_equal(_stall(ref, still, lock), _stall(ref, still, lock, stiffness=1e7))


@pytest.mark.parametrize("stiffness", [0.0, 1e7])
def test_stall_run_equals_step_bit_for_bit_in_chunks(stiffness):
    rng = np.random.default_rng(3)
    ref = 0.05 + np.cumsum(rng.normal(0, 2e-6, 1500))
    pos = ref + rng.normal(0, 3e-6, 1500)
    force = np.cumsum(rng.normal(0, 50.0, 1500))
    stepped = _stall(ref, pos, force, stiffness=stiffness)
    m = StallMonitor(30, 20e-6, 0.2, 100, 5e-6, (100, 300, 50), stiffness)
    chunks = [m.run(ref[a:b], pos[a:b], force[a:b]) for a, b in ((0, 1), (1, 170), (170, 1500))]
    ran = np.column_stack([np.concatenate([c[i] for c in chunks]) for i in range(5)])
    assert np.array_equal(stepped, ran)


def test_push_scale_is_the_delayed_rms_of_the_span_change_with_a_floor():
    """The scale at sample k is the RMS of d_j - d_{j-w} over the W samples j up to k - w, the
    history at rest (d_0) before the first sample, and at least the floor; a step in d enters it
    only w samples later (a lock's own build-up over the span does not inflate it).
    """
    rng = np.random.default_rng(5)
    w, window, floor = 40, 300, 50.0
    free = 3000.0 + np.cumsum(rng.normal(0.0, 30.0, 3000))
    d = free + 5000.0 * (np.arange(3000) >= 2000)                       # a step, as a lock's build-up
    s = PushScale(w, window, floor)
    got = np.array([s.step(v) for v in d])
    hist = np.concatenate([np.full(w, d[0]), d])
    change = hist[w:] - hist[:-w]                                       # d_k - d_{k-w}, at rest before d_0
    padded = np.concatenate([np.zeros(w + window), change])
    expect = np.array([math.sqrt(np.mean(padded[k + 1:k + window + 1] ** 2)) for k in range(len(d))])
    np.testing.assert_allclose(got, np.maximum(expect, floor), rtol=1e-9)
    assert got[:5].tolist() == [floor] * 5 and got[1000] > 2 * floor     # not trivial: the floor, then above
    ref = PushScale(w, window, floor)
    before = np.array([ref.step(v) for v in free])
    assert np.array_equal(got[:2000 + w], before[:2000 + w])             # the step is not in it for w samples ...
    assert got[2000 + w] > 2 * before[2000 + w]                          # ... then it is


def test_push_scale_run_equals_step_in_chunks_and_continues():
    rng = np.random.default_rng(6)
    d = np.cumsum(rng.normal(0.0, 80.0, 4000))
    s = PushScale(40, 1000, 200.0)
    stepped = np.array([s.step(v) for v in d])
    fast = PushScale(40, 1000, 200.0)
    ran = np.concatenate([fast.run(d[a:b]) for a, b in ((0, 1), (1, 30), (30, 2500), (2500, 2500), (2500, 4000))])
    np.testing.assert_allclose(ran, stepped, rtol=1e-12)
    assert fast.step(1.0) == pytest.approx(s.step(1.0), rel=1e-12)      # the same state left
    s.reset()
    assert s.step(5.0) == 200.0 and s.step(1e6) == 200.0                 # reset: at rest again, delayed


def test_cusum_is_pages_recursion_and_run_continues_it():
    rng = np.random.default_rng(0)
    x = rng.normal(800.0, 2000.0, 3000)
    c = Cusum(1000.0, 1e-3)
    stepped = np.array([c.step(v) for v in x])
    g, expect = 0.0, []
    for v in x:                                                      # g_k = max(0, g_{k-1} + (x_k - nu) T)
        g = max(0.0, g + (v - 1000.0) * 1e-3)
        expect.append(g)
    assert np.array_equal(stepped, expect)
    assert stepped.min() == 0.0 and stepped.max() > 10.0             # not trivial: it resets and grows
    fast = Cusum(1000.0, 1e-3)
    ran = np.concatenate([fast.run(x[:1]), fast.run(x[1:1234]), fast.run(x[1234:]), fast.run(x[:0])])
    np.testing.assert_allclose(ran, stepped, rtol=0, atol=1e-9 * stepped.max())
    assert fast.g == pytest.approx(c.g, abs=1e-9 * stepped.max())
    c.reset()
    assert c.step(999.0) == 0.0 and c.step(2000.0) == pytest.approx(1.0)


@pytest.mark.parametrize("lag_s", [0.0, 0.04])
def test_load_spring_is_k_times_the_lagged_move_and_run_equals_step(lag_s):
    """The force is k (y_f - y_0): without a lag the move itself, bit for bit in chunks; with one, a first-order
    lag (a step of the rod gives 1 - exp(-t / lag) of k times it), equal within rounding in chunks.
    """
    k, pos = 2e6, np.concatenate([np.full(100, 0.05), np.full(400, 0.051)])
    spring = LoadSpring(k, lag_s, 1e-3)
    stepped = np.array([spring.step(v) for v in pos])
    spring = LoadSpring(k, lag_s, 1e-3)
    ran = np.concatenate([spring.run(pos[a:b]) for a, b in ((0, 1), (1, 130), (130, 500))])
    if lag_s:
        t = np.arange(400) * 1e-3
        assert stepped[100:] == pytest.approx(k * 1e-3 * (1 - np.exp(-(t + 1e-3) / lag_s)), rel=1e-9)
        assert ran == pytest.approx(stepped, rel=1e-12, abs=1e-6)
    else:
        assert np.array_equal(stepped, k * (pos - 0.05)) and np.array_equal(ran, stepped)
    assert stepped[:100].tolist() == [0.0] * 100
