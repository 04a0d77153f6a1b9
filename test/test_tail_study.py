"""The tail study (studies.tail_study, eha-fdd tail-study): extrapolation scores on runs with a
known tail, the half-split spread, and the command on a cache of the operating study's runs.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eha_fdd.core.params import DetectorParams
from eha_fdd.studies import operating
from eha_fdd.studies.false_alarms import CUSUMS, TailFit
from eha_fdd.studies.tail_study import (RULES, ParetoTail, Rule, error_per_efold, extrapolation_errors,
                                        half_split_spread, markdown, study)

ROOT = Path(__file__).resolve().parents[1]
LARGER_HALF = next(r for r in RULES if r.name == "larger half")
LARGEST_100 = next(r for r in RULES if r.name == "100 largest")
RUNS, HOURS = 800, 0.005        # runs of 18 s, about 5 excursions each


def runs_of(draw, seed: int = 3) -> list[np.ndarray]:
    """RUNS runs, each a Poisson number of i.i.d. excursion maxima drawn by ``draw(rng, n)`` [N*s]."""
    rng = np.random.default_rng(seed)
    return [draw(rng, n) for n in rng.poisson(5.0, RUNS)]


def exponential(rng, n):
    return rng.exponential(7.0, n)


def mixture(rng, n):
    """Most excursions from a short tail, a tenth from a long one: the far tail is the long one's,
    which an exponential fitted near the start does not see.
    """
    return np.where(rng.random(n) < 0.1, rng.exponential(20.0, n), rng.exponential(5.0, n))


def far_mean_error(errors) -> float:
    far = errors.distance >= np.percentile(errors.distance, 80.0)
    return float(np.mean(errors.log_error[far]))


@pytest.mark.parametrize("rule", [LARGER_HALF, LARGEST_100])
def test_exponential_rules_extrapolate_an_exponential_tail_small_and_unbiased(rule):
    by_run = runs_of(exponential)
    errors = extrapolation_errors(by_run, np.full(RUNS, HOURS), rule, 8, 40, seed=8)
    per_efold, distance = error_per_efold(errors)
    assert distance > 2.0                       # the sub-samples do reach beyond the fit's start
    assert np.all(errors.count >= 10) and np.all(np.isfinite(errors.log_error))
    # the scale from k excursions errs ~1/sqrt(k) per e-fold: 0.06 (half of ~500), 0.1 (100)
    assert per_efold < 0.2
    assert abs(far_mean_error(errors)) < 0.15


def test_a_wrong_tail_scores_worse():
    """The larger half's exponential on a mixture: the far tail is heavier than the fit near its
    start, so the rate is under-predicted and the error per e-fold grows.
    """
    hours = np.full(RUNS, HOURS)
    right = extrapolation_errors(runs_of(exponential), hours, LARGER_HALF, 8, 40, seed=8)
    wrong = extrapolation_errors(runs_of(mixture), hours, LARGER_HALF, 8, 40, seed=8)
    assert error_per_efold(wrong)[0] > 2.0 * error_per_efold(right)[0]
    assert far_mean_error(wrong) < -0.3


def test_the_same_seed_draws_the_same_runs():
    by_run, hours = runs_of(exponential), np.full(RUNS, HOURS)
    a = extrapolation_errors(by_run, hours, LARGER_HALF, 16, 5, seed=16)
    b = extrapolation_errors(by_run, hours, LARGER_HALF, 16, 5, seed=16)
    c = extrapolation_errors(by_run, hours, LARGER_HALF, 16, 5, seed=17)
    assert np.array_equal(a.log_error, b.log_error) and not np.array_equal(a.log_error, c.log_error)


def test_a_rule_taking_nearly_all_excursions_is_not_scored():
    """1000 largest of ~250 excursions in a 1/16 sample: no score, '--' in the table."""
    errors = extrapolation_errors(runs_of(exponential), np.full(RUNS, HOURS), Rule("1000", count=1000), 16, 5, 16)
    assert len(errors.distance) == 0 and all(math.isnan(v) for v in error_per_efold(errors))


def test_half_split_spread_shrinks_with_the_excursions_fitted():
    by_run, hours = runs_of(exponential), np.full(RUNS, HOURS)
    few = half_split_spread(by_run, hours, Rule("40 largest", count=40), 3000.0, splits=30)
    many = half_split_spread(by_run, hours, LARGER_HALF, 3000.0, splits=30)
    assert 1.0 < many < few


def test_pareto_tail_threshold_inverts_its_rate():
    start = TailFit.fit(np.random.default_rng(0).exponential(7.0, 2000), 10.0, with_shape=False)
    for shape in (-0.1, 0.2):
        tail = ParetoTail(start, shape, 6.0)
        assert tail.rate_per_hour(tail.threshold(3000.0)) == pytest.approx(1.0 / 3000.0, rel=1e-9)


def test_study_table_has_every_rule_and_cusum():
    by_run = runs_of(exponential)
    taus = [tau for _, tau in CUSUMS]
    result = study({tau: by_run for tau in taus}, np.full(RUNS, HOURS), 3000.0, 3, rules=RULES[:2])
    table = markdown(result, {tau: tau for tau in taus})
    lines = table.splitlines()
    assert len(lines) == 2 + 2 and lines[2].startswith("| 40 largest |") and " / ".join(taus) in lines[0]
    assert result["excursions"][taus[0]] == sum(len(m) for m in by_run)


def cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    """This worktree's eha-fdd (the installed one imports main's copy)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "eha_fdd.app.cli", "tail-study", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=600)


def test_cli_refuses_a_cache_without_the_runs(tmp_path):
    proc = cli("--cache", tmp_path / "cache", "--calibration-runs", 3, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "3 of the 3 calibration runs are not cached" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_cli_on_a_cache_of_simulated_runs(tmp_path):
    """Two runs simulated by the operating study's own code: too few excursions for most rules
    ('--'), but every row is written and the excursions are the operating study's.
    """
    cache = tmp_path / "cache"
    paths = operating.simulate_runs(range(2), False, cache / "calibration", 1000.0, 24.0, workers=1)
    proc = cli("--cache", cache, "--calibration-runs", 2, "--repeats", 2, "--workers", 1, "--out", tmp_path / "out",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    table = (tmp_path / "out" / "tail_study.md").read_text().splitlines()
    assert [row.split(" | ")[0] for row in table[2:]] == [f"| {r.name}" for r in RULES]
    result = json.loads((tmp_path / "out" / "tail_study.json").read_text())
    evaluated = operating.evaluate_cache(paths, {"cusum": operating.with_method(DetectorParams(), "cusum")},
                                         operating.SCALES, 24.0, 1)
    assert result["runs"] == 2
    assert result["hours"] == pytest.approx(sum(r["methods"]["cusum"]["excursion_hours"] for r in evaluated))
    for field, tau in CUSUMS:
        assert result["excursions"][tau] == sum(len(r["methods"]["cusum"]["excursions_n_s"][field])
                                                for r in evaluated)
