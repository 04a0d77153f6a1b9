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

from .params import BenchParams

N_STATES = 10


class Rig:
    """Continuous dynamics plus a fixed-step RK4 over one 1 ms sample (inputs held)."""

    def __init__(self, p: BenchParams, sample_time_s: float = 0.001):
        e, ls, rig = p.plant, p.load_sim, p.rig
        self.p = p
        self.h = sample_time_s / p.integration.substeps
        self.substeps = p.integration.substeps
        beta = e.bulk_modulus_pa
        v_mid = e.capacitance_m3_per_pa * beta  # Table 3.3: C = V/beta where both volumes are equal
        self._eha = (e.mass_kg, e.viscous_friction_n_s_per_m, e.piston_area_m2, e.area_ratio, beta, v_mid,
                     e.equal_volume_position_m, e.pump_displacement_m3_per_rad, e.leakage_m3_per_s_pa,
                     e.motor_inertia_kg_m2, e.motor_friction_n_m_s_per_rad, e.coulomb_friction_n,
                     e.coulomb_velocity_m_per_s, e.accumulator_pressure_pa, e.shuttle_switch_pa,
                     e.shuttle_conductance_m3_per_s_pa, e.relief_pressure_pa, e.relief_conductance_m3_per_s_pa)
        self._ls = (ls.mass_kg, ls.viscous_friction_n_s_per_m, ls.piston_area_m2, ls.rod_area_m2,
                    ls.valve_flow_gain_m3_per_s_sqrt_pa, ls.valve_time_constant_s, ls.volume_a0_m3,
                    ls.volume_b0_m3, ls.supply_pressure_pa, rig.return_pressure_pa, ls.bulk_modulus_pa,
                    rig.spring_n_per_m, rig.load_sim_mid_position_m)
        self.torque_limit = e.torque_limit_n_m
        self._lock = (rig.lock_stiffness_n_per_m, rig.lock_damping_n_s_per_m)
        if rig.lock_breakaway_n > 0.0 and rig.lock_stiffness_n_per_m == 0.0:
            raise ValueError("a friction lock (lock_breakaway_n > 0) needs its contact stiffness "
                             "lock_stiffness_n_per_m > 0")
        self._slip = (rig.lock_breakaway_n, rig.lock_slip_ratio * rig.lock_breakaway_n)
        self.locked = False
        self.slipping = False
        self.lock_position_m = 0.0

    def engage_lock(self, x: list[float]) -> None:
        """Lock the EHA rod where it is (the thesis's bronze-bush locking assembly, Fig. 5.18)."""
        self.locked = True
        self.slipping = False
        self.lock_position_m = x[0]
        if self._lock[0] == 0.0:
            x[1] = 0.0

    def release_lock(self) -> None:
        self.locked = False

    def _friction_slip(self, x: list[float]) -> None:
        """A friction lock's contact (a spring to an anchor on the frame) after a sub-step: it
        sticks until its force exceeds the breakaway, then the anchor slides so that the rod
        carries the kinetic force while it keeps moving against it, and sticks again once the
        rod stops or turns back.
        """
        k = self._lock[0]
        breakaway, kinetic = self._slip
        force = k * (x[0] - self.lock_position_m)           # on the rod, opposing y - anchor
        if self.slipping:
            self.slipping = x[1] * force > 0.0
        elif abs(force) > breakaway:
            self.slipping = True
        if self.slipping:
            self.lock_position_m = x[0] - math.copysign(kinetic, force) / k

    def load_force_n(self, x) -> float:
        """Force of the spring on the EHA rod (what the load cell measures)."""
        return self._ls[11] * (x[0] - x[5])

    def equilibrium(self, position_m: float, load_n: float = 0.0) -> list[float]:
        """Resting state at ``position_m`` carrying ``load_n``: chambers and spring pre-set."""
        m, b, ap, a, beta, v_mid, y_eq, dp, hl, j, bm, fc, vc, pacc, dsw, ksv, prel, krel = self._eha
        mp, bp, aa, ab, kv, tv, va0, vb0, ps, pr, beta_ls, ks, x_mid = self._ls
        # the shuttle valve puts one chamber on the accumulator; take the side consistent with it
        pa, pb = load_n / ap + a * pacc, pacc
        if pa - pb < 0.0:
            pa, pb = pacc, (pacc - load_n / ap) / a
        xp = position_m - load_n / ks
        # load simulator: hydraulic force equals spring force, on the steady branch of Eq. 3.20
        r = ab / aa
        p_l = load_n / aa
        pA = (p_l + r ** 3 * ps) / (1 + r ** 3)
        pB = (pA - p_l) / r
        w = hl * (pa - pb) / dp  # the pump turns just to feed its leakage
        return [position_m, 0.0, pa, pb, w, xp, 0.0, pA, pB, 0.0]

    def derivative(self, x, torque_n_m: float, valve_v: float) -> list[float]:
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
        q_acc_a = ksv * min(max(-s, 0.0), 1.0) * (pacc - pa)
        q_acc_b = ksv * min(max(s, 0.0), 1.0) * (pacc - pb)
        q_rel_a = krel * (pa - prel) if pa > prel else 0.0
        q_rel_b = krel * (pb - prel) if pb > prel else 0.0
        dy = v
        k_lock, c_lock = self._lock
        if self.locked and k_lock == 0.0:
            dv = 0.0
            dy = 0.0
        else:
            friction = b * v + fc * math.tanh(v / vc)
            if self.locked:  # compliant jam: a stiff spring to the frame at the lock position
                friction += k_lock * (y - self.lock_position_m) + c_lock * v
            dv = (ap * (pa - a * pb) - friction - spring) / m                   # Eq. 3.57
        va = v_mid + ap * (y - y_eq)
        vb = v_mid - a * ap * (y - y_eq)
        dpa = beta / va * (q_pump - ap * dy - q_leak + q_acc_a - q_rel_a)
        dpb = beta / vb * (-q_pump + a * ap * dy + q_leak + q_acc_b - q_rel_b)
        if pa <= 0.0 and dpa < 0.0:  # no negative absolute pressure (cavitation floor)
            dpa = 0.0
        if pb <= 0.0 and dpb < 0.0:
            dpb = 0.0
        dw = (torque_n_m - bm * w - dp * (pa - pb)) / j                        # Eq. 3.56
        # --- load simulator (extension e = -xp): orifice flows Eq. 3.7-3.10
        if xv >= 0.0:
            qa = kv * xv * math.sqrt(max(ps - pA, 0.0))
            qb = kv * xv * math.sqrt(max(pB - pr, 0.0))
        else:
            qa = kv * xv * math.sqrt(max(pA - pr, 0.0))
            qb = kv * xv * math.sqrt(max(ps - pB, 0.0))
        de = -vp
        e_ls = x_mid - xp
        dpA = beta_ls / (va0 + aa * e_ls) * (qa - aa * de)                     # Eq. 3.11, 3.13
        dpB = beta_ls / (vb0 - ab * e_ls) * (-qb + ab * de)                    # Eq. 3.12, 3.14
        f_hyd = aa * pA - ab * pB
        dvp = (spring - f_hyd - bp * vp) / mp                                  # Eq. 3.41-3.44
        dxv = (valve_v - xv) / tv                                              # Eq. 3.1 (K_a in K_v)
        return [dy, dv, dpa, dpb, dw, vp, dvp, dpA, dpB, dxv]

    def step(self, x: list[float], torque_n_m: float, valve_v: float) -> list[float]:
        """Advance one sample with ``substeps`` RK4 steps, inputs held (ZOH, as on the rig)."""
        u = min(max(torque_n_m, -self.torque_limit), self.torque_limit)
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
            x[2], x[3], x[7], x[8] = max(x[2], 0.0), max(x[3], 0.0), max(x[7], 0.0), max(x[8], 0.0)
            if self.locked and self._slip[0] > 0.0:
                self._friction_slip(x)
        if self.locked and self._lock[0] == 0.0:
            x[0], x[1] = self.lock_position_m, 0.0
        return x
