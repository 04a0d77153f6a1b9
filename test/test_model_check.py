"""The model checks of ``eha-fdd calibrate``: which motor inertia, and which torque scale, explain recordings."""
from __future__ import annotations

import numpy as np
import pytest

from eha_fdd.app.calibrate import _model_check, _torque_check
from eha_fdd.bench.scenarios import random_scenario, with_
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.params import DetectorParams
from eha_fdd.studies.model_check import inertia_fit, torque_balance_fit


def _simulated(stress):
    runs = []
    for seed in (20000, 20001, 20002, 20003):      # a move, steps and sines among them
        scenario, rig = random_scenario(seed, False, stress=stress)
        runs.append(simulate(with_(scenario, end_s=24.0), rig))
    return runs


def _recordings(stress):
    return [(s["torque_n_m"], s["position_m"], s["speed_rad_per_s"], s["reference_m"],
             np.round(s["t"] * 1e9).astype(np.int64)) for s in _simulated(stress)]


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
