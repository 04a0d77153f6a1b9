"""Which tail to fit to the CUSUM's excursion maxima: candidate rules judged by how well they
extrapolate, on calibration runs alone (README, method cusum, "Which tail").

A threshold for one false alarm in thousands of hours is an extrapolation of the excursions'
tail far beyond what the calibration counts, so a rule is scored on the one thing it is used
for: fitted on a random 1/F of the runs, how far off is its predicted rate at the levels the
other runs count (``extrapolation_errors``), per e-fold of rate beyond the fit's start
(``error_per_efold``). Runs, not excursions, are drawn: a run's excursions share its rig and
scenario. Beside it, how much two halves of the runs disagree at the full calibration's
threshold (``half_split_spread``): the spread of the stated rate between two calibrations.

The exponential fits are ``false_alarms.TailFit``'s (the one eha-fdd calibrate uses); the
generalised Pareto's fitted shape is the alternative tried.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.stats import genpareto

from .false_alarms import TAIL_FRACTION, TailFit

# sub-sample sizes 1/F the rules are fitted on (the README table's two columns)
FRACTIONS_F = (8, 16)
# levels counted fewer times than this in the other runs are not scored (their count is noise)
MIN_COUNT = 10
# levels scored per repeat: the other runs' j-th largest excursion, j geometric from MIN_COUNT
LEVELS = 40
# a rule that would take more than this share of a sample's excursions is not that rule (the
# 400 largest of 420 is nearly all of them): no score
MAX_SHARE = 0.9
# a predicted rate of 0 (a Pareto tail with negative shape ending below a counted level) scores
# as this log error, a 22000x miss, instead of -inf
FLOOR_LOG_ERROR = -10.0
# the far end of each rule's scores its error per e-fold is taken over: D at or above this percentile
FAR_PERCENTILE = 80.0
# random half splits of the runs for the calibration-to-calibration spread, and their generator's seed
HALF_SPLITS = 100
HALF_SPLIT_SEED = 1


@dataclass(frozen=True)
class Rule:
    """A candidate tail: which excursions it is fitted to, and its form.

    Attributes
    ----------
    name : str
        As the table shows it.
    count : int or None
        Fit to the ``count`` largest excursions ...
    fraction : float or None
        ... or to the largest ``fraction`` of them (one of the two is set).
    pareto : bool
        A generalised Pareto with fitted shape instead of the exponential (shape 0).
    block : bool
        Fit to each run's largest excursion only (block maxima: one per run, independent).

    """

    name: str
    count: int | None = None
    fraction: float | None = None
    pareto: bool = False
    block: bool = False

    def size(self, n: int) -> int | None:
        """How many of ``n`` maxima the tail takes; None where that is more than ``MAX_SHARE`` of them."""
        k = self.count if self.count is not None else int(self.fraction * n)
        return k if k <= MAX_SHARE * n else None


RULES = (
    Rule("40 largest", count=40),
    Rule("100 largest", count=100),
    Rule("400 largest", count=400),
    Rule("1000 largest", count=1000),
    Rule("largest 20 %", fraction=0.2),
    Rule("larger half", fraction=TAIL_FRACTION),
    Rule("generalised Pareto, fitted shape, 400 largest", count=400, pareto=True),
    Rule("per-run block maxima, exponential, larger half", fraction=0.5, block=True),
)


@dataclass(frozen=True)
class ParetoTail:
    """A generalised Pareto tail above an exponential fit's start: the same start and rate there,
    the shape and scale fitted by maximum likelihood to the same excesses.
    """

    start: TailFit
    shape: float
    scale_n_s: float

    @property
    def start_n_s(self) -> float:
        return self.start.start_n_s

    @property
    def start_rate_per_h(self) -> float:
        return self.start.start_rate_per_h

    def rate_per_hour(self, h):
        """Predicted excursions per hour reaching ``h`` [N*s]; 0 beyond a negative shape's end."""
        excess = np.asarray(h, dtype=float) - self.start_n_s
        return self.start_rate_per_h * genpareto.sf(excess, self.shape, scale=self.scale_n_s)

    def threshold(self, mean_hours_between: float) -> float:
        """The level [N*s] reached once per ``mean_hours_between`` hours."""
        p = 1.0 / (self.start_rate_per_h * mean_hours_between)
        return self.start_n_s + float(genpareto.isf(p, self.shape, scale=self.scale_n_s))


def fit_rule(rule: Rule, maxima: np.ndarray, hours: float) -> TailFit | ParetoTail | None:
    """``rule``'s tail of ``maxima`` (excursion maxima [N*s] of ``hours`` of runs [h]; for a block
    rule, the runs' largest); None where the rule takes too many or too few (``TailFit.fit``'s least).
    """
    k = rule.size(len(maxima))
    if k is None:
        return None
    top = np.sort(maxima)[::-1][:k]
    try:
        fit = TailFit.fit(top, hours, fraction=1.0, with_shape=False)     # the tail is all of ``top``
    except ValueError:
        return None
    if not rule.pareto:
        return fit
    shape, _, scale = genpareto.fit(top[:-1] - fit.start_n_s, floc=0.0)
    return ParetoTail(fit, float(shape), float(scale))


class Runs(NamedTuple):
    """One CUSUM's excursion maxima of every run, flattened.

    Attributes
    ----------
    maxima : ndarray, shape (M,)
        Every excursion's maximum [N*s], run after run.
    run : ndarray, shape (M,)
        The run each comes from (its index).
    hours : ndarray, shape (R,)
        Each run's armed hours [h].
    block : ndarray, shape (R,)
        Each run's largest excursion [N*s]; nan for a run without any.

    """

    maxima: np.ndarray
    run: np.ndarray
    hours: np.ndarray
    block: np.ndarray

    @classmethod
    def of(cls, maxima_by_run, hours_by_run) -> "Runs":
        sizes = [len(m) for m in maxima_by_run]
        flat = np.concatenate([np.asarray(m, dtype=float) for m in maxima_by_run] + [np.zeros(0)])
        block = np.array([np.max(m) if len(m) else np.nan for m in maxima_by_run])
        return cls(flat, np.repeat(np.arange(len(sizes)), sizes), np.asarray(hours_by_run, dtype=float), block)

    def fit(self, rule: Rule, pick: np.ndarray) -> TailFit | ParetoTail | None:
        """``rule``'s tail on the runs where ``pick`` (bool, shape (R,)) is set."""
        maxima = self.block[pick & ~np.isnan(self.block)] if rule.block else self.maxima[pick[self.run]]
        return fit_rule(rule, maxima, float(self.hours[pick].sum()))


class Errors(NamedTuple):
    """A rule's scores, one per level and repeat.

    Attributes
    ----------
    distance : ndarray
        D = ln(rate at the fit's start / rate counted at the level): e-folds of rate beyond the
        fit's start (in an exponential tail, fitted scales).
    log_error : ndarray
        ln(predicted rate / counted rate) at the level (-inf where the prediction is 0).
    count : ndarray
        Excursions the other runs count at the level (its counting noise in log rate is 1/count).

    """

    distance: np.ndarray
    log_error: np.ndarray
    count: np.ndarray


def extrapolation_errors(maxima_by_run, hours_by_run, rule: Rule, fraction_f: int, repeats: int,
                         seed: int) -> Errors:
    """How far ``rule``'s tail, fitted on a random 1/``fraction_f`` of the runs, is off at the
    levels the other runs count at least ``MIN_COUNT`` times beyond the fit's start.

    Parameters
    ----------
    maxima_by_run : list of ndarray
        Each run's excursion maxima of one CUSUM [N*s].
    hours_by_run : array_like, shape (R,)
        Each run's armed hours [h].
    rule : Rule
        The tail tried.
    fraction_f : int
        F: each repeat fits on R // F runs drawn without replacement.
    repeats : int
        Random draws.
    seed : int
        Of the draws' generator: the same seed draws the same runs for every rule and CUSUM.

    Returns
    -------
    Errors
        Every scored level of every repeat; repeats whose sample the rule cannot fit score none.

    """
    runs = Runs.of(maxima_by_run, hours_by_run)
    n_runs = len(runs.hours)
    rng = np.random.default_rng(seed)
    parts = []
    for _ in range(repeats):
        pick = np.zeros(n_runs, bool)
        pick[rng.choice(n_runs, n_runs // fraction_f, replace=False)] = True
        fit = runs.fit(rule, pick)
        counted = np.sort(runs.maxima[~pick[runs.run]])[::-1]
        if fit is None or len(counted) < MIN_COUNT:
            continue
        j = np.unique(np.round(np.geomspace(MIN_COUNT, len(counted), LEVELS)).astype(int))
        level = counted[j - 1]
        j = j[level > fit.start_n_s]
        observed = j / runs.hours[~pick].sum()
        with np.errstate(divide="ignore"):
            error = np.log(fit.rate_per_hour(counted[j - 1])) - np.log(observed)
        parts.append(np.stack([np.log(fit.start_rate_per_h / observed), error, j]))
    rows = np.concatenate(parts, axis=1) if parts else np.zeros((3, 0))
    return Errors(rows[0], rows[1], rows[2].astype(int))


def error_per_efold(errors: Errors) -> tuple[float, float]:
    """A rule's log error per e-fold of extrapolation, at the farthest distances it reached.

    Over the scores with D at or above its ``FAR_PERCENTILE``: sqrt(mean(error^2 - 1/count)) / mean(D),
    the rms log error less the counting noise (Poisson: variance 1/count), per e-fold. Times a
    threshold's D it is that threshold's expected log error.

    Returns
    -------
    per_efold, distance : float, float
        The error per e-fold and the mean D it is taken at; nan, nan without scores.

    """
    if len(errors.distance) == 0:
        return math.nan, math.nan
    error = np.where(np.isfinite(errors.log_error), errors.log_error, FLOOR_LOG_ERROR)
    far = errors.distance >= np.percentile(errors.distance, FAR_PERCENTILE)
    excess = max(float(np.mean(error[far] ** 2 - 1.0 / errors.count[far])), 0.0)
    distance = float(np.mean(errors.distance[far]))
    return math.sqrt(excess) / distance, distance


def half_split_spread(maxima_by_run, hours_by_run, rule: Rule, mean_hours_between: float,
                      splits: int = HALF_SPLITS, seed: int = HALF_SPLIT_SEED) -> float:
    """How far apart two calibrations as large as all the runs state the rate at the threshold.

    The full runs' ``rule`` tail sets the threshold for one false alarm per ``mean_hours_between``
    hours; each of ``splits`` random halves of the runs and its complement state the rate there.
    The rms of their log-rate difference, / sqrt(2) to scale two half-size calibrations to two
    full-size ones (variance ~ 1/hours), is returned as a factor.

    Returns
    -------
    float
        exp(rms / sqrt(2)); nan where the rule cannot fit all the runs or some half, inf where
        some half's tail ends below the threshold.

    """
    runs = Runs.of(maxima_by_run, hours_by_run)
    n_runs = len(runs.hours)
    full = runs.fit(rule, np.ones(n_runs, bool))
    if full is None:
        return math.nan
    h = full.threshold(mean_hours_between)
    rng = np.random.default_rng(seed)
    differences = []
    for _ in range(splits):
        half = rng.permutation(n_runs) < n_runs // 2
        fits = (runs.fit(rule, half), runs.fit(rule, ~half))
        if None in fits:
            return math.nan
        with np.errstate(divide="ignore", invalid="ignore"):
            differences.append(float(np.log(fits[0].rate_per_hour(h)) - np.log(fits[1].rate_per_hour(h))))
    if not np.all(np.isfinite(differences)):
        return math.inf     # a half's tail ends below h (a Pareto shape < 0): it states no rate there
    return math.exp(math.sqrt(np.mean(np.square(differences))) / math.sqrt(2.0))


def study(maxima: dict[str, list[np.ndarray]], hours_by_run, mean_hours_between: float, repeats: int,
          rules=RULES) -> dict:
    """Every rule on every CUSUM: error per e-fold for each F in ``FRACTIONS_F`` (drawn with seed F,
    the same runs for every rule and CUSUM) and the half-split spread.

    Parameters
    ----------
    maxima : dict
        Threshold name -> each run's excursion maxima of that CUSUM [N*s].
    hours_by_run : array_like, shape (R,)
        Each run's armed hours [h].
    mean_hours_between : float
        What each CUSUM's threshold is set for [h] (``false_alarms.share_hours`` of the target).
    repeats : int
        Random 1/F samples per F.
    rules : sequence of Rule
        The candidates (``RULES``: the README table's).

    Returns
    -------
    dict
        JSON-ready: runs, hours, excursions per CUSUM, and per rule and CUSUM the scores.

    """
    table = {}
    for rule in rules:
        table[rule.name] = {}
        for tau, by_run in maxima.items():
            cell = {}
            for f in FRACTIONS_F:
                errors = extrapolation_errors(by_run, hours_by_run, rule, f, repeats, seed=f)
                per_efold, distance = error_per_efold(errors)
                cell[f"F{f}"] = dict(per_efold=per_efold, distance=distance)
            cell["half_split_factor"] = half_split_spread(by_run, hours_by_run, rule, mean_hours_between)
            table[rule.name][tau] = cell
    return dict(runs=len(hours_by_run), hours=float(np.sum(hours_by_run)), mean_hours_between=mean_hours_between,
                repeats=repeats, fractions_f=list(FRACTIONS_F), half_splits=HALF_SPLITS,
                excursions={tau: int(sum(len(m) for m in by_run)) for tau, by_run in maxima.items()}, rules=table)


def markdown(result: dict, labels: dict[str, str]) -> str:
    """The README's table of ``study``'s result; ``labels``: threshold name -> column label."""
    def cells(rule: str, key: str, show) -> str:
        values = [result["rules"][rule][tau][key] for tau in labels]
        values = [v["per_efold"] if isinstance(v, dict) else v for v in values]
        return " / ".join("--" if math.isnan(v) else "∞" if math.isinf(v) else show(v) for v in values)

    def factor(v: float) -> str:       # two digits
        return f"{v:.1f}x" if v < 10.0 else f"{v:.0f}x"

    names = " / ".join(labels.values())
    f0, *more = result["fractions_f"]
    rows = [f"| tail (exponential unless named) | log error per e-fold, F = {f0}: {names} | "
            + "".join(f"F = {f} | " for f in more)
            + f"two calibrations of {result['hours']:.1f} h at h (rms) |",
            "|---|---|" + "---|" * len(more) + "---|"]
    for rule in result["rules"]:
        rows.append(f"| {rule} | " + "".join(cells(rule, f"F{f}", "{:.2f}".format) + " | "
                                             for f in result["fractions_f"])
                    + cells(rule, "half_split_factor", factor) + " |")
    return "\n".join(rows) + "\n"
