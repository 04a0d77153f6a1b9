"""Every tunable of the detector, in SI, with its unit, range and thesis source.

One dataclass tree is the single definition of a parameter: the YAML file, the
ROS 2 parameter declarations and the documentation are all derived from the
field metadata declared here with :func:`spec`.

Parameter files (``io.param_file``) are ROS 2 parameter files::

    /**:                      # or a node name: detector, evaluator, bench
      ros__parameters:
        eha:
          mass_kg: 9.6

Nested keys become dotted ROS parameter names (``eha.mass_kg``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from .spec import spec


# --- Chapter 3: the EHA (Tables 3.2, 3.3; Section 4.2) --------------------------
@dataclass
class EhaParams:
    """Linear EHA model of Eq. 3.56-3.60, converted to SI."""

    mass_kg: float = spec(9.6, "kg", "Table 3.3 m_eha", "piston and rod mass", 0.0, low_open=True,
                          mutable=("detector",))
    viscous_friction_n_s_per_m: float = spec(
        6300.0, "N*s/m", "Table 3.3 b_eha (6.3 N*s/mm)", "actuator viscous friction", 0.0, mutable=("detector",))
    piston_area_m2: float = spec(
        2.8274e-3, "m^2", "Table 3.3 A_p_eha (2827.4 mm^2, 60 mm bore)", "piston-side area",
        0.0, low_open=True, mutable=("detector",))
    area_ratio: float = spec(0.75, "1", "Table 3.3 a_eha (30 mm rod)", "rod-side / piston-side area",
                             0.0, 1.0, low_open=True, mutable=("detector",))
    capacitance_m3_per_pa: float = spec(
        3.025e-13, "m^3/Pa", "Table 3.3 C_a = C_b (302.5 mm^3/MPa; printed unit has a stray /s)",
        "hydraulic capacitance at mid stroke", 0.0, low_open=True, mutable=("detector",))
    pump_displacement_m3_per_rad: float = spec(
        8e-6 / (2 * math.pi), "m^3/rad",
        "Section 4.2: 8 cm^3/rev (Table 3.2 prints cm^3/rad)", "pump displacement D_p",
        0.0, low_open=True, mutable=("detector",))
    motor_inertia_kg_m2: float = spec(
        27.3e-4 + 1.93e-4, "kg*m^2", "Table 3.2 J_M + J_P", "motor + pump inertia J'_M",
        0.0, low_open=True, mutable=("detector",))
    torque_gain: float = spec(
        1.0, "1", "chosen: 1 = the drive makes the torque it is commanded (Eq. 3.56, k_T i_q = the command); "
        "eha-fdd calibrate measures it where the recordings have the chamber pressures (README, Drives and loads "
        "unlike the model)", "drive torque per unit of torque command the model assumes", 0.0, low_open=True,
        mutable=("detector",))
    motor_friction_n_m_s_per_rad: float = spec(
        0.007 + 0.035, "N*m*s/rad", "Table 3.2 b_M + b_p_eha", "motor + pump viscous friction b'_M", 0.0,
        mutable=("detector",))
    leakage_m3_per_s_pa: float = spec(
        0.0, "m^3/(s*Pa)", "Eq. 3.59 H (value not given; printed A has 0)",
        "pump leakage coefficient the observer assumes", 0.0, mutable=("detector",))


# --- Chapter 3.1: the load simulator (Table 3.1) -----------------------------
@dataclass
class LoadSimParams:
    """Valve-controlled load simulator of Eq. 3.45-3.55 at zero spool opening, in SI."""

    piston_area_m2: float = spec(2.8274e-3, "m^2", "Table 3.1 A_A (2827.4 mm^2)",
                                 "piston-side area", 0.0, low_open=True, mutable=("detector",))
    rod_area_m2: float = spec(2.1206e-3, "m^2", "Table 3.1 A_B (2120.6 mm^2)",
                              "rod-side area", 0.0, low_open=True, mutable=("detector",))
    mass_kg: float = spec(3.0, "kg", "Table 3.1 m_p", "piston mass", 0.0, low_open=True, mutable=("detector",))
    valve_flow_gain_m3_per_s_sqrt_pa: float = spec(
        22270e-9 / math.sqrt(1e6), "m^3/(s*V*sqrt(Pa))", "Table 3.1 K_v (22270 mm^3/(s V sqrt(MPa)))",
        "valve flow gain per unit command", 0.0, low_open=True, mutable=("detector",))
    valve_time_constant_s: float = spec(0.002, "s", "Table 3.1 T_v", "valve spool time constant",
                                        0.0, low_open=True, mutable=("detector",))
    volume_a0_m3: float = spec(325200e-9, "m^3", "Table 3.1 V_A0", "piston-side volume at mid stroke",
                               0.0, low_open=True, mutable=("detector",))
    volume_b0_m3: float = spec(243900e-9, "m^3", "Table 3.1 V_B0", "rod-side volume at mid stroke",
                               0.0, low_open=True, mutable=("detector",))
    viscous_friction_n_s_per_m: float = spec(6500.0, "N*s/m", "Table 3.1 b_p (6.5 N*s/mm)",
                                             "viscous friction", 0.0, mutable=("detector",))
    supply_pressure_pa: float = spec(12e6, "Pa", "Table 3.1 p_s", "supply pressure", 0.0, low_open=True,
                                     mutable=("detector",))
    bulk_modulus_pa: float = spec(1300e6, "Pa", "Table 3.1 beta", "oil bulk modulus", 0.0, low_open=True,
                                  mutable=("detector",))


# --- Chapter 5: observers (Sections 5.1.2, 5.1.3) ------------------------------
@dataclass
class ObserverParams:
    """Joint state + disturbance observer of the EHA.

    ``structure``: ``augmented`` places all five poles of the observer with the
    disturbance as a random-walk fifth state (project default: best conditioned);
    ``thesis`` is Sections 5.1.2-5.1.3 as printed: a 4-state Luenberger observer
    (poles ``state_poles_*``) fed back jointly with the auxiliary-variable
    disturbance observer of Eq. 5.18-5.19 (gain ``disturbance_gain_per_s``).
    """

    structure: str = spec("augmented", "-", "project choice (see README, Observer design)",
                          "observer structure", choices=("augmented", "thesis"), mutable=("detector",))
    state_poles_re: list = spec([-0.1, -400.0, -400.0, -3.0], "rad/s", "Eq. 5.13",
                                "real parts of the 4 state-observer poles (thesis structure)",
                                high=0.0, high_open=True, mutable=("detector",))
    state_poles_im: list = spec([0.0, 1646.9, -1646.9, 0.0], "rad/s", "Eq. 5.13",
                                "imaginary parts of the 4 state-observer poles (thesis structure)",
                                mutable=("detector",))
    disturbance_gain_per_s: float = spec(
        3000.0, "1/s", "chosen: Eq. 5.17-5.19 L_1, value not printed",
        "auxiliary-variable disturbance-observer gain L_1 (thesis structure)", 0.0, low_open=True,
        mutable=("detector",))
    augmented_poles_re: list = spec(
        [-30.0, -400.0, -400.0, -100.0, -60.0], "rad/s",
        "chosen: Eq. 5.13 hydraulic pair kept, slow poles moved (notes, observer structure)",
        "real parts of the 5 augmented-observer poles", high=0.0, high_open=True, mutable=("detector",))
    augmented_poles_im: list = spec([0.0, 1646.9, -1646.9, 0.0, 0.0], "rad/s",
                                    "chosen, with Eq. 5.13's pair",
                                    "imaginary parts of the 5 augmented-observer poles", mutable=("detector",))
    # --- pressure feedback (Section 5.1.3, Figs. 5.12-5.17) ---
    pressure_feedback: str = spec(
        "off", "-", "Section 5.1.3 (with / without pressure feedback); default off: thresholds are "
        "calibrated on the sensorless estimate",
        "off: sensorless observer only; auto: use eha/pressure_a|b while they arrive, sensorless otherwise; "
        "on: as auto, and their absence is a WARN", choices=("off", "auto", "on"), mutable=("detector",))
    pressure_poles_re: list = spec(
        [-100.0, -150.0, -200.0, -250.0], "rad/s", "chosen on the validation run: 45 N RMS error, rate noise "
        "1.9 kN/s std in a hold (README, pressure feedback)",
        "real parts of the 4 poles of the pressure-feedback observer", high=0.0, high_open=True, mutable=("detector",))
    pressure_poles_im: list = spec([0.0, 0.0, 0.0, 0.0], "rad/s", "chosen",
                                   "imaginary parts of the 4 poles of the pressure-feedback observer",
                                   mutable=("detector",))
    pressure_timeout_s: float = spec(0.1, "s", "chosen: 100 missed samples",
                                     "no pressure message for this long -> sensorless fallback (WARN)", 0.002, 60.0,
                                     mutable=("detector",))


# --- Section 5.1.1: the load simulator's observers ---------------------------------
@dataclass
class LoadSimObserverParams:
    """State + disturbance observer of the valve-controlled load simulator with pressure feedback
    (Sections 5.1.1, 5.1.3), from load_sim/position, valve_command and pressure_a|b.
    """

    enabled: bool = spec(False, "-", "project: Section 5.1.1 observer as an option of the detector",
                         "run it and publish load_sim/estimated_force")
    state_poles_re: list = spec([-5.0, -30.0, -30.0, -500.0], "rad/s", "Eq. 5.6",
                                "real parts of the 4 state-observer poles", high=0.0, high_open=True)
    state_poles_im: list = spec([0.0, 140.0, -140.0, 0.0], "rad/s", "Eq. 5.6",
                                "imaginary parts of the 4 state-observer poles")
    disturbance_pole_rad_per_s: float = spec(
        -100.0, "rad/s", "chosen: as the EHA's (README, pressure feedback)",
        "fifth pole, of the disturbance state", high=0.0, high_open=True)
    valve_full_scale_v: float = spec(10.0, "V", "bench choice (bench rig.valve_max_v); K_v of Table 3.1 is per V",
                                     "valve input at a normalised command of 1", 0.0, low_open=True)


# --- Section 5.1.4: residual evaluation and decision ------------------------------
@dataclass
class DetectionParams:
    """Residuals (Eq. 5.20-5.28) and the two-threshold decision with latch."""

    sample_time_s: float = spec(0.001, "s", "Section 4.4 (1 ms fixed step)",
                                "fixed observer and evaluation step", 1e-5, 0.1)
    rate_cutoff_hz: float = spec(
        20.0, "Hz", "chosen: the thesis filters nothing and calls the rate 'quite noisy' (Fig. 5.25)",
        "first-order low-pass cut-off applied to the disturbance before differencing",
        0.0, 500.0, low_open=True, mutable=("detector",))
    variance_window: int = spec(200, "samples", "Eq. 5.21 n (value not printed; chosen)",
                                "window of the disturbance-rate variance", 2, 1_000_000, mutable=("evaluator",))
    error_window: int = spec(200, "samples", "Eq. 5.24-5.25 moving average (length not printed; chosen)",
                             "window of the moving average of |reference - position|", 1, 1_000_000,
                             mutable=("evaluator",))
    variance_threshold_n2_per_s2: float = spec(
        5.6e8, "(N/s)^2", "Eq. 5.20 tau (not printed): 3x the max over the 12 free bench runs "
        "(Table 5.1 even cases at 4 kN + odd counterparts at 14 kN; README, Calibration)",
        "threshold on the variance of the disturbance rate", 0.0, low_open=True, mutable=("evaluator",))
    error_threshold_m: float = spec(
        9.8e-5, "m", "Eq. 5.25 tau_j (not printed): 1.25x the max over the same 12 free bench runs",
        "threshold on the moving average of |reference - position|", 0.0, low_open=True, mutable=("evaluator",))
    warmup_s: float = spec(0.5, "s", "chosen: observer transient after start-up",
                           "time after the first sample before a jam may be raised", 0.0, 60.0, mutable=("evaluator",))
    method: str = spec("stall_or_scaled", "-", "thesis: Sec. 5.1.4; the others: project; stall_or_scaled the "
                       "default (session 12): every flag of stall, the method shown on outside recordings, and on "
                       "held-out randomized runs 98.8 % detected against stall's 89.5 %, no false alarm either "
                       "(README, Detection methods)",
                       "thesis: variance of the disturbance rate AND moving average of |e|; flow: RMS of the "
                       "pump/rod flow mismatch AND moving average of |e|; stall: reference travel while the rod "
                       "stays put AND the drive pushing towards it; cusum: CUSUMs of the force change along the "
                       "demand's change; scaled: only cusum's scaled CUSUM (the force change in units of the "
                       "recent force variation); stall_or_scaled: stall, or cusum's scaled CUSUM alone (its pushes "
                       "less scaled_alone_stiffness_n_per_m's force for the rod's move)",
                       choices=("thesis", "flow", "stall", "cusum", "scaled", "stall_or_scaled"),
                       mutable=("detector", "evaluator"))
    flow_cutoff_hz: float = spec(10.0, "Hz", "chosen: above the 0.2-3 Hz demands, below quantization noise",
                                 "low-pass of both velocities in the flow mismatch", 0.0, 500.0, low_open=True,
                                 mutable=("detector",))
    flow_leak_time_constant_s: float = spec(
        1.0, "s", "chosen: loads change over seconds; the jam signature within 0.2 s",
        "high-pass time constant removing the leakage flow from the flow mismatch", 0.0, 600.0, low_open=True,
        mutable=("detector",))
    flow_window: int = spec(100, "samples", "chosen: 0.1 s", "window of the RMS flow mismatch", 1, 1_000_000,
                            mutable=("evaluator",))
    flow_threshold_m_per_s: float = spec(
        1.26e-2, "m/s", "1.25x the max over 40 free randomized bench runs (seeds 1000-1039; README)",
        "threshold on the RMS flow mismatch (method flow)", 0.0, low_open=True, mutable=("evaluator",))
    stall_lag_s: float = spec(0.03, "s", "chosen: >= the position loop's lag on the randomized bench "
                              "(gains 0.5-1.5x; README, Detection methods)",
                              "delay of the reference before it is compared with the rod (method stall)", 0.0, 1.0)
    stall_band_m: float = spec(20e-6, "m", "chosen: 2-4 encoder steps (Section 4.2: 5 um)",
                               "rod motion that counts as moving, beyond the follow ratio (method stall)", 0.0)
    stall_follow_ratio: float = spec(0.2, "1", "chosen: a free rod follows >= 0.6 of its demand below 3 Hz",
                                     "fraction of the reference travel the rod must follow to count as free "
                                     "(method stall)", 0.0, 1.0)
    stall_travel_threshold_m: float = spec(
        1e-4, "m", "chosen: above the ~65 um a rod sticks by friction on the randomized bench",
        "reference travel while the rod stays put that confirms a stall (method stall)", 0.0, low_open=True,
        mutable=("evaluator",))
    stall_force_window_s: float = spec(0.1, "s", "chosen: a lock builds kN within 0.1 s, a 2 kN 2 Hz load "
                                       "sine changes < 2.5 kN", "horizon of the push (method stall)", 0.001, 10.0)
    stall_push_threshold_n: float = spec(
        5000.0, "N", "chosen: 0 false alarms on 200 randomized free runs, seeds 0-199; held out: seeds "
        "1000-1199 and the worst-case search (README, Detection methods)",
        "increase of the disturbance towards the reference over the force window (method stall)",
        0.0, low_open=True, mutable=("evaluator",))
    push_stiffness_n_per_m: float = spec(
        0.0, "N/m", "chosen: 0 = off. 2e6 with every cusum threshold calibrated anew detects more on the development "
        "split (99.8 % against 99.5 %) and cuts false alarms under a drive making 0.8x its torque command (12 to 1 in "
        "100 free runs), but held out it missed one more friction lock (98.8 %) and its calibration tails turn "
        "heavier than exponential (self-check 0.15), so no rate can be stated (README, Drives and loads unlike "
        "the model)",
        "stiffness whose force for the rod's own move along the demand over a demand push's span is taken off the "
        "push (methods cusum, scaled): a force that the rod's motion explains, as a spring-like load's, or a drive "
        "unlike the model's while the rod moves, is no evidence of a lock, which is stiffer; set the cusum "
        "thresholds anew (eha-fdd calibrate) with it", 0.0)
    load_stiffness_n_per_m: float = spec(
        0.0, "N/m", "chosen: 0 = a load that does not depend on the rod's position; set it to the rig's spring rate "
        "(an aerodynamic hinge moment, a load simulator's programmed spring; eha-fdd calibrate estimates it from "
        "nominal recordings): on the bench's spring-like loads "
        "(0.5-3 kN/mm) with each run's own rate, false alarms in 100 free + 100 jammed runs fell from 13 to 6 "
        "(stall) and 71 to 8 (cusum) (README, Drives and loads unlike the model)",
        "stiffness of a spring-like load: its force change for the rod's move, k times the move, is taken off the "
        "disturbance before the stall monitor and the push scale (methods stall, cusum, scaled), so that the "
        "load's own rise is no evidence of a lock")
    load_lag_s: float = spec(
        0.0, "s", "chosen: 0 = the load's force follows the rod at once (a spring); a load simulator's force loop "
        "lags: on the bench's, 0.04 s left stall no false alarm (README, Drives and loads unlike the model)",
        "first-order lag of the spring-like load's force behind the rod's position", 0.0)
    cusum_demand_m: float = spec(
        5e-6, "m", "chosen: the encoder step (Section 4.2: 5 um)",
        "least move of the lagged reference over a demand push's span that gives it a sign (method cusum)",
        0.0)
    cusum_window_s: float = spec(
        0.1, "s", "chosen on the development split (jammed seeds 2000-2299) as method stall's force window; a free "
        "span since session 7: on jammed seeds 2000-2999 (879 detectable) no window 20 ms-0.5 s with a credible tail "
        "beat it beyond the bootstrap noise (README, Detection methods)",
        "horizon of the demand push: the force change along the demand's change over this span (method cusum)",
        0.001, 10.0)
    cusum_drift_n: float = spec(
        2000.0, "N", "chosen on the development split (jammed seeds 2000-2299) with every threshold from the 7000-run "
        "calibration below: 0.5-3.25 kN detect the same, 2 kN two fewer late than 2.5 kN (README, Detection "
        "methods); below the 2.35 kN a 2 kN 2 Hz load sine changes by in 0.1 s, so free excursions are many",
        "drift nu subtracted from the demand push before it is accumulated (method cusum)",
        0.0, mutable=("evaluator",))
    cusum_threshold_n_s: float = spec(
        402.3, "N*s", "eha-fdd calibrate's rule (studies.false_alarms: exponential tail on the larger half of the "
        "CUSUM excursions) on 7000 free randomized bench runs, seeds 10000-16999, cut to the held-out window 17-24 s "
        "(12.64 armed h; 5664 excursions, tail from 10.3 N*s, scale 28.6 N*s): one false alarm per 4000 h, a quarter "
        "of the 1000 h target's rate, the long, the short and the scaled CUSUM a quarter each (README, Detection "
        "methods)",
        "threshold h on the CUSUM of the demand push (method cusum; jam when it, the long, the short or the scaled "
        "CUSUM reaches its threshold); eha-fdd calibrate sets it from nominal recordings for four times a target mean "
        "time between false alarms", 0.0, low_open=True, mutable=("evaluator",))
    cusum_long_window_s: float = spec(
        0.4, "s", "chosen on the development split (windows 20 ms-0.5 s, drifts 0.5-10 kN): compliant locks "
        "(5e7-1e8 N/m) and friction locks slipping past breakaway build force several times slower than a rigid "
        "one; 0.3 s detects 2 fewer (README, Detection methods)",
        "horizon of the long demand push: the force change along the demand's change over this span (method cusum)",
        0.001, 10.0)
    cusum_long_drift_n: float = spec(
        4750.0, "N", "chosen on the development split: 3.5-5 kN detect the same, 4.75 kN the fewest late; "
        "below 3.5 kN free excursions raise h faster than the locks' evidence (README, Detection methods)",
        "drift nu subtracted from the long demand push before it is accumulated (method cusum)",
        0.0, mutable=("evaluator",))
    cusum_long_threshold_n_s: float = spec(
        352.9, "N*s", "as cusum_threshold_n_s, on the long CUSUM's excursions of the same runs (1367 in all; "
        "tail from 11.9 N*s, scale 27.8 N*s): one false alarm per 4000 h (README, Detection methods)",
        "threshold on the CUSUM of the long demand push (method cusum; ORed with the others); eha-fdd calibrate "
        "sets it as cusum_threshold_n_s", 0.0, low_open=True, mutable=("evaluator",))
    cusum_short_window_s: float = spec(
        0.04, "s", "chosen on the development split: a rigid lock builds kN within tens of ms (README, "
        "Detection methods)",
        "horizon of the short demand push: the force change along the demand's change over this span (method cusum)",
        0.001, 10.0)
    cusum_short_drift_n: float = spec(
        750.0, "N", "chosen on the development split: the only drift over 40 ms that detects all 266 (0.5 and 1 kN: "
        "265; README, Detection methods); a low drift with a high h, many free excursions and a fitted tail",
        "drift nu subtracted from the short demand push before it is accumulated (method cusum)",
        0.0, mutable=("evaluator",))
    cusum_short_threshold_n_s: float = spec(
        176.1, "N*s", "as cusum_threshold_n_s, on the short CUSUM's excursions of the same runs (12321 in all; "
        "tail from 3.7 N*s, scale 11.9 N*s): one false alarm per 4000 h (README, Detection methods)",
        "threshold on the CUSUM of the short demand push (method cusum; ORed with the others); eha-fdd calibrate "
        "sets it as cusum_threshold_n_s", 0.0, low_open=True, mutable=("evaluator",))
    cusum_scaled_window_s: float = spec(
        0.06, "s", "chosen on the development split (jammed seeds 2000-2999, 879 detectable; spans 30-100 ms, "
        "scale windows 1-2 s, floors 0.1-1.6 kN, drifts 0.5-4) among those whose nearest free run in the worst-case "
        "search stays below h: a lock slipping under a quiet load steps kN within tens of ms (README, Detection "
        "methods)",
        "horizon of the scaled demand push: the force change along the demand's change over this span, in units of "
        "its recent scale (method cusum)", 0.001, 10.0)
    cusum_scale_window_s: float = spec(
        1.0, "s", "chosen on the development split: 1 s and 2 s detect the same, 1 s the fewest late; long enough "
        "to hold a load sine's period (0.5-2 Hz)",
        "window of the RMS force change over the scaled push's span, delayed by that span, that scales it "
        "(method cusum)", 0.001, 60.0)
    cusum_scale_floor_n: float = spec(
        600.0, "N", "chosen on the development split: below 600 N a quiet stretch's small scale lets model errors "
        "at reversals make free excursions heavier than the exponential tail (self-check < 0.5, or a calibration "
        "run of its own reaching its threshold); 800 N and more detect later",
        "least scale of the scaled demand push (method cusum)", 0.0, low_open=True)
    cusum_scaled_drift: float = spec(
        1.25, "1", "chosen on the development split: 1.25-1.5 detect the same; at 1.5 over 40-60 ms the worst-case "
        "search finds free runs beyond h (a first step after a quiet hold, at the rig spread's corners)",
        "drift nu subtracted from the scaled demand push before it is accumulated, in scales (method cusum)",
        0.0, mutable=("evaluator",))
    cusum_scaled_threshold_s: float = spec(
        0.1479, "s", "as cusum_threshold_n_s, on the scaled CUSUM's excursions of the same runs (17150 in all; tail "
        "from 0.0063 s, scale 0.0096 s; the self-check 1.30, the largest at 0.78 of h): one false alarm per 4000 h "
        "(README, Detection methods)",
        "threshold on the CUSUM of the scaled demand push (method cusum; ORed with the others); eha-fdd calibrate "
        "sets it as cusum_threshold_n_s", 0.0, low_open=True, mutable=("evaluator",))
    scaled_alone_stiffness_n_per_m: float = spec(
        2e6, "N/m", "chosen on the development split and the free runs of 8 stress rigs (session 12; README, "
        "Detection methods): with it the OR adds 1 false alarm to stall's 48 in 800 free stress-rig runs (without "
        "it 36) and detects 99.3 % (without 99.4 %); 1e6 adds 6; held out 98.8 % (without 99.4 %)",
        "method stall_or_scaled: the push stiffness of its scaled CUSUM, in place of push_stiffness_n_per_m (whose "
        "default 0 keeps method cusum's stated rate): the force a spring-like load, or a drive unlike the model, "
        "gives for the rod's own move is no evidence", 0.0)

    @property
    def demand_push_stiffness_n_per_m(self) -> float:
        """The stiffness the demand pushes take off under this method [N/m]."""
        alone = self.method == "stall_or_scaled"
        return self.scaled_alone_stiffness_n_per_m if alone else self.push_stiffness_n_per_m


# the detection methods, as detection.method names them (the commands' --method choices)
METHODS = DetectionParams.__dataclass_fields__["method"].metadata["choices"]


@dataclass
class ServiceParams:
    """Live-service behaviour of the nodes (no effect on the numbers)."""

    stale_timeout_s: float = spec(0.5, "s", "chosen: 500 missed samples", "no input for this long -> STALE",
                                  0.01, 60.0, mutable=("detector", "evaluator"))
    status_period_s: float = spec(1.0, "s", "interface contract (jam at >= 1 Hz)",
                                  "period of /diagnostics and of the jam re-publication", 0.01, 1.0)
    pending_limit: int = spec(1000, "samples", "chosen: 1 s of 1 kHz input",
                              "incomplete samples kept while waiting for their other topics", 10, 1_000_000)
    max_gap_s: float = spec(0.05, "s", "chosen: 50 missing samples",
                            "a longer gap between samples restarts the observer and the windows", 0.002, 3600.0)
    reorder_window_s: float = spec(0.05, "s", "chosen: 50 samples; topics are delivered independently",
                                   "an incomplete sample is dropped once a complete one this much newer exists",
                                   0.0, 10.0)
    # --- how the node is spun (issue 6, benchmarks/live_pipeline.py compares them) ---
    executor: str = spec("events", "-", "benchmarks/live_pipeline.py (RESULTS.md): least CPU, lowest p99",
                         "rclpy executor of the node: single (SingleThreadedExecutor), multi "
                         "(MultiThreadedExecutor), events (rclpy.experimental.EventsExecutor)",
                         choices=("single", "multi", "events"))
    qos_depth: int = spec(1000, "messages", "chosen: 1 s of 1 kHz input survives a busy CPU",
                          "history depth of the 1 kHz signal topics the node subscribes and publishes "
                          "(qos_overrides set it per topic)", 1, 100_000)
    indicator_decimation: int = spec(10, "samples", "chosen: 100 Hz is enough to watch; 1 kHz cost the "
                                     "evaluator a publish per sample (issue 18)",
                                     "eha_fdd/indicators carries every this-many-th sample (viewing only)",
                                     1, 1_000_000)
    hardware_id: str = spec("", "-", "diagnostic_msgs/DiagnosticStatus hardware_id; the namespace by default, so "
                            "/left and /right report two actuators (config/diagnostic_analyzers.yaml)",
                            "hardware_id of the node's /diagnostics tasks; empty: the node's namespace without "
                            "the leading '/', or 'eha' in the root namespace")

    autostart: bool = spec(True, "-", "ROS 2 managed nodes (lifecycle); ros2 run, eha-fdd run and the demo "
                           "need no lifecycle manager", "configure and activate at start-up (a bad parameter "
                           "ends the process); false: wait unconfigured for a lifecycle manager "
                           "(lifecycle_msgs/srv/ChangeState)")

    def hardware(self, namespace: str) -> str:
        """The hardware_id to report for a node in ``namespace``."""
        return self.hardware_id or namespace.strip("/") or "eha"


@dataclass
class PlausibilityParams:
    """Physical bounds of the input samples: a sample beyond one is a sensor or transport fault,
    dropped and counted like a non-finite one (never fed to the observer).
    """

    position_limit_m: float = spec(0.2, "m", "Section 4.2: 200 mm total stroke",
                                   "bound on |position| and |position reference|", 0.0, low_open=True)
    speed_limit_rad_per_s: float = spec(
        1000.0, "rad/s", "chosen: ~9550 rpm, beyond any servo motor of the 1FK7083's size (Section 4.2)",
        "bound on |motor speed|", 0.0, low_open=True)
    torque_limit_n_m: float = spec(
        100.0, "N*m", "chosen: 3x the 31.8 N*m of 250 bar (transducer range, Section 4.2) on 8 cm^3/rev",
        "bound on |torque command|", 0.0, low_open=True)

    def bounds(self, parts: tuple[str, ...]) -> tuple[float, ...]:
        """The bounds in the order of ``parts`` (names: position, reference, speed, torque)."""
        by_part = {"position": self.position_limit_m, "reference": self.position_limit_m,
                   "speed": self.speed_limit_rad_per_s, "torque": self.torque_limit_n_m}
        return tuple(by_part[p] for p in parts)


@dataclass
class DetectorParams:
    """The whole detector: model, observer, evaluation, service."""

    eha: EhaParams = field(default_factory=EhaParams)
    observer: ObserverParams = field(default_factory=ObserverParams)
    detection: DetectionParams = field(default_factory=DetectionParams)
    service: ServiceParams = field(default_factory=ServiceParams)
    plausibility: PlausibilityParams = field(default_factory=PlausibilityParams)
    load_sim: LoadSimParams = field(default_factory=LoadSimParams)
    load_sim_observer: LoadSimObserverParams = field(default_factory=LoadSimObserverParams)
