"""Parameters of the simulated rig (EHA against the load simulator through a spring).

The plant is deliberately richer than the observer's linear model (two chamber
pressures, shuttle valve, leakage, Coulomb friction, limits, lock), so that
results are not circular. Values not in the thesis say "chosen, because ...".
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..core.params import EhaParams, LoadSimParams
from ..core.spec import spec


@dataclass
class EhaPlantParams(EhaParams):
    """The true EHA of the bench: the model's parameters plus what the model leaves out."""

    leakage_m3_per_s_pa: float = spec(
        1.2e-12, "m^3/(s*Pa)", "chosen: ~0.07 (L/min)/MPa, gives ~0.02 mm P-loop error at 4 kN",
        "internal pump leakage, chamber A to B", 0.0)
    bulk_modulus_pa: float = spec(1300e6, "Pa", "Table 3.1 beta (same oil)", "oil bulk modulus", 1e7)
    equal_volume_position_m: float = spec(
        0.1, "m", "chosen: mid of the 200 mm stroke (Section 4.2); C of Table 3.3 holds there",
        "position where both chamber volumes equal C*beta", 0.0, 0.2)
    coulomb_friction_n: float = spec(150.0, "N", "chosen: seal friction of a 60 mm cylinder",
                                     "Coulomb friction (tanh-smoothed)", 0.0)
    coulomb_velocity_m_per_s: float = spec(
        2e-3, "m/s", "chosen: smoothing keeps RK4 stable at 0.25 ms sub-steps",
        "velocity scale of the tanh Coulomb friction", 1e-4, low_open=True)
    accumulator_pressure_pa: float = spec(2.5e6, "Pa", "Section 4.2 (25 bar gas charge)",
                                          "accumulator pressure (low-pressure side)", 0.0)
    shuttle_switch_pa: float = spec(0.75e6, "Pa", "Section 3.2 (shuttle fully open above 7-8 bar)",
                                    "differential pressure over which the shuttle valve switches sides",
                                    0.0, low_open=True)
    shuttle_conductance_m3_per_s_pa: float = spec(
        5e-10, "m^3/(s*Pa)", "chosen: accumulator side follows within ~0.01 MPa at 3 mm/s",
        "shuttle-valve conductance to the accumulator when open", 0.0, low_open=True)
    relief_pressure_pa: float = spec(20e6, "Pa", "chosen: below the 25 MPa transducers (Section 4.2)",
                                     "relief-valve cracking pressure", 0.0, low_open=True)
    relief_conductance_m3_per_s_pa: float = spec(1e-10, "m^3/(s*Pa)", "chosen",
                                                 "relief-valve conductance above cracking", 0.0)
    torque_limit_n_m: float = spec(30.0, "N*m", "chosen: below the 1FK7083 peak torque",
                                   "motor torque saturation", 0.0, low_open=True)
    torque_gain: float = spec(1.0, "1", "chosen: 1 = the drive makes the torque it is commanded",
                              "drive torque per commanded torque (a torque-constant error)", 0.0, low_open=True)
    torque_lag_s: float = spec(0.0, "s", "chosen: 0 = none (the drive's current loop is fast against 1 ms)",
                               "time constant of the drive's current loop (first order, per sample)", 0.0)


@dataclass
class RigParams:
    """Coupling, lock and load-simulator actuation."""

    spring_n_per_m: float = spec(5e6, "N/m", "chosen: k_s of Eq. 3.44 is not printed",
                                 "stiffness of the spring between the two rods", 1e3, low_open=True)
    load_sim_mid_position_m: float = spec(
        0.1, "m", "chosen: both pistons at mid stroke (V_A0, V_B0 of Table 3.1) when the EHA is at 100 mm",
        "EHA position at which the load simulator is at its mid stroke", 0.0, 0.2)
    return_pressure_pa: float = spec(0.0, "Pa", "Eq. 3.8 p_r", "load-simulator return pressure", 0.0)
    valve_max_v: float = spec(10.0, "V", "chosen: +-10 V valve input, normalised on /load_sim/valve_command",
                              "valve command saturation", 0.0, low_open=True)
    lock_stiffness_n_per_m: float = spec(
        0.0, "N/m", "chosen: 0 = rigid (the thesis's bronze-bush lock, Fig. 5.18)",
        "stiffness of the lock once engaged (0: rigid); > 0 models a compliant jam", 0.0, 3e8)
    lock_damping_n_s_per_m: float = spec(2e4, "N*s/m", "chosen: ~0.3 of critical at 1e8 N/m and 10 kg",
                                         "damping of a compliant lock", 0.0)
    lock_breakaway_n: float = spec(
        0.0, "N", "chosen: 0 = the lock never slips; > 0 a friction lock (a seized bush that holds "
        "more than the demand asks, then gives)",
        "force change on an engaged lock beyond which it slips (needs lock_stiffness_n_per_m > 0: its "
        "contact stiffness)", 0.0)
    lock_slip_ratio: float = spec(0.7, "1", "chosen: kinetic friction below static, as for a dry contact",
                                  "force a slipping friction lock carries, as a fraction of its breakaway", 0.0, 1.0)


@dataclass
class ControllerParams:
    """Position loop (P + velocity feed-forward) around the drive's PI speed loop; load-sim force PI."""

    position_gain_rad_per_s_per_m: float = spec(
        6.7e4, "(rad/s)/m", "chosen: ~30 rad/s position bandwidth", "P gain, position error -> speed command", 0.0)
    feedforward: float = spec(1.0, "1", "chosen: Section 4.1 (feedback + feed-forward)",
                              "fraction of the reference velocity fed forward", 0.0, 2.0)
    speed_gain_n_m_s_per_rad: float = spec(0.9, "N*m*s/rad", "chosen: ~300 rad/s speed bandwidth",
                                           "speed-loop P gain", 0.0, low_open=True)
    speed_integral_n_m_per_rad: float = spec(60.0, "N*m/rad", "chosen: PI corner ~65 rad/s",
                                             "speed-loop I gain", 0.0)
    force_gain_v_per_n: float = spec(5e-4, "V/N", "chosen: ~55 rad/s force bandwidth with k_s",
                                     "load-simulator force P gain", 0.0, low_open=True)
    force_integral_v_per_n_s: float = spec(5e-3, "V/(N*s)", "chosen", "load-simulator force I gain", 0.0)


@dataclass
class SensorParams:
    """Sensor resolution and noise (seeded)."""

    position_resolution_m: float = spec(5e-6, "m", "Section 4.2 (ATEK encoder, 5 um at 4X)",
                                        "position quantization step", 0.0)
    position_noise_m: float = spec(1e-6, "m", "chosen", "position noise std before quantization", 0.0)
    speed_noise_rad_per_s: float = spec(0.05, "rad/s", "chosen", "motor-speed noise std", 0.0)
    force_noise_n: float = spec(5.0, "N", "chosen (Burster 8524, 20 kN)", "load-cell noise std", 0.0)
    pressure_noise_pa: float = spec(2e4, "Pa", "chosen (TRAFAG 8472, 25 MPa)", "pressure noise std", 0.0)


@dataclass
class IntegrationParams:
    """Fixed-step integration of the plant."""

    substeps: int = spec(4, "1", "chosen: RK4 at 0.25 ms keeps the stiffest mode (load-sim oil, "
                         "~4600 rad/s) at lambda*h ~ 1.2 < 2.8", "RK4 sub-steps per 1 ms sample", 1, 1000)


@dataclass
class BenchParams:
    """The simulated rig."""

    plant: EhaPlantParams = field(default_factory=EhaPlantParams)
    load_sim: LoadSimParams = field(default_factory=LoadSimParams)
    rig: RigParams = field(default_factory=RigParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    integration: IntegrationParams = field(default_factory=IntegrationParams)


@dataclass
class ScenarioParams:
    """The live bench's scenario (bench node, ``eha-fdd run``); all but ``case`` change at run time."""

    case: int = spec(0, "1", "Table 5.1", "Table 5.1 case 1-12 (0: use the fields below)", 0, 12, mutable=("bench",))
    counterpart: bool = spec(False, "-", "Issue: the runs the thesis never made",
                             "with case: odd cases free at 14 kN, even jammed at 4 kN", mutable=("bench",))
    reference: str = spec("sine", "-", "Table 5.1", "reference kind",
                          choices=("hold", "sine", "sawtooth", "steps", "random", "move", "transfer"),
                          mutable=("bench",))
    amplitude_m: float = spec(0.5e-3, "m", "Table 5.1 (0.25-1 mm)", "reference amplitude", 0.0, 0.05,
                              mutable=("bench",))
    frequency_hz: float = spec(1.0, "Hz", "Table 5.1 (0.5-2 Hz)", "reference frequency", 0.0, 50.0, mutable=("bench",))
    position_m: float = spec(0.05, "m", "Table 5.1 (50 mm)", "reference centre and initial position", 0.0, 0.2,
                             mutable=("bench",))
    load_n: float = spec(4000.0, "N", "Section 5.2 (4 kN free, 14 kN jammed)", "constant counter load",
                         -20000.0, 20000.0, mutable=("bench",))
    load_sine_n: float = spec(0.0, "N", "Figs. 5.6-5.7 (1-2 kN)", "sinusoidal load amplitude", 0.0, 20000.0,
                              mutable=("bench",))
    load_sine_hz: float = spec(0.0, "Hz", "Figs. 5.6-5.7 (0.5-2 Hz)", "sinusoidal load frequency", 0.0, 50.0,
                               mutable=("bench",))
    jam_s: float = spec(-1.0, "s", "chosen", "stamp at which the lock engages (< 0: never)", mutable=("bench",))
    duration_s: float = spec(0.0, "s", "chosen", "stop publishing after this much scenario time (0: run on)", 0.0,
                             mutable=("bench",))
    seed: int = spec(0, "1", "chosen", "sensor-noise seed", 0, 2 ** 31 - 1)


@dataclass
class LiveBenchParams:
    """How the bench node runs (not the rig's physics)."""

    publish_optional: bool = spec(False, "-", "interface contract (optional topics); off: 6 more topics "
                                  "at 1 kHz cost the Python node about half a core",
                                  "also publish chamber pressures and load-simulator signals")
    max_catch_up: int = spec(50, "samples", "chosen: 50 ms", "most samples published in one late timer tick",
                             1, 10000)
    wait_for_subscribers_s: float = spec(5.0, "s", "chosen: DDS discovery on localhost takes < 1 s",
                                         "wait this long for readers of the input topics before the first sample",
                                         0.0, 600.0)
    publish_clock: bool = spec(
        False, "-", "chosen: the simulator is the clock of a use_sim_time system, as Gazebo is",
        "publish /clock (rosgraph_msgs/Clock) with the stamp of the newest sample, for nodes run with use_sim_time")
    clock_hz: float = spec(
        40.0, "Hz", "rosbag2's ros2 bag play --clock default; each /clock message costs every use_sim_time rclpy "
        "node: an idle evaluator +1.3 % of a core at 40 Hz, +3.7 % at 100 Hz, +14.5 % at 1 kHz "
        "(benchmarks/sim_clock_cost.py)",
        "rate of /clock with publish_clock (the nodes' time moves in steps of 1/rate)", 0.0, 1000.0, low_open=True)


# Rigs beyond the bench's spread (scenarios.RIG_SPREAD), for ``eha-fdd evaluate --stress``
# (``scenarios.stress_rig``), each applied on top of a run's own spread rig: what another rig than
# this bench may be. Chosen: 3x and 10x the moving mass (a heavier surface), 3x the speed noise
# (0.5-3x already, so up to 9x), 3x the seal friction, 2x the speed-loop and 2x the position-loop
# gains, and load sines on every run, larger (2-3 kN), faster (2-4 Hz) or both (3-6 kN at 0.5-4 Hz)
# than the bench's (1-2 kN at 0.5-2 Hz, on half; a load at the demand's own frequency is what a
# free rod against a spring-like, e.g. aerodynamic, load feels). Another drive than the model's:
# 2x the motor and pump inertia, a torque 20 % short of or 25 % beyond the command (its torque
# constant), a 2 ms current loop. A spring-like load itself: 0.5-3 kN/mm from the run's centre, at
# most 6 kN over the demand's amplitude. Softer oil is not among them: at half the bulk modulus
# some spread rigs' loops go unstable and the simulated rod leaves its stroke.
STRESS_RIGS = {
    "mass-3x": "3x the moving mass", "mass-10x": "10x the moving mass",
    "speed-noise-3x": "3x the motor-speed noise", "seal-friction-3x": "3x the seal (Coulomb) friction",
    "speed-loop-2x": "2x the speed-loop gains", "position-loop-2x": "2x the position-loop gain",
    "load-sines-2-3kn": "load sines of 2-3 kN at 0.5-2 Hz on every run",
    "load-sines-2-4hz": "load sines of 1-2 kN at 2-4 Hz on every run",
    "load-sines-3-6kn": "load sines of 3-6 kN at 0.5-4 Hz on every run",
    "motor-inertia-2x": "2x the motor and pump inertia (the model keeps its own)",
    "drive-torque-0.8x": "the drive makes 0.8x the commanded torque",
    "drive-torque-1.25x": "the drive makes 1.25x the commanded torque",
    "drive-lag-2ms": "a 2 ms first-order current loop between torque command and torque",
    "spring-load": "a spring-like load of 0.5-3 kN/mm (at most 6 kN over the demand) on every run",
}
