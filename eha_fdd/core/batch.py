"""Vectorised batch path of ``Detector``: the same recursions as ``step()``, solved array-wise.

``Detector.run(..., fast=True)`` lands here. It is not bit-identical to ``step()``: the observer
is run in its modal coordinates (one first-order recursion, ``recursion.first_order``, per
eigenvalue of the scaled discrete matrix), the low-passes by the same recursion, and the windows
by cumulative sums; rounding differs. Tolerance (tested over the Table 5.1 cases, both structures
and all four methods): every output within ``FAST_RTOL`` of that output's peak magnitude over the run (nan where
``step()`` has nan), and the same decisions sample by sample, hence the same jam stamp, on
every tested run; only an indicator within that tolerance of its threshold could decide
differently.

State lives in the streaming objects: each call starts from the detector's current state
(observer, filters, window contents, warm-up count, latch, last stamp) and leaves it where
``step()`` would have, so fast calls may follow each other chunk after chunk, and may be mixed
with ``step()`` and the exact ``run()``.

No rule is re-implemented here: gap restarts (``GapWatch.restarts``), first-sample start-ups
(``Estimator.sensorless_state`` and the filters' ``run``), arming (``Evaluator.arm``), the
latch (``JamLatch.run``) and the jam index (``decision.jam_index``) are the methods ``step()``
and the exact ``run()`` use, so the paths cannot decide by different rules.
"""
from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .decision import jam_index
from .observers import STATE_SCALE, ObserverDesign
from .pipeline import CUSUMS
from .recursion import first_order

FAST_RTOL = 1e-9
# samples per internal block: bounds the temporaries (5 complex modes) at a few MB
CHUNK = 1 << 16


class _Modal:
    """The observer z[k+1] = phi z[k] + gamma w[k] (the exact-ZOH Sec. 5.1.2 observer with
    Eq. 5.18-5.19, or the augmented one) in the eigenbasis of the scaled phi, where it
    is five independent first-order recursions. Scaling first keeps the eigenvector matrix
    well conditioned (cond ~ 500 for the default designs), so the modal round trip costs
    about 1e-13 relative. Of a complex-conjugate pair only one mode is run (the state is
    real, so the other is its conjugate); real modes run in real arithmetic.
    """

    def __init__(self, design: ObserverDesign):
        s = STATE_SCALE
        lam, v = np.linalg.eig(design.phi / s[:, None] * s[None, :])
        keep = lam.imag >= 0                          # one of each conjugate pair
        self.real = lam.imag[keep] == 0
        self.lam = lam[keep]
        self.vinv = np.linalg.inv(v)[keep] / s[None, :]                         # unscaled state -> modal
        self.v = v[:, keep] * s[:, None] * np.where(self.real, 1.0, 2.0)      # z = Re(v q)
        b = self.vinv @ design.gamma                  # modal input matrix
        self.b_re, self.b_im = np.ascontiguousarray(b.real), np.ascontiguousarray(b.imag)
        # read-outs of disturbance (h . z), velocity z[1], load pressure z[2] from the real
        # parts of real modes and the real and imaginary parts of complex ones
        c = np.vstack([design.h, np.eye(5)[1], np.eye(5)[2]]) @ self.v
        self.c = np.hstack([c.real, -c[:, ~self.real].imag])

    def run(self, z0: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The observer over a block from state ``z0``.

        Parameters
        ----------
        z0 : ndarray, shape (5,)
            State before the first sample's update.
        w : ndarray, shape (3, N)
            Inputs: torque [N*m], position [m], speed [rad/s].

        Returns
        -------
        read : ndarray, shape (3, N)
            Before each sample's update: disturbance [N] (Eq. 5.18 for the thesis structure),
            velocity [m/s], load pressure [Pa].
        z_last : ndarray, shape (5,)
            State before the last sample's update.
        z_end : ndarray, shape (5,)
            State after it.

        """
        u_re, u_im = self.b_re @ w, self.b_im @ w
        q0 = self.vinv @ z0
        parts = np.empty((self.c.shape[1], w.shape[1]))
        q_end = np.empty(len(self.lam), dtype=complex)
        extra = len(self.lam)
        for i, lam in enumerate(self.lam):
            # after sample k's update the mode is lam q + u_k; the read-outs want it before
            if self.real[i]:
                after = first_order(lam.real, u_re[i], q0[i].real)
                parts[i, 0], parts[i, 1:] = q0[i].real, after[:-1]
            else:
                after = first_order(lam, u_re[i] + 1j * u_im[i], q0[i])
                parts[i, 0], parts[extra, 0] = q0[i].real, q0[i].imag
                parts[i, 1:], parts[extra, 1:] = after[:-1].real, after[:-1].imag
                extra += 1
            q_end[i] = after[-1]
        q_last = parts[:len(self.lam), -1].astype(complex)
        q_last[~self.real] += 1j * parts[len(self.lam):, -1]
        return self.c @ parts, (self.v @ q_last).real, (self.v @ q_end).real


def window_stats(window, x: np.ndarray, squares: bool = True):
    """``window.step`` over ``x``, vectorised: each window's count, mean and squared deviations.

    The window's current contents come first; ``window`` then holds the end. Blocks of n
    outputs share a reference (their own mean): sums of deviations from it are accumulated
    over the block's 2n - 1 inputs, so a large offset cancels before squaring (the point of
    Welford's Eq. 5.26-5.28) and rounding cannot build up over the run.

    Parameters
    ----------
    window : WindowedVariance or MovingAverage
        Length n; continued from, and left holding the last n values.
    x : ndarray, shape (N,)
        The values, in any unit U.
    squares : bool
        Also compute the squared deviations.

    Returns
    -------
    count : ndarray, shape (N,)
        Values in the window after each value of ``x`` (at most n).
    mean : ndarray, shape (N,)
        Their mean [U] (Eq. 5.22; the moving average of Eq. 5.25).
    m2 : ndarray, shape (N,), or None
        Their sum of squared deviations from the mean [U^2] (s_n of Eq. 5.28), None without ``squares``.

    """
    n = window.n
    hist = np.asarray(window.history()[-(n - 1):] if n > 1 else [], dtype=float)
    full = np.concatenate([hist, x])
    h, m = len(hist), len(full)
    nb = -(-m // n)
    padded = np.zeros((nb + 1) * n - 1)
    padded[n - 1:n - 1 + m] = full
    ref = padded[n - 1:n - 1 + nb * n].reshape(nb, n).sum(axis=1) / np.minimum(n, m - n * np.arange(nb))
    dev = sliding_window_view(padded, 2 * n - 1)[::n] - ref[:, None]
    # only block 0 reaches before the first value; what follows the last feeds no output kept
    dev[0, :n - 1] = 0.0
    c1 = np.zeros((nb, 2 * n))
    np.cumsum(dev, axis=1, out=c1[:, 1:])
    s1 = (c1[:, n:] - c1[:, :n]).ravel()[h:m]
    count = np.minimum(np.arange(h + 1, m + 1), n).astype(float)
    mean_dev = s1 / count
    mean = np.repeat(ref, n)[h:m] + mean_dev                     # Eq. 5.22 / the x_bar of Eq. 5.25
    window.load(full[-n:])
    if not squares:
        return count, mean, None
    np.square(dev, out=dev)
    np.cumsum(dev, axis=1, out=c1[:, 1:])
    s2 = (c1[:, n:] - c1[:, :n]).ravel()[h:m]
    # sum (u - m)^2 = sum (u - ref)^2 - (sum (u - ref))^2 / count: the sum of Eq. 5.23, s_n of Eq. 5.28
    return count, mean, s2 - s1 * mean_dev


def _evaluate(ev, rate: np.ndarray, abs_error: np.ndarray, flow: np.ndarray, travel: np.ndarray, push: np.ndarray,
              demand_pushes: list[np.ndarray], out: dict, sl: slice) -> None:
    """``Evaluator.step`` over a block, by its own rules (``warm``, ``arm``, ``latch_inputs``, ``JamLatch.run``)."""
    count, _, m2 = window_stats(ev.variance, rate)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(count >= 2, np.maximum(m2, 0.0) / (count - 1), np.nan)   # sigma = s_n / (n - 1), Eq. 5.28
    err_count, err, _ = window_stats(ev.error, abs_error, squares=False)        # x_bar|e|, Eq. 5.25
    flow_count, flow_ms, _ = window_stats(ev.flow_sq, flow * flow, squares=False)
    flow_rms = np.sqrt(np.maximum(flow_ms, 0.0))
    seen = ev.count(len(rate))
    # the CUSUMs are fed once warm; the warm samples of a block without restarts are its tail
    warm = np.asarray(ev.warm(seen))
    g = [np.full(len(rate), cusum.g) for cusum in ev.cusums]
    for gi, cusum, x in zip(g, ev.cusums, demand_pushes):
        gi[warm] = cusum.run(x[warm])
    armed = ev.arm(seen, count, err_count, flow_count)
    # i(t) (Eq. 5.20) AND mu(t) (Eq. 5.25), latched
    detect, confirm, jam = ev.latch.run(ev.latch_inputs(var, err, flow_rms, travel, push, *g), armed)
    for name, values in (("variance_n2_per_s2", var), ("error_mean_m", err), ("flow_rms_m_per_s", flow_rms),
                         *zip((c.g for c in CUSUMS), g), ("armed", armed), ("detect", detect),
                         ("confirm", confirm), ("jam", jam)):
        out[name][sl] = values


def _block(det, cols: list[np.ndarray], out: dict, sl: slice) -> None:
    """One stretch without gaps, continuing from the detector's state."""
    est = det.estimator
    torque, position, speed, reference = cols
    z0 = est.sensorless_state(float(torque[0]), float(position[0]), float(speed[0]))
    read, z_last, z_end = _Modal(est.design).run(np.asarray(z0, dtype=float), np.vstack([torque, position, speed]))
    est.sensorless_advance(z_last.tolist(), z_end.tolist())
    d, velocity, pressure = read[0], read[1], read[2]
    rate = est.rate.run(d)
    abs_error = np.abs(reference - position, out=out["abs_error_m"][sl])    # |e|, Eq. 5.24
    flow = est.flow.run(speed, position, pressure)
    travel, push, *demand_pushes = est.stall_run(reference, position, d)
    for name, values in (("disturbance_n", d), ("rate_n_per_s", rate),
                         ("velocity_m_per_s", velocity), ("load_pressure_pa", pressure),
                         ("flow_mismatch_m_per_s", flow), ("stall_travel_m", travel), ("stall_push_n", push),
                         *zip((c.push for c in CUSUMS), demand_pushes)):
        out[name][sl] = values
    _evaluate(det.evaluator, rate, abs_error, flow, travel, push, demand_pushes, out, sl)


def run_fast(det, cols: list[np.ndarray], stamps_ns, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    """``Detector.run(..., fast=True)``: gaps in ``stamps_ns`` restart observer and windows as there.

    Parameters
    ----------
    det : Detector
        Continued from, and left where ``step()`` would leave it.
    cols : list of 4 ndarray, each shape (N,)
        Torque [N*m], position [m], speed [rad/s], reference [m].
    stamps_ns : array_like of int, shape (N,), or None
        Sample stamps [ns].
    fields : tuple of str
        The outputs to fill (``pipeline.BATCH_FIELDS``).

    Returns
    -------
    dict
        As ``Detector.run``.

    """
    n = len(cols[0])
    out = {name: np.empty(n, dtype=bool if name in ("armed", "detect", "confirm", "jam") else float)
           for name in fields}
    restart = np.zeros(n, dtype=bool) if stamps_ns is None else det.gaps.restarts(stamps_ns)
    starts = sorted({0, *np.flatnonzero(restart).tolist()}) if restart.any() else [0]
    for a, b in zip(starts, starts[1:] + [n]):
        if a < n and restart[a]:
            det.restart()
        for lo in range(a, b, CHUNK):
            sl = slice(lo, min(lo + CHUNK, b))
            _block(det, [c[sl] for c in cols], out, sl)
    out["pressure_feedback"] = np.zeros(n, dtype=bool)   # the fast path is the sensorless observer
    out["jam_index"] = jam_index(out["jam"])
    return out
