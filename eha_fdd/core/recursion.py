"""First-order linear recursions solved on arrays (the batch path's filters and observer modes).

A log-step (Hillis-Steele) scan in numpy: vectorised, stable for |a| < 1 (every term it adds is
damped), and the same values as the sequential loop up to rounding. It replaces
``scipy.signal.lfilter``, whose import costs a fresh process ~0.7 s of CPU for one function.
"""
from __future__ import annotations

import numpy as np

# a^s below this adds nothing a double can hold (relative to the terms kept): the scan stops
NEGLIGIBLE = 1e-18


def first_order(a, x: np.ndarray, y0=0.0) -> np.ndarray:
    """y[k] = a y[k-1] + x[k] for k = 0 .. N-1, from y[-1] = ``y0``.

    In log2(N) steps at most: after the step of distance s, y[k] holds the terms of x[k - d]
    for d < 2s (each times a^d); steps stop once a^s is below ``NEGLIGIBLE``, since the terms
    left out are smaller than that relative to those kept.

    Parameters
    ----------
    a : float or complex
        The pole, |a| < 1 (a = 0 gives y = x).
    x : ndarray, shape (N,)
        The input, real or complex, in any unit U.
    y0 : float or complex
        The output before the first sample [U].

    Returns
    -------
    ndarray, shape (N,)
        y [U]; complex if any of ``a``, ``x``, ``y0`` is. Empty for empty ``x``.

    """
    x = np.asarray(x)
    y = x.astype(np.result_type(a, x, y0), copy=True)
    if not len(y):
        return y
    y[0] += a * y0
    s, power = 1, a
    while s < len(y) and abs(power) >= NEGLIGIBLE:
        y[s:] += power * y[:-s]      # the right side is a new array: old values, as the scan needs
        s, power = 2 * s, power * power
    return y
