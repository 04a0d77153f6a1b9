"""The CUSUM's false-alarm rate: from its excursions on nominal runs to a threshold for a target
mean time between false alarms, and back.

A CUSUM g restarts from 0 after every excursion; a false alarm at threshold h is an excursion
whose maximum reaches h, so the false-alarm rate at h is the rate of such excursions per hour
of nominal operation. Where they are counted often enough that rate is measured; beyond, the
excursion maxima's tail is extrapolated as exponential: Siegmund's approximation of the
average run length (Basseville & Nikiforov, Eq. 5.2.44; Siegmund 1985) makes the CUSUM's
tail P(max > h) ~ C exp(-theta h) for any increment law with a finite moment generating
function, the Cramer-Lundberg form. theta is not computed from i.i.d. theory: the demand
push is filtered and serially correlated, so the exponential's scale is fitted to the larger
half of the excursions (a generalised Pareto tail with shape 0; its maximum-likelihood scale is
their mean excess over the tail's start, the median excursion). The fitted shape of a free
generalised Pareto is reported beside it (diagnostic only: fitted, its noise makes the
extrapolation worse, see ``TAIL_FRACTION``).

Method cusum ORs k CUSUMs (``CUSUMS``); each threshold is set for its share, 1/k, of the target
rate (``share_hours``), so their OR's rate is at most the target's (the union bound; equal but for
alarms two raise at once). The scaled CUSUM's push is in units of its scale (``residuals.PushScale``),
so its g, and its fit's ``*_n_s``, are in s rather than N*s.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np
from scipy.stats import genpareto

from ..core.params import DetectionParams
from ..core.pipeline import LATCH_INPUTS

# the share of the excursions (the largest) the tail is fitted to. Chosen by extrapolation on the
# 7000 calibration runs alone (README, "Which tail"): fitted on 1/8 of the runs, predicting the
# rate the other 7/8 count up to 6 e-folds beyond the tail's start, the exponential on the larger
# half errs 0.10-0.17 in log rate per e-fold against 0.21-0.42 for the 40 largest, and a free
# generalised Pareto's shape noise makes it 0.3-1.3; two halves of the runs disagree at the
# thresholds by 2-2.6x (rms, scaled to the full hours) against 4-15x for the 40 largest
TAIL_FRACTION = 0.5
# fewer in the tail is no fit
MIN_TAIL = 5

# the calibration's own counts a tail fit must not under-state by more than 2x (TailFit.stated_over_counted)
CHECK_RANKS = (10, 30)
UNDERSTATES = 0.5

# method cusum's CUSUMs: (batch-output field, its threshold's DetectionParams field)
CUSUMS = LATCH_INPUTS["cusum"]


def threshold_units() -> dict[str, str]:
    """Each CUSUM threshold's unit by its name (``CUSUMS``): N*s, or s for the scaled CUSUM."""
    units = {f.name: f.metadata["unit"] for f in fields(DetectionParams)}
    return {tau: units[tau] for _, tau in CUSUMS}


def share_hours(target_hours: float) -> float:
    """Mean time between false alarms each of the k ``CUSUMS`` is set for [h]: 1/k of the target's rate."""
    return target_hours * len(CUSUMS)


def excursion_maxima(g: np.ndarray) -> np.ndarray:
    """The maximum of every excursion of a CUSUM away from 0.

    Parameters
    ----------
    g : ndarray, shape (N,)
        The CUSUM over one stretch of consecutive samples [any unit].

    Returns
    -------
    ndarray
        One maximum per excursion, in time order (an excursion still open at the end counts).

    """
    g = np.asarray(g, dtype=float)
    up = g > 0.0
    if not up.any():
        return np.zeros(0)
    # label each run of positive samples, take its maximum
    starts = np.flatnonzero(up & ~np.concatenate([[False], up[:-1]]))
    label = np.cumsum(up & ~np.concatenate([[False], up[:-1]]))[up] - 1
    out = np.full(len(starts), -np.inf)
    np.maximum.at(out, label, g[up])
    return out


@dataclass
class TailFit:
    """False-alarm rate against threshold, from nominal excursion maxima.

    Attributes
    ----------
    hours : float
        Nominal operation the maxima come from [h].
    start_n_s : float
        Where the fitted tail starts [N*s]: the smallest of the largest ``TAIL_FRACTION`` of the maxima.
    start_rate_per_h : float
        Excursions per hour reaching ``start_n_s`` [1/h].
    scale_n_s : float
        The exponential tail's scale 1/theta [N*s].
    shape : float
        A free generalised Pareto's fitted shape over the same excursions (diagnostic only).

    """

    hours: float
    start_n_s: float
    start_rate_per_h: float
    scale_n_s: float
    shape: float

    @classmethod
    def fit(cls, maxima: np.ndarray, hours: float, fraction: float = TAIL_FRACTION,
            with_shape: bool = True) -> "TailFit":
        """Fit the tail of ``maxima`` (every excursion of ``hours`` of nominal runs) on their largest
        ``fraction``; without ``with_shape`` the diagnostic shape (a slow numerical fit) is nan.
        """
        maxima = np.asarray(maxima, dtype=float)
        top = np.sort(maxima)[::-1][:int(fraction * len(maxima))]
        if len(top) < MIN_TAIL:
            raise ValueError(f"{len(maxima)} CUSUM excursions: too few nominal data to fit a tail "
                             f"(at least {math.ceil(MIN_TAIL / fraction)})")
        start = float(top[-1])
        excess = top[:-1] - start
        shape = float(genpareto.fit(excess, floc=0.0)[0]) if with_shape and np.ptp(excess) > 0 else math.nan
        return cls(hours=hours, start_n_s=start, start_rate_per_h=len(top) / hours,
                   scale_n_s=float(np.mean(excess)), shape=shape)

    def rate_per_hour(self, h):
        """Predicted false alarms per hour at threshold ``h`` [N*s] (h >= the tail's start)."""
        return self.start_rate_per_h * np.exp(-(np.asarray(h, dtype=float) - self.start_n_s) / self.scale_n_s)

    def threshold(self, mean_hours_between: float) -> float:
        """The threshold [N*s] for one false alarm per ``mean_hours_between`` hours."""
        return self.start_n_s + self.scale_n_s * math.log(self.start_rate_per_h * mean_hours_between)

    def stated_over_counted(self, maxima: np.ndarray) -> float:
        """The smallest ratio of stated to counted rate at the ``CHECK_RANKS`` largest of the
        ``maxima`` it was fitted to (nan with fewer): below ``UNDERSTATES`` the tail is heavier than
        the exponential and the threshold too low. The halves of a calibration share such a bias,
        so only their own counts show it (session 7: a 20 ms CUSUM stating 0.39 of its 10th largest
        count, held out counted 2-9x above its stated rate).
        """
        m = np.sort(np.asarray(maxima, dtype=float))[::-1]
        if len(m) < max(CHECK_RANKS):
            return math.nan
        return float(min(self.rate_per_hour(m[j - 1]) / (j / self.hours) for j in CHECK_RANKS))

    def as_dict(self) -> dict:
        return asdict(self)


def fit_cusums(maxima: dict[str, np.ndarray], hours: float) -> tuple[dict[str, TailFit], dict[str, str]]:
    """Each CUSUM's tail from nominal excursions, by its threshold name (``CUSUMS``); its threshold
    for the target is ``fit.threshold(share_hours(target_hours))``.

    Parameters
    ----------
    maxima : dict
        Threshold name -> every excursion maximum of that CUSUM in the nominal runs [N*s].
    hours : float
        The nominal operation they come from [h].

    Returns
    -------
    fits, unfit : dict, dict
        The tail fit of each CUSUM that has one, and why each other has none (too few excursions).

    """
    fits, unfit = {}, {}
    for _, tau in CUSUMS:
        try:
            fits[tau] = TailFit.fit(maxima[tau], hours)
        except ValueError as exc:
            unfit[tau] = str(exc)
    return fits, unfit


def calibrated(det_params, outputs: list[dict], excursions: dict[str, np.ndarray], hours: float,
               variance_factor: float = 3.0, error_factor: float = 1.25, push_factor: float = 1.25,
               target_hours: float = 1000.0):
    """The thresholds ``eha-fdd calibrate`` chooses from nominal (unjammed) runs, set in ``det_params``.

    Parameters
    ----------
    det_params : DetectorParams
        What the runs were replayed with (method thesis: its indicators where its latch is armed).
    outputs : list of dict
        Each run's detector output (``Detector.run``; at least ``armed`` and what ``table.calibrate``
        reads).
    excursions : dict
        Threshold name (``CUSUMS``) -> every excursion maximum of that CUSUM in the runs.
    hours : float
        The nominal operation they come from [h].
    variance_factor, error_factor, push_factor : float
        ``table.calibrate``'s factors on the largest nominal indicator.
    target_hours : float
        Mean time between false alarms [h] of method cusum, each CUSUM for its share.

    Returns
    -------
    det_params : DetectorParams
        With every threshold chosen (a CUSUM's kept where its excursions are too few to fit).
    report : str
        One line: each threshold and what it came from, with a warning where a tail under-states
        its own counts.

    """
    from .table import calibrate   # (here: table imports the bench, which this module need not)

    d = det_params.detection
    tau_v, tau_e, tau_p, report = calibrate(outputs, [o["armed"] for o in outputs], variance_factor,
                                            error_factor, push_factor, d.stall_travel_threshold_m)
    each = share_hours(target_hours)
    fits, unfit = fit_cusums(excursions, hours)
    taus, notes = {}, []
    units = threshold_units()
    for field, tau_name in CUSUMS:
        unit = units[tau_name]
        if tau_name in fits:
            fit = fits[tau_name]
            taus[tau_name] = fit.threshold(each)
            ratio = fit.stated_over_counted(excursions[tau_name])
            warn = (f" WARNING: the tail states only {ratio:.2f} of the rate counted at its {CHECK_RANKS[0]}th/"
                    f"{CHECK_RANKS[1]}th largest excursion (heavier than exponential): this threshold is likely "
                    f"too low" if ratio < UNDERSTATES else "")
            notes.append(f"{field}: {len(excursions[tau_name])} excursions in {hours:.3g} h, tail from "
                         f"{fit.start_n_s:.4g} {unit} at {fit.start_rate_per_h:.4g}/h, scale {fit.scale_n_s:.4g} "
                         f"{unit} -> {tau_name} {taus[tau_name]:.4g} {unit}{warn}")
        else:
            taus[tau_name] = getattr(d, tau_name)
            notes.append(f"{field}: {unfit[tau_name]}: {tau_name} kept ({taus[tau_name]:g} {unit})")
    cusum = "; ".join(notes) + f" (each for one false alarm in {each:g} h: together one in {target_hours:g} h)"
    det_params = replace(det_params, detection=replace(
        d, variance_threshold_n2_per_s2=tau_v, error_threshold_m=tau_e,
        stall_push_threshold_n=tau_p if tau_p is not None and tau_p > 0 else d.stall_push_threshold_n, **taus))
    push = (f"max stall push with travel >= {d.stall_travel_threshold_m * 1e3:g} mm "
            f"{report['max_push_with_travel_n']:.4g} N -> tau {tau_p:.4g} N" if tau_p else
            f"stall travel never reached {d.stall_travel_threshold_m * 1e3:g} mm: stall push threshold kept "
            f"({d.stall_push_threshold_n:g} N)")
    return det_params, (f"{report['rule']}: {report['nominal_runs']} runs, max variance "
                        f"{report['max_variance_n2_per_s2']:.4g} (N/s)^2 -> tau {tau_v:.4g}; max moving average |e| "
                        f"{report['max_error_mean_m'] * 1e3:.4f} mm -> tau {tau_e * 1e3:.4f} mm; {push}; {cusum}")


def observed_rate_per_hour(maxima: np.ndarray, hours: float, h) -> np.ndarray:
    """Counted false alarms per hour at thresholds ``h``: excursions reaching each."""
    m = np.sort(np.asarray(maxima, dtype=float))
    return (len(m) - np.searchsorted(m, np.asarray(h, dtype=float), side="left")) / hours


def bootstrap_rates(maxima_by_run: list[np.ndarray], hours_by_run, h, draws: int = 400, seed: int = 0,
                    fraction: float = TAIL_FRACTION) -> np.ndarray:
    """The tail fit's predicted rate at thresholds ``h`` over runs drawn with replacement.

    Runs, not excursions, are resampled: excursions within a run share its scenario and rig, so
    this keeps their dependence. The spread is how far the stated rate can be trusted from this
    much nominal operation.

    Parameters
    ----------
    maxima_by_run : list of ndarray
        Each run's excursion maxima [N*s].
    hours_by_run : array_like, shape (R,)
        Each run's nominal hours [h] (its samples the excursions come from).
    h : array_like, shape (M,)
        Thresholds [N*s].
    draws : int
        Resamples.
    seed : int
        Of the resampling's generator (the band is reproducible).
    fraction : float
        Share of the excursions (the largest) each fit takes (``TailFit.fit``).

    Returns
    -------
    ndarray, shape (draws, M)
        Predicted false alarms per hour [1/h]; nan for a draw with too few excursions to fit a tail.

    """
    rng = np.random.default_rng(seed)
    hours_by_run = np.asarray(hours_by_run, dtype=float)
    out = np.empty((draws, np.size(h)))
    for b in range(draws):
        pick = rng.integers(0, len(maxima_by_run), len(maxima_by_run))
        try:
            fit = TailFit.fit(np.concatenate([maxima_by_run[i] for i in pick]), float(hours_by_run[pick].sum()),
                              fraction, with_shape=False)
        except ValueError:     # the excursions are in so few runs that this draw missed them
            out[b] = np.nan
            continue
        out[b] = fit.rate_per_hour(h)
    return out
