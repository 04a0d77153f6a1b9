"""Test scenarios: Table 5.1's twelve cases, their untested counterparts, and references/loads."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import signal

from .params import STRESS_RIGS, BenchParams

# Section 5.3: counter load applied at t = 19 s, reference motion from t = 20 s, around 50 mm.
LOAD_START_S = 19.0
MOTION_START_S = 20.0
JAM_POSITION_M = 0.05            # Table 5.1 initial condition / Section 5.2 jam position
JAM_LOAD_N = 14000.0             # Section 5.2: jammed cases
FREE_LOAD_N = 4000.0             # Section 5.2: unjammed cases
# Chosen: the load rises over 0.5 s (a raised cosine): the thesis's first assumption (Section 5.2)
# is that loads change smoothly, and a 14 kN step in 50 ms is no flight load.
LOAD_RAMP_S = 0.5
# Chosen: the lock is engaged while the rod is held at 50 mm under the full load, before the motion.
LOCK_TIME_S = 19.7


@dataclass(frozen=True)
class Scenario:
    """One bench run. Times in s from the recording's clock; positions in m; forces in N."""

    name: str
    reference: str = "hold"          # hold | sine | sawtooth | steps | random | move | transfer
    amplitude_m: float = 0.0
    frequency_hz: float = 0.0
    position_m: float = JAM_POSITION_M
    motion_start_s: float = MOTION_START_S
    load_n: float = 0.0
    load_start_s: float = LOAD_START_S
    load_ramp_s: float = LOAD_RAMP_S
    load_sine_n: float = 0.0
    load_sine_hz: float = 0.0
    # (start s, offset N, sine amplitude N, sine Hz) pieces replacing load_n/load_sine_*: the offset
    # moves from the previous piece's over load_ramp_s (raised cosine); a piece lasting whole
    # sine periods ends where it began, so the load stays continuous
    load_pieces: tuple[tuple[float, float, float, float], ...] = ()
    # a position-dependent load on top (a spring-like, e.g. aerodynamic hinge, load): the load
    # simulator's reference rises by this much per metre the measured rod is out from position_m
    load_spring_n_per_m: float = 0.0
    jam_s: float | None = None       # lock engagement time; None = free
    start_s: float = 17.0            # simulation starts at rest, 2 s before the load
    end_s: float = 30.0
    seed: int = 0

    @property
    def jammed(self) -> bool:
        return self.jam_s is not None

    def reference_m(self, t: np.ndarray) -> np.ndarray:
        tau = np.maximum(t - self.motion_start_s, 0.0)
        phase = 2 * np.pi * self.frequency_hz * tau
        moving = t >= self.motion_start_s
        if self.reference == "hold":
            wave = np.zeros_like(t)
        elif self.reference == "sine":
            wave = np.sin(phase)
        elif self.reference == "sawtooth":
            # Symmetric (triangle): Section 5.2 rules out steps to protect the rig, and Table 5.3's
            # unjammed errors equal the sine ones -- a ramp-and-drop would add a 2-amplitude step.
            wave = signal.sawtooth(phase + np.pi / 2, width=0.5)
        elif self.reference == "steps":    # smoothed steps: no step demand (Section 5.2)
            wave = np.tanh(5.0 * np.sin(phase)) / np.tanh(5.0)
        elif self.reference == "move":     # point-to-point moves and dwells: raised-cosine transfers
            # over 40 % of each half period, out to +amplitude and back (large moves, up to 20 mm)
            half = (phase / np.pi) % 2.0
            ramp = 0.5 - 0.5 * np.cos(np.pi * np.clip(half / 0.4, 0.0, 1.0))
            back = 0.5 - 0.5 * np.cos(np.pi * np.clip((half - 1.0) / 0.4, 0.0, 1.0))
            wave = np.where(half < 1.0, ramp, 1.0 - back)
        elif self.reference == "transfer":  # one raised-cosine move by amplitude_m over 1 / frequency_hz
            wave = 0.5 - 0.5 * np.cos(np.pi * np.minimum(tau * self.frequency_hz, 1.0))
        elif self.reference == "random":   # band-limited: 6 seeded sines up to frequency_hz
            rng = np.random.default_rng(self.seed + 7919)
            f = rng.uniform(0.1, 1.0, 6) * self.frequency_hz
            ph = rng.uniform(0, 2 * np.pi, 6)
            wave = np.sum(np.sin(2 * np.pi * f[:, None] * tau[None, :] + ph[:, None])
                          - np.sin(ph[:, None]), axis=0) / 6.0 * 2.0
        else:
            raise ValueError(f"scenario '{self.name}': unknown reference '{self.reference}'")
        return self.position_m + self.amplitude_m * np.where(moving, wave, 0.0)

    def load_reference_n(self, t: np.ndarray) -> np.ndarray:
        if self.load_pieces:
            return self._pieces_n(t)
        tau = np.maximum(t - self.load_start_s, 0.0)
        ramp = 0.5 - 0.5 * np.cos(np.pi * np.minimum(tau / self.load_ramp_s, 1.0)) if self.load_ramp_s > 0 \
            else (tau > 0).astype(float)
        sine = self.load_sine_n * np.sin(2 * np.pi * self.load_sine_hz * tau)
        return np.where(t >= self.load_start_s, ramp * (self.load_n + sine), 0.0)

    def _pieces_n(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros_like(t)
        previous = 0.0
        for start, offset, sine_n, sine_hz in self.load_pieces:
            tau = t - start
            rise = 0.5 - 0.5 * np.cos(np.pi * np.clip(tau / self.load_ramp_s, 0.0, 1.0))
            value = previous + (offset - previous) * rise + sine_n * np.sin(2 * np.pi * sine_hz * tau)
            out = np.where(tau >= 0, value, out)
            previous = offset
        return out


# Table 5.1: (reference, amplitude mm, frequency Hz) for case pairs (1,2), (3,4), ... (11,12)
_TABLE_5_1 = {
    1: ("sine", 0.25, 2.0), 3: ("sine", 0.5, 1.0), 5: ("sine", 1.0, 0.5),
    7: ("sawtooth", 0.25, 2.0), 9: ("sawtooth", 0.5, 0.5), 11: ("sawtooth", 1.0, 0.5),
}


def table_case(number: int, counterpart: bool = False) -> Scenario:
    """Table 5.1 case ``number`` (1-12): odd jammed at 14 kN, even free at 4 kN.

    ``counterpart`` gives what the thesis never ran: the odd case free at 14 kN and
    the even case jammed at 4 kN -- a jam detector must tell a jam from a high load.
    """
    if not 1 <= number <= 12:
        raise ValueError(f"Table 5.1 has cases 1-12, not {number}")
    kind, amp_mm, freq = _TABLE_5_1[number - (number + 1) % 2]
    jammed = (number % 2 == 1) != counterpart
    load = JAM_LOAD_N if number % 2 == 1 else FREE_LOAD_N
    name = f"case{number}" + ("-counterpart" if counterpart else "")
    return Scenario(name=name, reference=kind, amplitude_m=amp_mm * 1e-3, frequency_hz=freq,
                    load_n=load, jam_s=LOCK_TIME_S if jammed else None, seed=number + 100 * counterpart)


def with_(scenario: Scenario, **changes) -> Scenario:
    return replace(scenario, **changes)


# The randomized bench's ranges, defined once for ``random_scenario`` and the worst-case search
# (bench/worst_case.py). Reference kinds with random_scenario's odds of drawing them:
REFERENCE_KINDS = {"sine": 0.25, "sawtooth": 0.15, "steps": 0.15, "random": 0.2, "move": 0.15, "hold": 0.1}
SMALL_AMPLITUDE_M, SMALL_FREQUENCY_HZ = (0.1e-3, 2e-3), (0.2, 3.0)    # every kind but "move"
MOVE_AMPLITUDE_M, MOVE_FREQUENCY_HZ = (2e-3, 20e-3), (0.1, 0.5)      # large point-to-point moves
POSITION_RANGE_M = (0.02, 0.13)
LOAD_RANGE_N = (-14e3, 14e3)
LOAD_SINE_RANGE_N, LOAD_SINE_RANGE_HZ = (1e3, 2e3), (0.5, 2.0)       # Figs. 5.6-5.7
# Rig spread, in the order random_scenario draws it: factors on the base rig, except the
# feed-forward fraction and the encoder step, which are absolute.
RIG_SPREAD = {
    "viscous_friction_factor": (0.7, 1.3), "coulomb_friction_factor": (0.7, 1.3),
    "bulk_modulus_factor": (0.8, 1.2), "leakage_factor": (0.0, 2.0), "mass_factor": (0.9, 1.1),
    "speed_loop_gain_factor": (0.6, 1.4), "position_gain_factor": (0.5, 1.5), "feedforward": (0.6, 1.0),
    "speed_integral_factor": (0.7, 1.3),   # on top of the speed-loop factor: the PI corner moves too
    "position_resolution_m": (1e-6, 10e-6), "speed_noise_factor": (0.5, 3.0),
}


# the rigs of STRESS_RIGS that scale parameters: (BenchParams part, {field: factor})
STRESS_FACTORS = {
    "mass-3x": ("plant", {"mass_kg": 3.0}), "mass-10x": ("plant", {"mass_kg": 10.0}),
    "speed-noise-3x": ("sensors", {"speed_noise_rad_per_s": 3.0}),
    "seal-friction-3x": ("plant", {"coulomb_friction_n": 3.0}),
    "speed-loop-2x": ("controller", {"speed_gain_n_m_s_per_rad": 2.0, "speed_integral_n_m_per_rad": 2.0}),
    "position-loop-2x": ("controller", {"position_gain_rad_per_s_per_m": 2.0}),
    "motor-inertia-2x": ("plant", {"motor_inertia_kg_m2": 2.0}),
    "drive-torque-0.8x": ("plant", {"torque_gain": 0.8}), "drive-torque-1.25x": ("plant", {"torque_gain": 1.25}),
}
# the spring-load rig: stiffness range [N/m], and the most it adds over the demand's amplitude [N]
STRESS_SPRING_N_PER_M, STRESS_SPRING_MAX_N = (0.5e6, 3e6), 6e3
# the load-sine rigs of STRESS_RIGS: (amplitude range [N], frequency range [Hz])
STRESS_LOAD_SINES = {"load-sines-2-3kn": ((2e3, 3e3), (0.5, 2.0)), "load-sines-2-4hz": ((1e3, 2e3), (2.0, 4.0)),
                     "load-sines-3-6kn": ((3e3, 6e3), (0.5, 4.0))}


def stress_rig(name: str, scenario: Scenario, bench: BenchParams) -> tuple[Scenario, BenchParams]:
    """``scenario`` on ``bench`` made the rig ``name`` of ``STRESS_RIGS``; its own draws come from
    the scenario's seed, apart from ``random_scenario``'s.
    """
    if name not in STRESS_RIGS:
        raise ValueError(f"stress rig '{name}': not one of {', '.join(STRESS_RIGS)}")
    rng = np.random.default_rng([scenario.seed, 1])
    if name in STRESS_FACTORS:
        part, factors = STRESS_FACTORS[name]
        group = getattr(bench, part)
        bench = replace(bench, **{part: replace(group, **{f: getattr(group, f) * k for f, k in factors.items()})})
    elif name == "drive-lag-2ms":
        bench = replace(bench, plant=replace(bench.plant, torque_lag_s=2e-3))
    elif name == "spring-load":
        k_n_per_m = float(rng.uniform(*STRESS_SPRING_N_PER_M))
        scenario = replace(scenario, load_spring_n_per_m=min(k_n_per_m, STRESS_SPRING_MAX_N / scenario.amplitude_m))
    else:
        amplitude_n, frequency_hz = STRESS_LOAD_SINES[name]
        scenario = replace(scenario, load_sine_n=float(rng.uniform(*amplitude_n)),
                           load_sine_hz=float(rng.uniform(*frequency_hz)))
    return scenario, bench


# Locks: a third rigid, a third compliant (a stiff spring to the frame), a third friction locks
# (chosen: they hold more than a free rod's load ever changes, +-2 kN sines, then slip at 50-90 % of it)
COMPLIANT_LOG10_N_PER_M = (7.5, 8.5)
FRICTION_CONTACT_N_PER_M = 3e8
FRICTION_BREAKAWAY_N = (5e3, 20e3)
FRICTION_SLIP_RATIO = (0.5, 0.9)


def motion_ranges(kind: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """(amplitude range [m], frequency range [Hz]) of reference ``kind``."""
    return (MOVE_AMPLITUDE_M, MOVE_FREQUENCY_HZ) if kind == "move" else (SMALL_AMPLITUDE_M, SMALL_FREQUENCY_HZ)


def spread_rig(base: BenchParams, spread: dict[str, float]) -> BenchParams:
    """``base`` with the rig spread ``spread`` (keys of ``RIG_SPREAD``) applied."""
    e, c, sn = base.plant, base.controller, base.sensors
    plant = replace(e, viscous_friction_n_s_per_m=e.viscous_friction_n_s_per_m * spread["viscous_friction_factor"],
                    coulomb_friction_n=e.coulomb_friction_n * spread["coulomb_friction_factor"],
                    bulk_modulus_pa=e.bulk_modulus_pa * spread["bulk_modulus_factor"],
                    leakage_m3_per_s_pa=e.leakage_m3_per_s_pa * spread["leakage_factor"],
                    mass_kg=e.mass_kg * spread["mass_factor"])
    speed = spread["speed_loop_gain_factor"]
    controller = replace(c, position_gain_rad_per_s_per_m=c.position_gain_rad_per_s_per_m
                         * spread["position_gain_factor"], feedforward=spread["feedforward"],
                         speed_gain_n_m_s_per_rad=c.speed_gain_n_m_s_per_rad * speed,
                         speed_integral_n_m_per_rad=c.speed_integral_n_m_per_rad * speed
                         * spread["speed_integral_factor"])
    sensors = replace(sn, position_resolution_m=spread["position_resolution_m"],
                      speed_noise_rad_per_s=sn.speed_noise_rad_per_s * spread["speed_noise_factor"])
    return replace(base, plant=plant, controller=controller, sensors=sensors)


def random_scenario(seed: int, jammed: bool, base: BenchParams | None = None,
                    stress: str | None = None) -> tuple[Scenario, BenchParams]:
    """A seeded random bench run and the rig it runs on.

    References sine/sawtooth/smoothed steps/band-limited random (0.1-2 mm at 0.2-3 Hz),
    large point-to-point moves (2-20 mm at 0.1-0.5 Hz) and holds, around 20-130 mm; loads
    -14..+14 kN, half of them with a 1-2 kN sine at 0.5-2 Hz (Figs. 5.6-5.7); jam at a random
    time in the motion phase, a third of them compliant (3e7-3e8 N/m), a third friction locks
    (breakaway 5-20 kN, slipping at 50-90 % of it). Rig spread, so that
    no quirk of one bench is learned: friction +-30 %, bulk modulus +-20 %, leakage 0-2x,
    mass +-10 %; position gain 0.5-1.5x, speed-loop gains 0.6-1.4x, feed-forward 0.6-1;
    encoder resolution 1-10 um, speed noise 0.5-3x (``RIG_SPREAD``). ``stress``: then made the rig
    of that name in ``STRESS_RIGS`` (the draws above unchanged).
    """
    rng = np.random.default_rng(seed)
    base = base or BenchParams()
    kind = str(rng.choice(list(REFERENCE_KINDS), p=list(REFERENCE_KINDS.values())))
    amplitude_m, frequency_hz = motion_ranges(kind)
    sine_load = rng.random() < 0.5
    end_s = 28.0
    scenario = Scenario(
        name=f"random{seed}-{'jammed' if jammed else 'free'}", reference=kind,
        amplitude_m=float(rng.uniform(*amplitude_m)), frequency_hz=float(rng.uniform(*frequency_hz)),
        position_m=float(rng.uniform(*POSITION_RANGE_M)), load_n=float(rng.uniform(*LOAD_RANGE_N)),
        load_sine_n=float(rng.uniform(*LOAD_SINE_RANGE_N)) if sine_load else 0.0,
        load_sine_hz=float(rng.uniform(*LOAD_SINE_RANGE_HZ)) if sine_load else 0.0,
        jam_s=float(rng.uniform(MOTION_START_S + 0.5, end_s - 3.0)) if jammed else None,
        end_s=end_s, seed=seed)
    bench = spread_rig(base, {name: float(rng.uniform(*bounds)) for name, bounds in RIG_SPREAD.items()})
    compliant = rng.random() < 1 / 3
    stiffness_n_per_m = float(10 ** rng.uniform(*COMPLIANT_LOG10_N_PER_M)) if compliant else 0.0
    rig = replace(bench.rig, lock_stiffness_n_per_m=stiffness_n_per_m)
    # drawn after everything else, so that the draws above stay those of the seeds before friction locks
    if not compliant and rng.random() < 0.5:
        rig = replace(rig, lock_stiffness_n_per_m=FRICTION_CONTACT_N_PER_M,
                      lock_breakaway_n=float(rng.uniform(*FRICTION_BREAKAWAY_N)),
                      lock_slip_ratio=float(rng.uniform(*FRICTION_SLIP_RATIO)))
    bench = replace(bench, rig=rig)
    return stress_rig(stress, scenario, bench) if stress else (scenario, bench)


def from_params(p) -> Scenario:
    """A Scenario from ``params.ScenarioParams`` (the live bench's parameters)."""
    if p.case:
        base = table_case(p.case, p.counterpart)
        return replace(base, jam_s=p.jam_s if p.jam_s >= 0 else base.jam_s,
                       end_s=base.start_s + p.duration_s if p.duration_s else base.end_s, seed=p.seed)
    return Scenario(name="live", reference=p.reference, amplitude_m=p.amplitude_m, frequency_hz=p.frequency_hz,
                    position_m=p.position_m, load_n=p.load_n, load_sine_n=p.load_sine_n,
                    load_sine_hz=p.load_sine_hz, jam_s=p.jam_s if p.jam_s >= 0 else None,
                    end_s=17.0 + p.duration_s if p.duration_s else float("inf"), seed=p.seed)


# Section 5.1.3, Figs. 5.6-5.7: the EHA moves to 100 mm and holds there from t = 6 s while the load
# simulator applies +14 and -14 kN offsets with 1-2 kN sines at 0.5-2 Hz. The exact profile is not
# printed; chosen: pieces of whole sine periods, and zero-offset pieces (1 kN at 1 Hz, 2 kN at
# 0.5 Hz) that cross the shuttle valve's partially open region (Section 5.1.3: wrong near 1 kN).
VALIDATION_LOAD_PIECES = (
    (8.0, 14e3, 0.0, 0.0), (12.0, 14e3, 1e3, 0.5), (16.0, 14e3, 2e3, 2.0),
    (20.0, 0.0, 1e3, 1.0), (26.0, 0.0, 2e3, 0.5), (32.0, -14e3, 0.0, 0.0),
    (36.0, -14e3, 2e3, 1.0), (40.0, -14e3, 1e3, 2.0), (44.0, 0.0, 0.0, 0.0))


def observer_validation() -> Scenario:
    """The observer validation run of Section 5.1.3 (Figs. 5.6-5.17), stamps 0-48 s."""
    return Scenario(name="observer-validation", reference="transfer", amplitude_m=0.05, frequency_hz=0.25,
                    position_m=0.05, motion_start_s=2.0, load_pieces=VALIDATION_LOAD_PIECES,
                    start_s=0.0, end_s=48.0, seed=5)
