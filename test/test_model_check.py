"""The model checks of ``eha-fdd calibrate``: the motor inertia, the torque scale, a load's spring rate."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from eha_fdd.app.calibrate import _load_check, _model_check, _torque_check
from eha_fdd.bench.scenarios import random_scenario, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.params import DetectorParams
from eha_fdd.studies.model_check import inertia_fit, load_spring_fit, torque_balance_fit


def _simulated(stress, spring_n_per_m=0.0):
    runs = []
    for seed in (20000, 20001, 20002, 20003):      # a move, steps and sines among them
        scenario, rig = random_scenario(seed, False, stress=stress)
        runs.append(simulate(replace(with_(scenario, end_s=24.0), load_spring_n_per_m=spring_n_per_m), rig))
    return runs


def _recordings(stress, spring_n_per_m=0.0):
    return [(s["torque_n_m"], s["position_m"], s["speed_rad_per_s"], s["reference_m"],
             np.round(s["t"] * 1e9).astype(np.int64)) for s in _simulated(stress, spring_n_per_m)]


@pytest.mark.parametrize("stress, expected", [(None, 1.0), ("motor-inertia-2x", 2.0), ("drive-torque-0.8x", 1.25)])
def test_inertia_fit_finds_the_drives_own_inertia(stress, expected):
    """Free runs of the bench's spread: the model's own inertia; of a drive of twice it: twice; of a drive making
    0.8x its command: 1/0.8 (what the torque command then looks like it moves). And the fit explains the runs
    better than the model where it is off.
    """
    factor, least, own = inertia_fit(DetectorParams(), _recordings(stress))
    assert factor == pytest.approx(expected, rel=0.1)
    assert least <= own
    if stress == "motor-inertia-2x":
        assert own > 2 * least


def test_model_check_line_warns_outside_its_band():
    det = DetectorParams()
    j = det.eha.motor_inertia_kg_m2
    assert _model_check(det, 1.02, 300.0, 303.0).startswith("model check: ")
    warn = _model_check(det, 2.02, 307.0, 1109.0)
    assert warn.startswith("WARNING: model check:") and f"{2.02 * j:.4g} kg*m^2" in warn and "\n" not in warn
    assert "too short" in _model_check(det, float("nan"), float("nan"), float("nan"))


@pytest.mark.parametrize("stress, gain, inertia", [(None, 1.0, 1.0), ("motor-inertia-2x", 1.0, 2.0),
                                                   ("drive-torque-0.8x", 0.8, 1.0)])
def test_torque_balance_tells_a_torque_scale_from_an_inertia(stress, gain, inertia):
    """With the chamber pressures the two are apart: a drive making 0.8x its command is 0.8x, not 1.25x the
    inertia; twice the inertia is twice the inertia at the drive's own torque scale. A recording without
    pressures, or with a sample lacking one, is not used.
    """
    det = DetectorParams()
    runs = [(s["torque_n_m"], s["speed_rad_per_s"], s["pressure_a_pa"], s["pressure_b_pa"]) for s in _simulated(stress)]
    g, j = torque_balance_fit(det.eha, runs, 1e-3)
    assert g == pytest.approx(gain, rel=0.02)
    assert j == pytest.approx(inertia * det.eha.motor_inertia_kg_m2, rel=0.05)
    offset = [(u, w, pa + 3e5, pb) for u, w, pa, pb in runs]      # a transducer 0.3 MPa off: fitted, not a scale
    assert torque_balance_fit(det.eha, offset, 1e-3)[0] == pytest.approx(g, rel=1e-3)
    torque, speed, pa, pb = runs[0]
    gap = np.array(pa, dtype=float)
    gap[100] = np.nan
    assert all(np.isnan(torque_balance_fit(det.eha, [(torque, speed, None, None), (torque, speed, gap, pb)], 1e-3)))


def test_torque_check_line_warns_outside_its_band():
    det = DetectorParams()
    j = det.eha.motor_inertia_kg_m2
    assert _torque_check(det, 1.01, 1.02 * j).startswith("torque check: ")
    warn = _torque_check(det, 0.79, j)
    assert warn.startswith("WARNING: torque check:") and "eha.torque_gain = 0.79" in warn and "\n" not in warn
    assert _torque_check(det, 1.0, 1.4 * j).startswith("torque check: ")    # the inertia is the model check's
    assert "no chamber pressures" in _torque_check(det, float("nan"), float("nan"))


def test_load_spring_fit_finds_a_rigs_spring_rate_and_none_without():
    """Four free runs of one rig: with a 2 kN/mm spring-like load the fit is near it and the line warns; without
    one it is near 0 and does not; set to the rate, it no longer warns. Runs that hardly move are not used.
    """
    det = DetectorParams()
    sprung, used = load_spring_fit(det, _recordings(None, 2e6))
    assert used >= 3 and 0.6 * 2e6 <= sprung <= 1.4 * 2e6
    assert _load_check(det, sprung, used).startswith("WARNING: load check:")
    set_ = replace(det, detection=replace(det.detection, load_stiffness_n_per_m=2e6))
    assert _load_check(set_, sprung, used).startswith("load check: ")
    free, used = load_spring_fit(det, _recordings(None))
    assert abs(free) < 3e5 and _load_check(det, free, used).startswith("load check: ")
    torque, position, speed, reference, stamps = _recordings(None)[0]
    held = (torque, np.full_like(position, position[0]), speed, reference, stamps)
    assert np.isnan(load_spring_fit(det, [held])[0])
    assert "not checked" in _load_check(det, float("nan"), 0)
    # one recording's fit spreads wider: 0.8 kN/mm warns from two, not from one
    assert _load_check(det, 0.8e6, 2).startswith("WARNING: ") and _load_check(det, 0.8e6, 1).startswith("load check")
