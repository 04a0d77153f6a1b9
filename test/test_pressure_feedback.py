"""Pressure feedback (Section 5.1.3) and the load simulator's observer (Section 5.1.1):
achieved poles, estimates against the bench's load cell, switching between the observers.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from eha_fdd.bench.scenarios import Scenario
from eha_fdd.bench.simulate import simulate
from eha_fdd.core.model import THESIS_EQ_5_3_A, THESIS_EQ_5_7_L, load_sim_model
from eha_fdd.core.observers import design_load_sim_observer, design_pressure_observer
from eha_fdd.core.params import DetectorParams, EhaParams, LoadSimObserverParams, LoadSimParams, ObserverParams
from eha_fdd.core.spec import ParameterError
from eha_fdd.core.pipeline import Detector, LoadSimEstimator, make_estimator

T = 1e-3
EQ_5_6 = np.array([-5.0, -30 + 140j, -30 - 140j, -500.0])


def sorted_poles(values) -> np.ndarray:
    return np.sort_complex(np.asarray(values, dtype=complex))


def test_pressure_observer_reaches_its_poles_exactly_discretised():
    p = ObserverParams()
    want = sorted_poles(np.array(p.pressure_poles_re) + 1j * np.array(p.pressure_poles_im))
    d = design_pressure_observer(EhaParams(), p, T)
    np.testing.assert_allclose(d.continuous_poles(), want, rtol=1e-9)
    np.testing.assert_allclose(d.discrete_poles(), sorted_poles(np.exp(want * T)), rtol=1e-9)
    # the force balance alone (Eq. 3.57) and a disturbance with a rate: F = A - L C
    e = EhaParams()
    a = np.zeros((4, 4))
    a[0, 1], a[1, 1], a[1, 2], a[2, 3] = 1, -e.viscous_friction_n_s_per_m / e.mass_kg, -1 / e.mass_kg, 1
    np.testing.assert_allclose(d.F, a - d.gain @ np.array([[1.0, 0, 0, 0]]), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(d.G[:, 0], [0, e.piston_area_m2 / e.mass_kg, 0, 0], rtol=1e-12)


def test_pressure_observer_rejects_unplaceable_or_unstable_poles():
    with pytest.raises(ParameterError, match="observer.pressure_poles"):
        design_pressure_observer(EhaParams(), ObserverParams(pressure_poles_re=[-60.0, -100.0, -150.0]), T)
    with pytest.raises(ParameterError, match="conjugate"):
        design_pressure_observer(EhaParams(), ObserverParams(pressure_poles_im=[0.0, 5.0, 0.0, 0.0]), T)


def test_load_sim_observer_reaches_eq_5_6_plus_the_disturbance_pole():
    p = LoadSimObserverParams()
    d = design_load_sim_observer(LoadSimParams(), p, T)
    want = sorted_poles(np.append(EQ_5_6, p.disturbance_pole_rad_per_s))
    np.testing.assert_allclose(d.continuous_poles(), want, rtol=1e-6)
    np.testing.assert_allclose(d.discrete_poles(), sorted_poles(np.exp(want * T)), rtol=1e-6)
    assert d.gain.shape == (5, 2)   # outputs: extension and measured load pressure


def test_printed_eq_5_7_gain_is_no_design_for_eq_5_6():
    # two columns, while Eq. 5.2 has one output row
    assert THESIS_EQ_5_7_L.shape == (4, 2)
    assert load_sim_model(LoadSimParams()).C.shape == (1, 4)
    # read as a two-output gain on the printed A, it barely moves the open-loop poles (Eq. 5.5)
    # and leaves one unstable: not Eq. 5.6, whichever second state it measures
    for second in (1, 2, 3):
        c = np.zeros((2, 4))
        c[0, 0] = c[1, second] = 1.0
        got = sorted_poles(np.linalg.eigvals(THESIS_EQ_5_3_A - THESIS_EQ_5_7_L @ c))
        assert np.max(got.real) > 0.01
        assert np.min(np.abs(got[:, None] - EQ_5_6[None, :]), axis=0).max() > 4.0


def test_thesis_joint_structure_is_unstable_for_the_load_simulator_in_si():
    """Why the load simulator's observer is augmented: the Eq. 5.6 state observer with the
    Eq. 5.18-5.19 disturbance observer (measured p_L) fed back, built independently here.
    """
    ls = LoadSimParams()
    m = load_sim_model(ls)
    from eha_fdd.core.observers import place_checked
    s = np.diag([1e-3, 1e-2, 1e7, 1.0])
    L = s @ place_checked(np.linalg.inv(s) @ m.A @ s, m.C @ s / 1e-3, EQ_5_6, "x") / 1e-3
    for l1, (re_min, re_max) in {1.0: (30, 50), 100.0: (350, 370), 3000.0: (1100, 1250)}.items():
        f = np.zeros((5, 5))
        f[:4, :4] = m.A - L @ m.C
        h = np.array([0, -l1 * ls.mass_kg, 0, 0, -1])
        f[:4] += m.B[:, :1] @ h[None, :]
        f[4] = [0, -l1 * l1 * ls.mass_kg + l1 * ls.viscous_friction_n_s_per_m, 0, 0, -l1]
        worst = np.max(np.linalg.eigvals(f).real)
        assert re_min < worst < re_max, (l1, worst)


# --- on the bench ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bench():
    """6 s at 100 mm: +8 kN, then a 2 kN 1 Hz sine on it, then -6 kN with 1 kN at 2 Hz."""
    sc = Scenario(name="pf-test", reference="hold", position_m=0.1, start_s=0.0, end_s=6.0, seed=3,
                  load_pieces=((0.5, 8e3, 0.0, 0.0), (2.0, 8e3, 2e3, 1.0), (4.0, -6e3, 1e3, 2.0)))
    return simulate(sc)


def disturbance(sig, mode: str, pressures=True, upto=None):
    det = DetectorParams()
    est = make_estimator(det.eha, dataclasses.replace(det.observer, pressure_feedback=mode), det.detection)
    out, fed = [], []
    for k, row in enumerate(zip(sig["torque_n_m"], sig["position_m"], sig["speed_rad_per_s"],
                                sig["reference_m"], sig["pressure_a_pa"], sig["pressure_b_pa"])):
        use = pressures and (upto is None or k < upto)
        out.append(est.step(*row[:4], *(row[4:] if use else (None, None))).disturbance_n)
        fed.append(est.pressure_feedback)
    return np.array(out), np.array(fed)


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def test_pressure_feedback_estimate_is_closer_to_the_load_cell(bench):
    settled = bench["t"] >= 1.0
    truth = bench["true_load_force_n"][settled]
    sensorless, fed_off = disturbance(bench, "off")
    with_pressure, fed_on = disturbance(bench, "auto")
    assert not fed_off.any() and fed_on.all()
    err_off, err_on = rms(sensorless[settled] - truth), rms(with_pressure[settled] - truth)
    # measured: sensorless 2.86 kN (model bias of the single-chamber torque balance), with pressure 56 N
    assert err_on < 200.0
    assert err_on < 0.1 * err_off


def test_load_sim_observer_tracks_the_load_cell(bench):
    p = DetectorParams()
    est = LoadSimEstimator.from_params(p.load_sim, p.load_sim_observer, T)
    f = np.array([est.step(*row) for row in zip(bench["valve_command"], bench["load_sim_position_m"],
                                                bench["load_sim_pressure_a_pa"], bench["load_sim_pressure_b_pa"])])
    settled = bench["t"] >= 1.0
    assert rms(f[settled] - bench["true_load_force_n"][settled]) < 300.0   # measured 0.19 kN


def test_switching_observers_moves_the_estimate_by_no_step(bench):
    """Pressures lost at 3 s: the sensorless observer takes over from the pressure estimate and
    drifts to its own (biased) equilibrium; a restart at that equilibrium would jump by the bias.
    """
    k = 3000
    d, fed = disturbance(bench, "auto", upto=k)
    assert fed[:k].all() and not fed[k:].any()
    bias = abs(disturbance(bench, "off")[0][k] - d[k - 1])
    assert bias > 1500.0   # 1.8 kN at +8 kN
    assert abs(d[k] - d[k - 1]) < 50.0   # the hand-over sample (14 N)
    # the fast hydraulic modes then see the pump's torque balance: a 1-ms kick, not the bias
    assert np.abs(np.diff(d[k - 1:k + 50])).max() < 0.1 * bias   # 28 N
    # and back: pressures from the start again after a sensorless stretch
    det = DetectorParams()
    est = make_estimator(det.eha, dataclasses.replace(det.observer, pressure_feedback="on"), det.detection)
    rows = list(zip(bench["torque_n_m"], bench["position_m"], bench["speed_rad_per_s"], bench["reference_m"],
                    bench["pressure_a_pa"], bench["pressure_b_pa"]))
    before = [est.step(*r[:4]).disturbance_n for r in rows[:k]]
    first = est.step(*rows[k]).disturbance_n
    assert est.pressure_feedback
    assert abs(first - before[-1]) < 50.0


def test_detector_batch_uses_pressures_where_present_and_off_ignores_them(bench):
    n = len(bench["t"])
    pa, pb = bench["pressure_a_pa"].copy(), bench["pressure_b_pa"].copy()
    pa[n // 2:] = np.nan
    args = (bench["torque_n_m"], bench["position_m"], bench["speed_rad_per_s"], bench["reference_m"])
    on = dataclasses.replace(DetectorParams(), observer=ObserverParams(pressure_feedback="auto"))
    out = Detector(on).run(*args, pressure_a_pa=pa, pressure_b_pa=pb)
    assert out["pressure_feedback"][: n // 2].all() and not out["pressure_feedback"][n // 2:].any()
    # step() and run() agree bit for bit with pressures too
    det = Detector(on)
    steps = [det.step(*r).estimate.disturbance_n for r in zip(*args, pa, pb)]
    np.testing.assert_array_equal(out["disturbance_n"], steps)
    off = Detector(DetectorParams()).run(*args, pressure_a_pa=pa, pressure_b_pa=pb)
    assert not off["pressure_feedback"].any()
    np.testing.assert_array_equal(off["disturbance_n"], Detector(DetectorParams()).run(*args)["disturbance_n"])


# --- replay of a recording with the pressure topics -----------------------------------------
def test_replay_uses_recorded_pressures_when_allowed(bench, tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    from eha_fdd.io.replay import replay_whole as _replay
    from eha_fdd.io.recordings import read_pressures, write_recording

    bag = write_recording(tmp_path / "with", bench)
    auto = dataclasses.replace(DetectorParams(), observer=ObserverParams(pressure_feedback="auto"))
    s, out = _replay(bag, auto)
    assert out["pressure_feedback"].all()
    settled = s.stamp_s >= 1.0
    err = out["disturbance_n"][settled] - s.load_force_n[settled]
    assert rms(err) < 200.0
    _, off = _replay(bag, DetectorParams())
    assert not off["pressure_feedback"].any()
    bare = write_recording(tmp_path / "bare", bench, with_optional=False)
    assert read_pressures(bare, s.stamp_ns) is None
    assert not _replay(bare, auto)[1]["pressure_feedback"].any()
    # the command line: same contract JSON, the parameter file switching the mode
    params = tmp_path / "pf.yaml"
    params.write_text("/**:\n  ros__parameters:\n    observer:\n      pressure_feedback: auto\n")
    script = Path(sys.executable).parent / "eha-fdd"
    cmd = [str(script)] if script.is_file() else [sys.executable, "-m", "eha_fdd.app.cli"]
    proc = subprocess.run(cmd + ["replay", str(bag), "--json", "--params-file", str(params)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    verdict = json.loads(proc.stdout)
    assert set(verdict) == {"jam", "jam_stamp", "samples", "dropped", "duration_s"}
    assert verdict["samples"] == len(bench["t"]) and verdict["jam"] is False


def test_validation_tables_compare_the_observers(bench):
    """The pieces of ``eha-fdd validate-observers`` (whose 48 s run is too long for the suite)."""
    from eha_fdd.studies.validation import _markdown, error_table, run_observers, shuttle_table

    est = run_observers(DetectorParams(), bench)
    rows = {(r["signal"], r["mode"]): r for r in error_table(bench["t"], est, settled_s=1.0)}
    assert set(rows) == {("position_m", "sensorless"), ("position_m", "pressure"), ("velocity_m_per_s", "sensorless"),
                         ("velocity_m_per_s", "pressure"), ("load_pressure_pa", "sensorless"),
                         ("motor_speed_rad_per_s", "sensorless"), ("disturbance_n", "sensorless"),
                         ("disturbance_n", "pressure"), ("disturbance_n", "load_sim"), ("rate_n_per_s", "sensorless"),
                         ("rate_n_per_s", "pressure"), ("rate_n_per_s", "load_sim")}
    assert rows["disturbance_n", "pressure"]["rms"] < 0.1 * rows["disturbance_n", "sensorless"]["rms"]
    assert rows["position_m", "sensorless"]["rms"] < 1e-4 and rows["velocity_m_per_s", "pressure"]["rms"] < 0.02
    shuttle = shuttle_table(bench["t"], est, settled_s=1.0)
    assert sum(r["samples"] for r in shuttle) == int(np.sum(bench["t"] >= 1.0))
    text = _markdown(list(rows.values()), shuttle)
    assert "| disturbance_n | pressure |" in text and "kN" in text
