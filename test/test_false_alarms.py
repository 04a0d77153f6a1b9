"""The CUSUM's false-alarm arithmetic: excursions, the exponential tail, threshold <-> rate."""
from __future__ import annotations

import math

import numpy as np
import pytest

from eha_fdd.core.residuals import Cusum
from eha_fdd.studies.false_alarms import (CHECK_RANKS, CUSUMS, UNDERSTATES, TailFit, bootstrap_rates, excursion_maxima,
                                          fit_cusums, observed_rate_per_hour, share_hours)
from eha_fdd.studies.operating import calibrate_cusum, separation_z


def test_excursion_maxima_one_per_excursion_including_an_open_one():
    g = np.array([0.0, 1.0, 2.0, 0.5, 0.0, 0.0, 3.0, 1.0, 0.0, 5.0])
    assert excursion_maxima(g).tolist() == [2.0, 3.0, 5.0]
    assert excursion_maxima(np.zeros(5)).size == 0


def test_tail_fit_recovers_an_exponential_tail_and_inverts():
    """Siegmund: CUSUM excursion maxima have an exponential tail. Drawn from one, the fit's
    predicted rate at a far threshold is within the sampling error of the truth.
    """
    rng = np.random.default_rng(1)
    hours, scale = 10.0, 7.0
    maxima = rng.exponential(scale, 20000)            # 2000 excursions per hour
    fit = TailFit.fit(maxima, hours)
    assert fit.scale_n_s == pytest.approx(scale, rel=0.15)
    h = fit.threshold(1000.0)
    assert fit.rate_per_hour(h) == pytest.approx(1e-3, rel=1e-9)
    truth = 2000.0 * math.exp(-h / scale)
    assert fit.rate_per_hour(h) == pytest.approx(truth, rel=1.0)   # within a factor 2 over 6 decades
    assert abs(fit.shape) < 0.2
    # counted where the data reach: the fit agrees with the counts at the tail's start
    assert observed_rate_per_hour(maxima, hours, fit.start_n_s) == pytest.approx(fit.start_rate_per_h, rel=1e-9)


def test_cusum_of_iid_gaussian_increments_matches_the_counted_rate():
    """On a stationary Gaussian evidence the fitted tail, from one stretch, predicts the
    alarms counted on another at thresholds above where it was fitted.
    """
    rng = np.random.default_rng(4)
    n = 2_000_000
    c = Cusum(1.0, 1.0)
    cal = excursion_maxima(c.run(rng.normal(0.0, 1.0, n)))
    c.reset()
    held = excursion_maxima(c.run(rng.normal(0.0, 1.0, n)))
    hours = n / 3600.0
    # the tail's top 200 here: on these many small excursions the larger half is not yet exponential
    # (TAIL_FRACTION's fit states 3-4x the counted rate, conservative)
    fit = TailFit.fit(cal, hours, fraction=200 / len(cal))
    h = np.array([fit.threshold(hours / 120.0), fit.threshold(hours / 45.0)])     # 120 and 45 alarms expected
    counted = observed_rate_per_hour(held, hours, h)
    assert np.all(counted > 0)
    np.testing.assert_allclose(fit.rate_per_hour(h), counted, rtol=0.5)


def test_cusums_each_for_their_share_together_give_the_target_rate():
    """Method cusum ORs its four CUSUMs, each set for share_hours(target), a quarter of the rate: on
    held-out stretches the alarms of any, counted, come at the target rate (union bound:
    coincidences are rare).
    """
    assert len(CUSUMS) == 4 and share_hours(1000.0) == 4000.0
    rng = np.random.default_rng(5)
    n, target = 2_000_000, 9.0                          # 556 h: ~60 alarms expected
    hours = n / 3600.0
    alarms = 0
    for drift, sigma in ((1.0, 1.0), (2.0, 1.5), (1.5, 1.2), (1.25, 1.1)):   # four evidences, as the four pushes
        c = Cusum(drift, 1.0)
        cal = excursion_maxima(c.run(rng.normal(0.0, sigma, n)))
        fit = TailFit.fit(cal, hours, fraction=200 / len(cal))     # top 200, as above
        c.reset()
        held = excursion_maxima(c.run(rng.normal(0.0, sigma, n)))
        alarms += int(np.sum(held >= fit.threshold(share_hours(target))))
    assert alarms / hours == pytest.approx(1.0 / target, rel=0.5)


def test_bootstrap_draw_without_enough_excursions_is_nan_not_an_error():
    """The short CUSUM's few calibration excursions sit in a few runs: a resampled calibration that
    misses them cannot fit a tail, and says so (nan) instead of ending the study; the others fit.
    """
    by_run = [np.arange(5.0, 15.0)] + [np.zeros(0)] * 9         # 10 excursions: a tail of 5, the least
    rates = bootstrap_rates(by_run, np.full(10, 0.1), [20.0], draws=50)
    missed = np.isnan(rates[:, 0])
    assert missed.any() and not missed.all()          # 0.9^10: a third of the draws miss the run
    assert np.all(rates[~missed, 0] > 0.0)


def test_bootstrap_band_holds_the_truth_and_narrows_with_more_runs():
    """Runs drawn with replacement: the 5-95 % band of the rate at a far threshold holds the
    true rate in most of 20 independent samples (90 % expected), and four times the runs give
    a narrower band.
    """
    rng = np.random.default_rng(2)
    scale, per_run, run_hours = 5.0, 30, 0.01      # 3000 excursions per hour
    h = np.array([60.0])
    truth = per_run / run_hours * math.exp(-h[0] / scale)

    def band(runs):
        by_run = [rng.exponential(scale, per_run) for _ in range(runs)]
        return np.percentile(bootstrap_rates(by_run, np.full(runs, run_hours), h, draws=100), [5, 95])

    held = [low <= truth <= high for low, high in (band(100) for _ in range(20))]
    assert sum(held) >= 15
    widths = [np.mean([math.log(high / low) for low, high in (band(runs) for _ in range(3))]) for runs in (100, 400)]
    assert widths[1] < widths[0]   # the tail's scale from four times the excursions


def test_too_few_excursions_refuse_a_fit():
    with pytest.raises(ValueError, match="too few"):
        TailFit.fit(np.arange(9.0), 1.0)          # its larger half: 4, under MIN_TAIL
    assert TailFit.fit(np.arange(10.0), 1.0).start_n_s == 5.0


def test_the_tail_is_the_larger_half_fitted_once_for_every_cusum():
    """One rule for eha-fdd calibrate and the operating study: the exponential's start is the
    median excursion and its scale their mean excess; a CUSUM with too few excursions gets no
    fit and the reason, the others theirs.
    """
    maxima = np.array([1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0])
    fit = TailFit.fit(maxima, 2.0)
    assert fit.start_n_s == 8.0 and fit.start_rate_per_h == 2.5
    assert fit.scale_n_s == pytest.approx(np.mean([2.0, 4.0, 6.0, 8.0]))
    (_, few), *rest = CUSUMS
    fits, unfit = fit_cusums({few: maxima[:3], **{tau: maxima for _, tau in rest}}, 2.0)
    assert list(unfit) == [few] and "too few" in unfit[few]
    assert set(fits) == {tau for _, tau in rest} and fits[rest[0][1]] == fit
    with pytest.raises(ValueError, match=f"calibration runs: {few}: 3 CUSUM excursions: too few"):
        calibrate_cusum([dict(methods=dict(cusum=dict(excursion_hours=2.0, excursions_n_s={
            field: (maxima[:3] if tau == few else maxima).tolist() for field, tau in CUSUMS})))], 1000.0)


def test_separation_z_is_the_per_sample_quantile_of_the_target():
    # one sample in 1000 h at 1 kHz: p = 2.8e-10, z = 6.20
    assert separation_z(1000.0, 1e-3) == pytest.approx(6.2025, abs=1e-3)


def test_a_tail_heavier_than_exponential_is_flagged_by_its_own_counts():
    """The check that sent session 7's 20 ms / 0.5 kN CUSUM back: an exponential over the larger half
    of Pareto-tailed maxima under-states the counts at their largest excursions; on an exponential
    sample it does not.
    """
    rng = np.random.default_rng(3)
    hours = 10.0
    exponential = rng.exponential(5.0, 10000)
    heavy = rng.pareto(2.5, 10000) * 5.0               # shape +0.4: a power-law tail
    assert TailFit.fit(exponential, hours).stated_over_counted(exponential) > UNDERSTATES
    assert TailFit.fit(heavy, hours).stated_over_counted(heavy) < UNDERSTATES
    few = exponential[:max(CHECK_RANKS) - 1]
    assert math.isnan(TailFit.fit(few, hours).stated_over_counted(few))
