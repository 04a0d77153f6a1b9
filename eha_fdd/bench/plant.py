"""Nonlinear rig: EHA (two chambers, shuttle valve, accumulator) coupled through a spring to
the valve-controlled load simulator (Section 3.1), with a mechanical lock (rigid, a stiff spring to the
frame for a compliant jam, or that spring on a friction contact that slips past a breakaway force).

Sign convention (interface contract): positions along EHA extension; the force on
the EHA rod, k_s (y - x_p), is positive when it opposes extension. The load
simulator's own extension is x_mid - x_p; its hydraulic force pushes towards the EHA.

State vector (SI), in this order:
  y, v          EHA position, velocity
  pa, pb        EHA piston-side / rod-side chamber pressure
  w             motor speed
  xp, vp        load-simulator piston position, velocity (EHA axis; mid stroke at
                load_sim_mid_position_m)
  pA, pB        load-simulator chamber pressures
  xv            load-simulator spool (V)
"""
from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np

from .params import BenchParams

N_STATES = 10


def _pick(condition, a, b):
    return a if condition else b


def _one(values: list) -> float:
    (value,) = values
    return float(value)


def _column(values: list):
    """Per-run values as one: a float where every run has the same (numpy broadcasts it, and
    scalar arithmetic is cheaper), else an array over runs.
    """
    return float(values[0]) if all(v == values[0] for v in values) else np.array(values, dtype=float)


# The arithmetic the rig, its controllers and BenchRun are written over, once: FLOATS for one run
# (Python floats: the live bench ticks one sample in ~0.2 ms, numpy on length-1 arrays would cost
# several times that), ARRAYS for runs in lockstep (each state and parameter an array over runs;
# branches as masks). column: per-run parameter values -> one value; each: a state's initial
# value, one per run; samples: (runs, ..., block) -> what indexing by sample gives.
FLOATS = SimpleNamespace(
    tanh=math.tanh, sqrt=math.sqrt, minimum=min, maximum=max, abs=abs, copysign=math.copysign, where=_pick,
    any=bool, logical_not=operator.not_, round=round, column=_one, each=lambda value, n: float(value),
    samples=lambda a: a[0].T.tolist())
ARRAYS = SimpleNamespace(
    tanh=np.tanh, sqrt=np.sqrt, minimum=np.minimum, maximum=np.maximum, abs=np.abs, copysign=np.copysign,
    where=np.where, any=np.any, logical_not=np.logical_not, round=np.rint, column=_column,
    each=lambda value, n: np.full(n, value, dtype=float),
    samples=lambda a: np.ascontiguousarray(np.moveaxis(a, (0, -1), (-1, 0))))


def over_runs(params: BenchParams | Sequence[BenchParams]) -> tuple[SimpleNamespace, list[BenchParams]]:
    """(ops, every run's parameters): one BenchParams runs on FLOATS, a sequence of them on ARRAYS."""
    return (FLOATS, [params]) if isinstance(params, BenchParams) else (ARRAYS, list(params))


def shared_substeps(params: Sequence[BenchParams]) -> int:
    """The RK4 sub-steps per sample of every run of ``params``; runs in lockstep share one."""
    substeps = [q.integration.substeps for q in params]
    if len(set(substeps)) > 1:
        raise ValueError(f"integration.substeps: differs between the runs ({min(substeps)}..{max(substeps)}); "
                         "runs in lockstep share one")
    return substeps[0]


def _constants(p: BenchParams) -> tuple[tuple, ...]:
    """One run's rig constants, grouped as the code unpacks them."""
    e, ls, rig = p.plant, p.load_sim, p.rig
    beta = e.bulk_modulus_pa
    v_mid = e.capacitance_m3_per_pa * beta  # Table 3.3: C = V/beta where both volumes are equal
    if rig.lock_breakaway_n > 0.0 and rig.lock_stiffness_n_per_m == 0.0:
        raise ValueError("a friction lock (lock_breakaway_n > 0) needs its contact stiffness "
                         "lock_stiffness_n_per_m > 0")
    kinetic = rig.lock_slip_ratio * rig.lock_breakaway_n
    return ((e.mass_kg, e.viscous_friction_n_s_per_m, e.piston_area_m2, e.area_ratio, beta, v_mid,
             e.equal_volume_position_m, e.pump_displacement_m3_per_rad, e.leakage_m3_per_s_pa,
             e.motor_inertia_kg_m2, e.motor_friction_n_m_s_per_rad, e.coulomb_friction_n,
             e.coulomb_velocity_m_per_s, e.accumulator_pressure_pa, e.shuttle_switch_pa,
             e.shuttle_conductance_m3_per_s_pa, e.relief_pressure_pa, e.relief_conductance_m3_per_s_pa),
            (ls.mass_kg, ls.viscous_friction_n_s_per_m, ls.piston_area_m2, ls.rod_area_m2,
             ls.valve_flow_gain_m3_per_s_sqrt_pa, ls.valve_time_constant_s, ls.volume_a0_m3,
             ls.volume_b0_m3, ls.supply_pressure_pa, rig.return_pressure_pa, ls.bulk_modulus_pa,
             rig.spring_n_per_m, rig.load_sim_mid_position_m),
            (rig.lock_stiffness_n_per_m, rig.lock_damping_n_s_per_m),
            # the slipping anchor's offset from the rod, kinetic / k: computed here, not per sub-step,
            # so that no rigid lock's k = 0 is ever divided by
            (rig.lock_breakaway_n, kinetic / rig.lock_stiffness_n_per_m if kinetic > 0.0 else 0.0),
            (e.torque_limit_n_m,))


class Rig:
    """Continuous dynamics plus a fixed-step RK4 over one 1 ms sample (inputs held).

    ``p`` one BenchParams: states are floats. A sequence of them: every state, input and
    constant is an array over those runs (``ARRAYS``), stepped in lockstep by the same code.
    """

    def __init__(self, p: BenchParams | Sequence[BenchParams], sample_time_s: float = 0.001):
        o, ps = over_runs(p)
        self.p, self.o, self.runs = p, o, len(ps)
        self.substeps = shared_substeps(ps)
        self.h = sample_time_s / self.substeps
        self._eha, self._ls, self._lock, self._slip, (self.torque_limit,) = (
            tuple(o.column(list(values)) for values in zip(*group)) for group in zip(*map(_constants, ps)))
        self._fns = (o.tanh, o.sqrt, o.minimum, o.maximum, o.where)
        self._rigid_lock = self._lock[0] == 0.0
        self._friction_lock = self._slip[0] > 0.0
        self.locked = o.each(0.0, self.runs) > 0.0         # False in every run
        self.slipping = o.each(0.0, self.runs) > 0.0
        self.lock_position_m = o.each(0.0, self.runs)

    def engage_lock(self, x: list, where=True) -> None:
        """Lock the EHA rod where it is (the thesis's bronze-bush locking assembly, Fig. 5.18);
        with arrays, the runs of the mask ``where``.
        """
        w = self.o.where
        self.locked = w(where, True, self.locked)
        self.slipping = w(where, False, self.slipping)
        self.lock_position_m = w(where, x[0], self.lock_position_m)
        x[1] = w(where & self._rigid_lock, 0.0, x[1])

    def release_lock(self) -> None:
        self.locked = self.o.each(0.0, self.runs) > 0.0

    def _friction_slip(self, x: list, where) -> None:
        """A friction lock's contact (a spring to an anchor on the frame) after a sub-step: it
        sticks until its force exceeds the breakaway, then the anchor slides so that the rod
        carries the kinetic force while it keeps moving against it, and sticks again once the
        rod stops or turns back. With arrays, the runs of the mask ``where``.
        """
        o = self.o
        breakaway, slide_m = self._slip
        force = self._lock[0] * (x[0] - self.lock_position_m)           # on the rod, opposing y - anchor
        slipping = o.where(self.slipping, x[1] * force > 0.0, o.abs(force) > breakaway)
        self.slipping = o.where(where, slipping, self.slipping)
        self.lock_position_m = o.where(self.slipping, x[0] - o.copysign(slide_m, force), self.lock_position_m)

    def load_force_n(self, x) -> float:
        """Force of the spring on the EHA rod (what the load cell measures)."""
        return self._ls[11] * (x[0] - x[5])

    def equilibrium(self, position_m: float, load_n: float = 0.0) -> list:
        """Resting state at ``position_m`` carrying ``load_n``: chambers and spring pre-set."""
        m, b, ap, a, beta, v_mid, y_eq, dp, hl, j, bm, fc, vc, pacc, dsw, ksv, prel, krel = self._eha
        mp, bp, aa, ab, kv, tv, va0, vb0, ps, pr, beta_ls, ks, x_mid = self._ls
        # the shuttle valve puts one chamber on the accumulator; take the side consistent with it
        pa, pb = load_n / ap + a * pacc, pacc
        other = pa - pb < 0.0
        pa, pb = self.o.where(other, pacc, pa), self.o.where(other, (pacc - load_n / ap) / a, pb)
        xp = position_m - load_n / ks
        # load simulator: hydraulic force equals spring force, on the steady branch of Eq. 3.20
        r = ab / aa
        p_l = load_n / aa
        pA = (p_l + r ** 3 * ps) / (1 + r ** 3)
        pB = (pA - p_l) / r
        w = hl * (pa - pb) / dp  # the pump turns just to feed its leakage
        return [self.o.each(v, self.runs) for v in (position_m, 0.0, pa, pb, w, xp, 0.0, pA, pB, 0.0)]

    def derivative(self, x, torque_n_m, valve_v) -> list:
        tanh, sqrt, minimum, maximum, where = self._fns
        m, b, ap, a, beta, v_mid, y_eq, dp, hl, j, bm, fc, vc, pacc, dsw, ksv, prel, krel = self._eha
        mp, bp, aa, ab, kv, tv, va0, vb0, ps, pr, beta_ls, ks, x_mid = self._ls
        y, v, pa, pb, w, xp, vp, pA, pB, xv = x
        spring = ks * (y - xp)
        # --- EHA hydraulics: pump moves D_p w from B to A; leakage A -> B (Eq. 3.59-3.60 with H)
        q_pump = dp * w
        q_leak = hl * (pa - pb)
        # 3-position 3-way shuttle valve (Section 4.1): centre closed, opens the lower-pressure
        # chamber to the accumulator progressively, fully beyond dsw (7-8 bar, Section 3.2)
        s = (pa - pb) / dsw
        q_acc_a = ksv * minimum(maximum(-s, 0.0), 1.0) * (pacc - pa)
        q_acc_b = ksv * minimum(maximum(s, 0.0), 1.0) * (pacc - pb)
        q_rel_a = krel * maximum(pa - prel, 0.0)           # relief valves, open above cracking
        q_rel_b = krel * maximum(pb - prel, 0.0)
        k_lock, c_lock = self._lock
        locked = self.locked
        rigid = locked & self._rigid_lock                   # the rod held still
        # a compliant jam: a stiff spring to the frame at the lock position
        friction = b * v + fc * tanh(v / vc) + where(locked, k_lock * (y - self.lock_position_m) + c_lock * v, 0.0)
        dv = where(rigid, 0.0, (ap * (pa - a * pb) - friction - spring) / m)      # Eq. 3.57
        dy = where(rigid, 0.0, v)
        va = v_mid + ap * (y - y_eq)
        vb = v_mid - a * ap * (y - y_eq)
        dpa = beta / va * (q_pump - ap * dy - q_leak + q_acc_a - q_rel_a)
        dpb = beta / vb * (-q_pump + a * ap * dy + q_leak + q_acc_b - q_rel_b)
        # no negative absolute pressure (cavitation floor)
        dpa = where((pa <= 0.0) & (dpa < 0.0), 0.0, dpa)
        dpb = where((pb <= 0.0) & (dpb < 0.0), 0.0, dpb)
        dw = (torque_n_m - bm * w - dp * (pa - pb)) / j                        # Eq. 3.56
        # --- load simulator (extension e = -xp): orifice flows Eq. 3.7-3.10, by the spool's side
        forward = xv >= 0.0
        qa = kv * xv * sqrt(maximum(where(forward, ps - pA, pA - pr), 0.0))
        qb = kv * xv * sqrt(maximum(where(forward, pB - pr, ps - pB), 0.0))
        de = -vp
        e_ls = x_mid - xp
        dpA = beta_ls / (va0 + aa * e_ls) * (qa - aa * de)                     # Eq. 3.11, 3.13
        dpB = beta_ls / (vb0 - ab * e_ls) * (-qb + ab * de)                    # Eq. 3.12, 3.14
        f_hyd = aa * pA - ab * pB
        dvp = (spring - f_hyd - bp * vp) / mp                                  # Eq. 3.41-3.44
        dxv = (valve_v - xv) / tv                                              # Eq. 3.1 (K_a in K_v)
        return [dy, dv, dpa, dpb, dw, vp, dvp, dpA, dpB, dxv]

    def step(self, x: list, torque_n_m, valve_v) -> list:
        """Advance one sample with ``substeps`` RK4 steps, inputs held (ZOH, as on the rig)."""
        o = self.o
        maximum = o.maximum
        u = o.minimum(maximum(torque_n_m, -self.torque_limit), self.torque_limit)
        h = self.h
        f = self.derivative
        for _ in range(self.substeps):
            k1 = f(x, u, valve_v)
            k2 = f([xi + 0.5 * h * ki for xi, ki in zip(x, k1)], u, valve_v)
            k3 = f([xi + 0.5 * h * ki for xi, ki in zip(x, k2)], u, valve_v)
            k4 = f([xi + h * ki for xi, ki in zip(x, k3)], u, valve_v)
            x = [xi + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                 for xi, a1, a2, a3, a4 in zip(x, k1, k2, k3, k4)]
            # the derivative's floor cannot stop an RK4 step overshooting below zero: clamp
            x[2], x[3], x[7], x[8] = maximum(x[2], 0.0), maximum(x[3], 0.0), maximum(x[7], 0.0), maximum(x[8], 0.0)
            slip = self.locked & self._friction_lock
            if o.any(slip):
                self._friction_slip(x, slip)
        rigid = self.locked & self._rigid_lock
        if o.any(rigid):
            x[0], x[1] = o.where(rigid, self.lock_position_m, x[0]), o.where(rigid, 0.0, x[1])
        return x
