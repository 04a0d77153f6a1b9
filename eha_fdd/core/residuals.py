"""Residual signals of Section 5.1.4, one sample at a time.

Each class has ``step(x)`` for one sample and keeps O(window) state; the module's
``run(stat, values)`` applies the same ``step`` over an array, so streaming and batch agree
bit for bit. The filters' own ``run`` methods are the fast path's (``core.batch``):
vectorised, equal to ``step`` within rounding, leaving the same state, and starting from
the very same first-sample start-up (``_start``) as ``step``.
"""
from __future__ import annotations

import math

import numpy as np

from .recursion import first_order


class RateFilter:
    """Disturbance rate: first-order low-pass (cut-off ``cutoff_hz``) then backward difference.

    The thesis differentiates the raw estimate (its Fig. 5.25 is 'quite noisy');
    the low-pass is exact for a piecewise-constant input: y_k = a y_{k-1} + (1-a) u_k,
    a = exp(-2 pi f_c T). The rate is (y_k - y_{k-1}) / T, in N/s.

    Parameters
    ----------
    cutoff_hz : float
        Low-pass cut-off [Hz].
    sample_time_s : float
        T [s].

    """

    def __init__(self, cutoff_hz: float, sample_time_s: float):
        self.alpha = math.exp(-2.0 * math.pi * cutoff_hz * sample_time_s)
        self.inv_t = 1.0 / sample_time_s
        self._y: float | None = None

    def reset(self) -> None:
        self._y = None

    def _start(self, u: float) -> float:
        """First sample after a reset: start settled, rate 0."""
        self._y = u
        return 0.0

    def step(self, u: float) -> float:
        """One sample.

        Parameters
        ----------
        u : float
            Disturbance estimate [N].

        Returns
        -------
        float
            Its rate [N/s] (0 at the first sample).

        """
        if self._y is None:
            return self._start(u)
        y = self.alpha * self._y + (1.0 - self.alpha) * u    # y_k = a y_{k-1} + (1-a) u_k
        rate = (y - self._y) * self.inv_t                       # (y_k - y_{k-1}) / T
        self._y = y
        return rate

    def run(self, u: np.ndarray) -> np.ndarray:
        """``step`` over consecutive samples, vectorised (equal within rounding), leaving the same state.

        Parameters
        ----------
        u : ndarray, shape (N,)
            Disturbance estimates [N].

        Returns
        -------
        ndarray, shape (N,)
            Rates [N/s].

        """
        rate = np.empty_like(u)
        if not len(u):
            return rate
        start = 0
        if self._y is None:
            rate[0], start = self._start(float(u[0])), 1
        y = _low_pass(self.alpha, u[start:], self._y)
        rate[start:] = np.diff(y, prepend=self._y) * self.inv_t
        if len(y):
            self._y = float(y[-1])
        return rate


class FlowMismatch:
    """Kinematic consistency of a pump-driven actuator: the rod velocity the pump delivers
    minus the measured one. The pump feeds the high-pressure chamber while the shuttle valve
    puts the other on the accumulator (Section 3.2), so the delivered velocity is
    D_p w / A_p with the piston side loaded (load pressure >= 0) and D_p w / (a A_p) with the
    rod side loaded. Compressibility is taken out with the estimated pressure difference
    p (the observer's load-pressure state, which follows the pump torque): with the loaded
    chamber at p_acc + |p|, Eq. 3.59 and 3.60 both give A_eff v = D_p w - C dp/dt - leakage.

    Free, the two agree up to leakage and compressibility; jammed, the pump turns against the
    lock and the rod does not move. Both velocities pass the same first-order low-pass
    (``cutoff_hz``), so position quantization is not differentiated raw; a slow first-order
    high-pass (``leak_time_constant_s``) then removes the leakage flow, which grows with load
    (at 14 kN a few rad/s) and varies only as slowly as the load does. Returns m/s.

    Parameters
    ----------
    displacement_m3_per_rad : float
        Pump displacement D_p [m^3/rad].
    piston_area_m2 : float
        A_p [m^2].
    area_ratio : float
        Rod-side area over A_p.
    capacitance_m3_per_pa : float
        Hydraulic capacitance C [m^3/Pa].
    cutoff_hz : float
        Low-pass cut-off [Hz].
    leak_time_constant_s : float
        High-pass time constant [s].
    sample_time_s : float
        T [s].

    """

    def __init__(self, displacement_m3_per_rad: float, piston_area_m2: float, area_ratio: float,
                 capacitance_m3_per_pa: float, cutoff_hz: float, leak_time_constant_s: float,
                 sample_time_s: float):
        self.dp = displacement_m3_per_rad
        self.c = capacitance_m3_per_pa
        self.area_a = piston_area_m2
        self.area_b = piston_area_m2 * area_ratio
        self.alpha = math.exp(-2.0 * math.pi * cutoff_hz * sample_time_s)
        self.beta = math.exp(-sample_time_s / leak_time_constant_s)
        self.inv_t = 1.0 / sample_time_s
        self.reset()

    def reset(self) -> None:
        self._y: float | None = None
        self._p = 0.0
        self._u = 0.0
        self._slow = 0.0

    def _start(self, speed_rad_per_s: float, position_m: float, pressure_pa: float, area: float) -> float:
        """First sample after a reset: start assuming the pump just feeds leakage, mismatch 0."""
        self._y, self._p = position_m, pressure_pa
        self._u = self._slow = self.dp * speed_rad_per_s / area
        return 0.0

    def step(self, speed_rad_per_s: float, position_m: float, pressure_pa: float) -> float:
        """One sample.

        Parameters
        ----------
        speed_rad_per_s : float
            Measured motor speed [rad/s].
        position_m : float
            Measured rod position [m].
        pressure_pa : float
            Load pressure p_a - p_b, estimated or measured [Pa].

        Returns
        -------
        float
            Delivered minus measured rod velocity, filtered [m/s] (0 at the first sample).

        """
        area = self.area_a if pressure_pa >= 0.0 else self.area_b
        if self._y is None:
            return self._start(speed_rad_per_s, position_m, pressure_pa, area)
        pump = self.dp * speed_rad_per_s - self.c * (pressure_pa - self._p) * self.inv_t
        raw = pump / area - (position_m - self._y) * self.inv_t
        self._y, self._p = position_m, pressure_pa
        self._u = self.alpha * self._u + (1.0 - self.alpha) * raw
        self._slow = self.beta * self._slow + (1.0 - self.beta) * self._u
        return self._u - self._slow

    def run(self, speed: np.ndarray, position: np.ndarray, pressure: np.ndarray) -> np.ndarray:
        """``step`` over consecutive samples, vectorised (equal within rounding), leaving the same state.

        Parameters
        ----------
        speed, position, pressure : ndarray, shape (N,)
            [rad/s, m, Pa], as ``step``.

        Returns
        -------
        ndarray, shape (N,)
            [m/s].

        """
        area = np.where(pressure >= 0.0, self.area_a, self.area_b)
        out = np.empty_like(speed)
        if not len(speed):
            return out
        start = 0
        if self._y is None:
            out[0], start = self._start(float(speed[0]), float(position[0]), float(pressure[0]), float(area[0])), 1
        p, y = pressure[start:], position[start:]
        pump = self.dp * speed[start:] - self.c * np.diff(p, prepend=self._p) * self.inv_t
        raw = pump / area[start:] - np.diff(y, prepend=self._y) * self.inv_t
        u = _low_pass(self.alpha, raw, self._u)
        slow = _low_pass(self.beta, u, self._slow)
        out[start:] = u - slow
        if len(u):
            self._y, self._p, self._u, self._slow = float(y[-1]), float(p[-1]), float(u[-1]), float(slow[-1])
        return out


class StallMonitor:
    """Kinematic and force evidence of a jam: the rod stays put while the reference moves away
    and the drive pushes harder towards it.

    An *anchor* (rod position, lagged reference) is taken whenever the rod has moved by more
    than ``band_m`` plus ``follow_ratio`` times the reference's travel since the last anchor:
    a free rod, following its reference, keeps re-anchoring. The reference is delayed by
    ``lag_samples`` so that a loop's response lag is not mistaken for a stall. Returned per
    sample:

    - travel [m]: how far the lagged reference has moved away from the rod since the rod last
      moved, counted from their closest approach since then (0 on re-anchoring; a reference
      closing in on a rod that got there first, as after an overshoot, is no evidence until it
      goes on past it) -- stiction holds a rod only while the demand creeps by tens of um;
    - push [N]: change of the disturbance estimate over the last ``force_samples``, signed so
      that it is positive when the drive pushes towards the reference (positive force opposes
      positive motion) -- a lock turns the controller's effort into force within ~0.1 s, a
      load's own variation is not aligned with the tracking error;
    - demand push [N]: a force change signed by the direction the lagged reference moved
      over the same samples (0 where it moved less than ``demand_m``). Any lock, rigid,
      compliant or holding by friction, turns a change of the demand into a force change of the
      same sign, in both directions of travel and whether or not the rod gives a little; a
      free rod turns it into motion. Needs no anchor, so a lock that gives is not re-anchored
      away;
    - demand pushes [N]: the same force change and sign over each span of ``demand_samples``
      (method cusum: a rigid lock builds kN within tens of ms; a compliant lock, or a friction
      lock slipping past breakaway, builds force several times slower).

    Every demand push first takes off ``stiffness_n_per_m`` times the rod's own move along it over its
    span: the force a spring of that stiffness gives for the motion (a spring-like load, e.g. an
    aerodynamic hinge moment, pushes back by k times the excursion on a free rod; a lock is
    stiffer). It then counts only a force beyond what the rod's motion explains. A move against the
    demand is not added back: a rod lagging its demand at a reversal would otherwise make a push.
    The stall push keeps the whole force change: ``stall`` already asks the rod to stay put.

    Parameters
    ----------
    lag_samples : int
        Delay of the reference [samples].
    band_m : float
        Rod motion that always re-anchors [m].
    follow_ratio : float
        Fraction of the reference's travel the rod must follow to re-anchor.
    force_samples : int
        Span of the push's force difference [samples].
    demand_m : float
        Least move of the lagged reference over a push's span that signs its demand push [m].
    demand_samples : tuple of int
        Span of each demand push's force difference [samples] (``pipeline.CUSUMS``' order).
    stiffness_n_per_m : float
        Stiffness whose force for the rod's move is taken off each demand push [N/m] (0: none).

    """

    def __init__(self, lag_samples: int, band_m: float, follow_ratio: float, force_samples: int,
                 demand_m: float, demand_samples: tuple[int, ...], stiffness_n_per_m: float = 0.0):
        self.band = band_m
        self.ratio = follow_ratio
        self.demand = demand_m
        self.stiffness = stiffness_n_per_m
        self._lag = lag_samples
        self._force = force_samples
        self._spans = tuple(demand_samples)
        # the lagged reference now and up to the longest span before: lag + span + 1 references
        span = max(force_samples, *self._spans)
        self._refs = [0.0] * (lag_samples + span + 1)
        self._forces = [0.0] * (span + 1)
        self._positions = [0.0] * (span + 1)
        self.reset()

    def reset(self) -> None:
        self._k = -1
        self._anchor: list[float] | None = None   # rod, lagged reference, their closest gap since

    def _start(self, reference_m: float, position_m: float, disturbance_n: float) -> None:
        """First sample after a reset: as if at rest for the whole lag and force window."""
        self._refs[:] = [reference_m] * len(self._refs)
        self._forces[:] = [disturbance_n] * len(self._forces)
        self._positions[:] = [position_m] * len(self._positions)

    def step(self, reference_m: float, position_m: float, disturbance_n: float) -> tuple[float, ...]:
        """One sample.

        Parameters
        ----------
        reference_m, position_m : float
            Position reference and measured rod position [m].
        disturbance_n : float
            Disturbance estimate [N].

        Returns
        -------
        travel : float
            [m]
        push : float
            [N]
        *demand_pushes : float
            One per span of ``demand_samples`` [N].

        """
        self._k += 1
        refs, forces, positions, k_n_per_m = self._refs, self._forces, self._positions, self.stiffness
        if self._k == 0:
            self._start(reference_m, position_m, disturbance_n)
        n, m = len(refs), len(forces)
        i, j = self._k % n, self._k % m
        refs[i], forces[j], positions[j] = reference_m, disturbance_n, position_m
        lagged = refs[(i - self._lag) % n]
        change = disturbance_n - forces[(j - self._force) % m]
        push = -change if lagged < position_m else change
        out, back, demand = [self.travel(position_m, lagged), push], i - self._lag, self.demand
        for w in self._spans:   # the lagged reference's move over each span signs the force change over it
            moved = lagged - refs[(back - w) % n]
            if abs(moved) <= demand:
                out.append(0.0)
                continue
            before = (j - w) % m
            change = disturbance_n - forces[before]
            if moved < 0.0:
                change = -change
            if k_n_per_m:   # the rod's move along the demand
                rod = position_m - positions[before]
                if moved < 0.0:
                    rod = -rod
                if rod > 0.0:
                    change -= k_n_per_m * rod
            out.append(change)
        return tuple(out)

    def travel(self, position_m: float, lagged_reference_m: float) -> float:
        """The anchor decision for one sample (re-anchor, or keep and update the closest gap).

        ``run`` calls it too, sample by sample: it is sequential.

        Parameters
        ----------
        position_m, lagged_reference_m : float
            Rod position and the lagged reference [m].

        Returns
        -------
        float
            The travel it leaves [m].

        """
        anchor = self._anchor
        if anchor is None or abs(position_m - anchor[0]) > self.band + self.ratio * abs(lagged_reference_m - anchor[1]):
            self._anchor = [position_m, lagged_reference_m, abs(lagged_reference_m - position_m)]
            return 0.0
        gap = abs(lagged_reference_m - anchor[0])
        if gap < anchor[2]:
            anchor[2] = gap
        return gap - anchor[2]

    def run(self, reference: np.ndarray, position: np.ndarray, disturbance: np.ndarray):
        """``step`` over consecutive samples, bit for bit, leaving the same state.

        The pushes are lagged differences, on arrays; the anchor is a sequential decision, made
        by ``_travels``.

        Parameters
        ----------
        reference, position : ndarray, shape (N,)
            [m].
        disturbance : ndarray, shape (N,)
            [N].

        Returns
        -------
        travel, push, *demand_pushes : ndarray, shape (N,)
            [m, N, then N per span of ``demand_samples``]

        """
        n = len(reference)
        if n and self._k < 0:
            self._start(float(reference[0]), float(position[0]), float(disturbance[0]))
        span, window = len(self._refs) - 1, len(self._forces) - 1
        refs = np.concatenate([_ring_history(self._refs, self._k, span), reference])
        forces = np.concatenate([_ring_history(self._forces, self._k, window), disturbance])
        positions = np.concatenate([_ring_history(self._positions, self._k, window), position])
        lagged = refs[span - self._lag:span - self._lag + n]
        # over span w: the lagged reference's move, refs[window - w:][:n], and the force change beyond the spring's
        before = {w: slice(window - w, window - w + n) for w in (self._force, *self._spans)}

        def rod(w):   # the rod's move over span w
            return position - positions[before[w]]

        change = disturbance - forces[before[self._force]]
        push = np.where(lagged < position, -change, change)
        demand_pushes = [self._demand_pushes(lagged - refs[before[w]], disturbance - forces[before[w]], rod(w))
                         for w in self._spans]
        travel = self._travels(position, lagged)
        if n:
            self._k += n
            _ring_store(self._refs, self._k, refs)
            _ring_store(self._forces, self._k, forces)
            _ring_store(self._positions, self._k, positions)
        return travel, push, *demand_pushes

    HELD = 8   # samples an anchor holds, decided one by one, before the next are decided on arrays

    def _travels(self, position: np.ndarray, lagged: np.ndarray) -> np.ndarray:
        """``travel`` over consecutive samples, bit for bit, leaving the same anchor. Sample by sample
        while anchors change; once one has held ``HELD`` samples, on arrays: the first sample that
        breaks it is searched in windows doubling from 64 samples, and the closest gap up to there is
        a running minimum (a rod at rest or held keeps one anchor for seconds). Non-finite input:
        sample by sample throughout (the comparisons' NaN rules are ``travel``'s).
        """
        n = len(position)
        out = np.empty(n)
        pos, lag = position.tolist(), lagged.tolist()
        finite = bool(np.isfinite(position).all() and np.isfinite(lagged).all())
        k, held, window = 0, 0, 64
        while k < n:
            anchor = self._anchor
            if held >= self.HELD and finite and math.isfinite(anchor[2]):
                stop = min(n, k + window)
                broken = (np.abs(position[k:stop] - anchor[0])
                          > self.band + self.ratio * np.abs(lagged[k:stop] - anchor[1]))
                j = k + int(broken.argmax()) if broken.any() else stop
                gap = np.abs(lagged[k:j] - anchor[0])
                closest = np.minimum.accumulate(np.concatenate([[anchor[2]], gap]))
                out[k:j] = gap - closest[1:]
                anchor[2] = float(closest[-1])
                k, window = j, 2 * window
                if j < stop:   # the sample that breaks it re-anchors, below
                    held, window = 0, 64
                continue
            out[k] = self.travel(pos[k], lag[k])
            held = held + 1 if self._anchor is anchor else 0
            k += 1
        return out

    def _demand_pushes(self, moved: np.ndarray, change: np.ndarray, rod: np.ndarray) -> np.ndarray:
        """The force ``change`` [N] signed by the lagged reference's ``moved`` [m] (0 below ``demand``), less the
        stiffness's force for the ``rod``'s move [m] along it, as ``step`` signs it.
        """
        sign = np.where(moved > 0.0, 1.0, -1.0)
        push = sign * change
        if self.stiffness:
            along = sign * rod
            push = np.where(along > 0.0, push - self.stiffness * along, push)
        return np.where(np.abs(moved) <= self.demand, 0.0, push)


class LoadSpring:
    """The force change a spring-like load gives for the rod's move since the first sample: k (y_f - y_0), with
    y_f the position through a first-order lag of ``lag_s`` (a load simulator's force loop follows the rod
    with a lag; 0: none).

    ``Estimator`` takes it off the disturbance before the stall monitor and the push scale, so that a load
    whose force rises with the rod's excursion (an aerodynamic hinge moment, a programmed spring rate) is no
    evidence of a lock; a lock is stiffer and holds the rod, so its own force is kept. Before the first
    sample: at rest there.

    Parameters
    ----------
    stiffness_n_per_m : float
        k [N/m].
    lag_s, sample_time_s : float
        The lag's time constant and T [s].

    """

    def __init__(self, stiffness_n_per_m: float, lag_s: float, sample_time_s: float):
        self.k = stiffness_n_per_m
        self.alpha = math.exp(-sample_time_s / lag_s) if lag_s > 0.0 else 0.0
        self.reset()

    def reset(self) -> None:
        self._y: float | None = None

    def step(self, position_m: float) -> float:
        """One sample: the force [N] for ``position_m`` [m]."""
        if self._y is None:
            self._y = self._y0 = position_m
        self._y = self.alpha * self._y + (1.0 - self.alpha) * position_m
        return self.k * (self._y - self._y0)

    def run(self, position: np.ndarray) -> np.ndarray:
        """``step`` over consecutive samples, vectorised (equal within rounding; bit for bit without a lag),
        leaving the same state.
        """
        if not len(position):
            return np.empty(0)
        if self._y is None:
            self._y = self._y0 = float(position[0])
        y = _low_pass(self.alpha, position, self._y) if self.alpha else np.asarray(position, dtype=float)
        self._y = float(y[-1])
        return self.k * (y - self._y0)


class PushScale:
    """The scale of a span's force changes in the recent past: the RMS of d_j - d_{j-w} over the
    ``window_samples`` samples j before the last ``span_samples`` (delayed by the span, so a
    lock's own build-up over the span does not inflate it), at least ``floor_n``.

    Method cusum divides a demand push over the same span by it: a free rod's pushes are a few
    times its own recent force variation, however large the load's variation (a 2 kN load sine,
    model errors at reversals) or small (no load sine: ~10x smaller pushes); a lock's build-up is
    many times it. The floor keeps a quiet stretch's quantization-sized variation from making any
    small change look large. Before the first sample: at rest (changes 0), as ``StallMonitor``.

    Parameters
    ----------
    span_samples : int
        w, the span of the force change [samples], >= 1.
    window_samples : int
        The RMS window [samples], >= 1.
    floor_n : float
        Least scale [N], > 0.

    """

    def __init__(self, span_samples: int, window_samples: int, floor_n: float):
        self.w = span_samples
        self.n = window_samples
        self.floor = floor_n
        # the disturbance now and w before; the latest n + w squared changes, of which the oldest n
        # are the window (the last w are the delay), and their running sum
        self._forces = [0.0] * (span_samples + 1)
        self._squares = [0.0] * (window_samples + span_samples)
        self.reset()

    def reset(self) -> None:
        self._k = -1

    def _start(self, disturbance_n: float) -> None:
        self._forces[:] = [disturbance_n] * len(self._forces)
        self._squares[:] = [0.0] * len(self._squares)
        self._sum = 0.0

    def step(self, disturbance_n: float) -> float:
        """One sample.

        Parameters
        ----------
        disturbance_n : float
            Disturbance estimate [N].

        Returns
        -------
        float
            The scale [N].

        """
        self._k += 1
        k = self._k
        if k == 0:
            self._start(disturbance_n)
        forces, squares = self._forces, self._squares
        m, r = len(forces), len(squares)
        j, i = k % m, k % r
        forces[j] = disturbance_n
        change = disturbance_n - forces[(j - self.w) % m]
        # the square of w samples ago enters the window, the one of n + w ago (overwritten now) leaves it
        self._sum += squares[(i - self.w) % r] - squares[i]
        squares[i] = change * change
        if i == 0:   # re-summed exactly once per wrap: the add-then-subtract rounding cannot accumulate
            self._sum = math.fsum(squares[1:self.n + 1])
        return max(self.floor, math.sqrt(max(self._sum, 0.0) / self.n))

    def run(self, disturbance: np.ndarray) -> np.ndarray:
        """``step`` over consecutive samples, vectorised (equal within rounding), leaving the same state.

        Parameters
        ----------
        disturbance : ndarray, shape (N,)
            [N].

        Returns
        -------
        ndarray, shape (N,)
            [N].

        """
        count, w, n = len(disturbance), self.w, self.n
        if not count:
            return np.empty(0)
        if self._k < 0:
            self._start(float(disturbance[0]))
        forces = np.concatenate([_ring_history(self._forces, self._k, w), disturbance])
        change = disturbance - forces[:count]
        squares = np.concatenate([_ring_history(self._squares, self._k, n + w), change * change])
        # the window at new sample t: squares[t + 1:t + n + 1], the n ending w before it
        sums = np.cumsum(np.concatenate([[0.0], squares[1:n + count]]))
        rms = np.sqrt(np.maximum((sums[n:] - sums[:count]) / n, 0.0))
        self._k += count
        _ring_store(self._forces, self._k, forces)
        _ring_store(self._squares, self._k, squares)
        self._sum = math.fsum(squares[count:count + n].tolist())
        return np.maximum(self.floor, rms)


class Cusum:
    """Page's CUSUM of a per-sample evidence x against a drift nu (Basseville & Nikiforov, Sec. 2.2):
    g_k = max(0, g_{k-1} + (x_k - nu) T), in x's unit times seconds.

    With nu halfway between the evidence's free mean (0) and the smallest change worth a quick
    alarm, g stays near 0 on a free rod and grows at (x - nu) per second once a lock holds.

    Parameters
    ----------
    drift : float
        nu, in x's unit.
    sample_time_s : float
        T [s].

    """

    def __init__(self, drift: float, sample_time_s: float):
        self.drift = drift
        self.t = sample_time_s
        self.reset()

    def reset(self) -> None:
        self.g = 0.0

    def step(self, x: float) -> float:
        """One sample.

        Parameters
        ----------
        x : float
            The evidence (the demand push [N]).

        Returns
        -------
        float
            g after it [x's unit * s].

        """
        self.g = max(0.0, self.g + (x - self.drift) * self.t)
        return self.g

    def run(self, x: np.ndarray) -> np.ndarray:
        """``step`` over consecutive samples, vectorised (equal within rounding), leaving the same state.

        Lindley's recursion solved in closed form: with S_k = g_0 + sum_{i<=k} (x_i - nu) T,
        g_k = S_k - min(0, min_{j<=k} S_j).

        Parameters
        ----------
        x : ndarray, shape (N,)
            The evidence per sample, as ``step`` takes it [N].

        Returns
        -------
        ndarray, shape (N,)

        """
        if not len(x):
            return np.empty(0)
        s = self.g + np.cumsum((x - self.drift) * self.t)
        g = np.maximum(s - np.minimum(np.minimum.accumulate(s), 0.0), 0.0)
        self.g = float(g[-1])
        return g


def _low_pass(alpha: float, x: np.ndarray, previous: float) -> np.ndarray:
    """y_k = alpha y_{k-1} + (1 - alpha) x_k from y_{-1} = previous."""
    return first_order(alpha, (1.0 - alpha) * x, previous)


def _ring_history(ring: list[float], k: int, count: int) -> np.ndarray:
    """The last ``count`` values a ring buffer received up to sample ``k``, oldest first."""
    return np.array([ring[(k - count + 1 + t) % len(ring)] for t in range(count)], dtype=float)


def _ring_store(ring: list[float], k: int, values: np.ndarray) -> None:
    """Leave ``ring`` as per-sample stores of ``values`` ending at sample ``k`` would have."""
    n = len(ring)   # values holds at least n: the ring's own history plus the new samples
    for t, v in enumerate(values[-n:].tolist()):
        ring[(k - n + 1 + t) % n] = v


class _RingWindow:
    """The last ``n`` values in a ring buffer; subclasses keep their running statistics.

    Parameters
    ----------
    n : int
        Window length [samples].

    """

    min_n = 1

    def __init__(self, n: int):
        if n < self.min_n:
            raise ValueError(f"{type(self).__name__} window needs n >= {self.min_n}")
        self.n = n
        self._buf = [0.0] * n
        self.reset()

    def reset(self) -> None:
        self._count = 0
        self._pos = 0

    @property
    def count(self) -> int:
        """Values in the window: n once full."""
        return self._count

    @property
    def full(self) -> bool:
        """Whether the window holds n values."""
        return self._count >= self.n

    def history(self) -> list[float]:
        """The values in the window, oldest first (the fast path continues from them).

        Returns
        -------
        list of float, length ``count``

        """
        if self._count < self.n:
            return self._buf[:self._count]
        return self._buf[self._pos:] + self._buf[:self._pos]

    def load(self, values) -> None:
        """Restart holding the last ``n`` of ``values``, as if they had been stepped.

        Parameters
        ----------
        values : sequence of float
            Oldest first.

        """
        self.reset()
        for u in [float(v) for v in values[-self.n:]]:
            self.step(u)


class WindowedVariance(_RingWindow):
    """Sample variance (ddof = 1) of the last ``n`` values by Welford's recursion.

    Filling: Eq. 5.26-5.28 with Eq. 5.27 corrected to a product,
    s_k = s_{k-1} + (u_k - m_{k-1})(u_k - m_k). Sliding: the same update with the
    oldest value removed, s += (u_new - u_old)(u_new - m_new + u_old - m_old).
    Each time the ring buffer wraps, m and s are recomputed from the buffer by the
    filling recursion, so rounding cannot drift over hours of samples.

    Parameters
    ----------
    n : int
        Window length [samples], >= 2: the n of Eq. 5.21.

    """

    min_n = 2

    def reset(self) -> None:
        super().reset()
        self._mean = 0.0
        self._s = 0.0

    def step(self, u: float) -> float:
        """Add one value.

        Parameters
        ----------
        u : float
            The value (the disturbance rate [N/s] for the detection of Eq. 5.20).

        Returns
        -------
        float
            Sample variance of the window so far, in u's unit squared; nan below 2 values.

        """
        buf, n, pos = self._buf, self.n, self._pos
        if self._count < n:
            self._count += 1
            m_old = self._mean
            self._mean = m_old + (u - m_old) / self._count          # Eq. 5.26
            self._s += (u - m_old) * (u - self._mean)                # Eq. 5.27 (corrected)
        else:
            old = buf[pos]
            m_old = self._mean
            self._mean = m_old + (u - old) / n                       # Eq. 5.26 with u_old leaving
            self._s += (u - old) * (u - self._mean + old - m_old)    # Eq. 5.27 with u_old leaving
        buf[pos] = u
        pos += 1
        if pos == n:
            pos = 0
            if self._count == n:
                self._reanchor()
        self._pos = pos
        if self._count < 2:
            return math.nan
        return max(self._s, 0.0) / (self._count - 1)                 # Eq. 5.28

    def _reanchor(self) -> None:
        # buffer order is irrelevant for the variance; pos == 0 here so it is also time order
        m, s = self._buf[0], 0.0
        for k in range(1, self.n):
            u = self._buf[k]
            m_old = m
            m = m_old + (u - m_old) / (k + 1)
            s += (u - m_old) * (u - m)
        self._mean, self._s = m, s


class MovingAverage(_RingWindow):
    """Mean of the last ``n`` values: x_bar|e| of Eq. 5.25, e of Eq. 5.24.

    Running sum over a ring buffer, re-summed exactly at every wrap so that the
    add-then-subtract rounding cannot accumulate.

    Parameters
    ----------
    n : int
        Window length [samples], >= 1.

    """

    def reset(self) -> None:
        super().reset()
        self._sum = 0.0

    def step(self, u: float) -> float:
        """Add one value.

        Parameters
        ----------
        u : float
            The value (|e| [m] for the confirmation of Eq. 5.25).

        Returns
        -------
        float
            Mean of the window so far, in u's unit.

        """
        pos = self._pos
        if self._count < self.n:
            self._count += 1
        else:
            self._sum -= self._buf[pos]
        self._buf[pos] = u
        self._sum += u
        pos += 1
        if pos == self.n:
            pos = 0
            if self._count == self.n:
                self._sum = math.fsum(self._buf)
        self._pos = pos
        return self._sum / self._count                               # x_bar, Eq. 5.25


def run(stat, values) -> np.ndarray:
    """Apply ``stat.step`` to every value: the bit-for-bit batch form of any one-input class above.

    Parameters
    ----------
    stat : RateFilter, WindowedVariance or MovingAverage
        Stepped in place.
    values : array_like, shape (N,)
        Its inputs, in order.

    Returns
    -------
    ndarray, shape (N,)

    """
    return np.array([stat.step(float(v)) for v in values])
