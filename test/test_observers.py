"""Observer design (Sections 5.1.2-5.1.3) and its performance on the linear plant.

Figures measured with the default parameters (1 ms, closed loop of conftest.simulate), which the
tests below pin:

  14 kN step, settling into +-2 %   : augmented 0.141 s, thesis 0.135 s
              settling into +-0.5 % : augmented 0.188 s, thesis 2.46 s (slow joint mode)
  2 kN 1 Hz sinusoid                : augmented amplitude -2.3 %, lag 14.9 deg
                                      thesis    amplitude -2.0 %, lag 13.7 deg
  noise (1 um quantum + 0.3 um gaussian on position, 0.05 rad/s on speed), error over the
  last 5 s of 11 s at 14 kN:          augmented mean 0.04 N, std 2.1 N
                                      thesis    mean -9.1 N, std 10.8 N
  The observer error dynamics do not depend on the controller (exact model), so these figures
  hold for any input; the thesis structure also overshoots the step by 223 N (1.6 %).
"""
from __future__ import annotations

import control
import numpy as np
import pytest

from eha_fdd.core.model import THESIS_EQ_5_10_A, THESIS_EQ_5_14_L, eha_model
from eha_fdd.core.observers import design_observer
from eha_fdd.core.params import EhaParams, ObserverParams
from eha_fdd.core.spec import ParameterError

T = 1e-3
STRUCTURES = ("augmented", "thesis")
EQ_5_13 = np.array([-0.1, -400 + 1646.9j, -400 - 1646.9j, -3.0])
C_EHA = np.array([[1.0, 0, 0, 0], [0, 0, 0, 1.0]])
F_STEP = 14e3


def design(structure="augmented", **kw):
    return design_observer(EhaParams(), ObserverParams(structure=structure, **kw), T)


def match(got, want, rtol):
    """Every wanted eigenvalue has a distinct got eigenvalue within rtol (relative to |want|)."""
    got, want = list(np.asarray(got, complex)), list(np.asarray(want, complex))
    assert len(got) == len(want)
    for w in want:
        k = int(np.argmin([abs(g - w) for g in got]))
        assert abs(got[k] - w) <= rtol * max(abs(w), 1.0), (got[k], w)
        got.pop(k)


# --- pole placement and discretisation ---------------------------------------------------
def test_augmented_design_reaches_the_requested_poles():
    p = ObserverParams()
    assert p.structure == "augmented"
    want = np.array(p.augmented_poles_re) + 1j * np.array(p.augmented_poles_im)
    d = design()
    match(d.continuous_poles(), want, 1e-6)
    # the structure: F = [[A, b_d], [0, 0]] - L [C, 0], G = [[b_u, L], [0, L_d]]
    m = eha_model(EhaParams())
    aa = np.zeros((5, 5))
    aa[:4, :4], aa[:4, 4] = m.A, m.B[:, 1]
    ca = np.hstack([m.C, np.zeros((2, 1))])
    np.testing.assert_allclose(d.F, aa - d.gain @ ca, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(d.G[:4, 0], m.B[:, 0])
    assert d.G[4, 0] == 0.0
    np.testing.assert_array_equal(d.G[:, 1:], d.gain)
    np.testing.assert_array_equal(d.h, [0, 0, 0, 0, 1])


def test_thesis_state_observer_reaches_eq_5_13_and_joint_observer_is_eq_5_18_5_19():
    d = design("thesis")
    m = eha_model(EhaParams())
    L = d.gain
    assert L.shape == (4, 2)
    match(np.linalg.eigvals(m.A - L @ m.C), EQ_5_13, 1e-6)
    # Independent form of the joint observer in [x_hat, d_hat]: the auxiliary-variable
    # observer d_hat' = L1 (A_p p_hat - b v_hat - m v_hat' - d_hat) with v_hat' from the state
    # observer reduces to d_hat' = -L1 m L[1,:] (y - C x_hat).
    l1, mass = ObserverParams().disturbance_gain_per_s, EhaParams().mass_kg
    f = np.zeros((5, 5))
    f[:4, :4] = m.A - L @ m.C
    f[:4, 4] = m.B[:, 1]
    f[4, :4] = l1 * mass * L[1] @ m.C
    g = np.zeros((5, 3))
    g[:4, 0], g[:4, 1:] = m.B[:, 0], L
    g[4, 1:] = -l1 * mass * L[1]
    match(d.continuous_poles(), np.linalg.eigvals(f), 1e-6)
    # same input -> disturbance transfer at DC (continuous: -h F^-1 G)
    dc_mine = -np.array([0, 0, 0, 0, 1.0]) @ np.linalg.solve(f, g)
    # atol on the gains' scale (N per N*m and rad/s: ~2e4): the position gain is 0 up to the rounding of
    # a solve through the -0.1 rad/s pole (seen -5.8e-6 with numpy 2.4 / OpenBLAS on this machine)
    np.testing.assert_allclose(d.dc_gain_to_disturbance(), dc_mine, rtol=1e-6, atol=1e-9 * np.abs(dc_mine).max())
    # the slow poles of Eq. 5.13 survive into the joint observer
    match(d.continuous_poles(), [-386.27 + 1643.73j, -386.27 - 1643.73j, -27.446, -2.1497, -0.96547],
          1e-4)


@pytest.mark.parametrize("structure", STRUCTURES)
def test_discretisation_is_exact_zoh(structure):
    d = design(structure)
    lam = d.continuous_poles()
    match(d.discrete_poles(), np.exp(lam * T), 1e-9)
    assert np.abs(d.discrete_poles()).max() < 1.0
    # ZOH: the discrete DC gain equals the continuous one (-h F^-1 G) exactly
    dc_c = -d.h @ np.linalg.solve(d.F, d.G)
    np.testing.assert_allclose(d.dc_gain_to_disturbance(), dc_c, rtol=1e-7, atol=1e-9 * np.abs(dc_c).max())
    # and gamma = integral of expm(F s) ds G, i.e. F^-1 (phi - I) G
    np.testing.assert_allclose(d.gamma, np.linalg.solve(d.F, (d.phi - np.eye(5)) @ d.G),
                               rtol=1e-6, atol=1e-12 * np.abs(d.gamma).max())


@pytest.mark.parametrize("structure", STRUCTURES)
def test_forward_euler_would_be_unstable(structure):
    """Why the core discretises exactly: |1 + lambda T| = 1.75 for -400 + 1646.9j at 1 ms."""
    d = design(structure)
    rho = np.abs(np.linalg.eigvals(np.eye(5) + d.F * T)).max()
    assert rho > 1.7
    assert abs(1 + (-400 + 1646.9j) * T) == pytest.approx(1.7528, rel=1e-4)


def test_printed_gain_does_not_place_eq_5_13():
    got = np.linalg.eigvals(THESIS_EQ_5_10_A - THESIS_EQ_5_14_L @ C_EHA)
    match(got, [-274.84 + 1706.54j, -274.84 - 1706.54j, -159.97, -15.811], 1e-4)
    assert np.all(got.real < 0)                      # stable, but not the design:
    assert min(abs(g - (-0.1)) for g in got) > 10    # neither slow pole is there
    assert min(abs(g - (-3.0)) for g in got) > 10


def test_place_on_printed_matrix_reaches_eq_5_13():
    L = control.place(THESIS_EQ_5_10_A.T, C_EHA.T, EQ_5_13).T
    match(np.linalg.eigvals(THESIS_EQ_5_10_A - L @ C_EHA), EQ_5_13, 1e-6)
    assert not np.allclose(L, THESIS_EQ_5_14_L, rtol=0.5)


def test_thesis_joint_observer_keeps_slow_mode_and_large_speed_gain():
    d = design("thesis")
    assert np.abs(d.discrete_poles()).max() >= 0.998      # time constant ~1 s at 1 ms
    dc = d.dc_gain_to_disturbance()
    assert dc[2] > 5e3                                    # N per rad/s of measured speed
    assert dc[2] == pytest.approx(17110, rel=0.01)


def test_augmented_observer_speed_gain_is_small():
    d = design()
    dc = d.dc_gain_to_disturbance()
    assert abs(dc[2]) < 200.0
    assert dc[2] == pytest.approx(-74.51, rel=0.01)
    assert np.abs(d.discrete_poles()).max() == pytest.approx(np.exp(-30 * T), rel=1e-9)


@pytest.mark.parametrize("structure", STRUCTURES)
def test_dc_gains_are_physical(structure):
    """Static torque u maps to A_p u / D_p of load (2220.6 N per N*m); position does not."""
    dc = design(structure).dc_gain_to_disturbance()
    p = EhaParams()
    assert dc[0] == pytest.approx(p.piston_area_m2 / p.pump_displacement_m3_per_rad, rel=1e-6)
    assert abs(dc[1]) < 1e-3                               # N per m: integrator is observable


@pytest.mark.parametrize("structure", STRUCTURES)
def test_initial_state_is_an_equilibrium_under_load(structure):
    d = design(structure)
    p = EhaParams()
    u = p.pump_displacement_m3_per_rad * F_STEP / p.piston_area_m2
    w = np.array([u, 0.05, 0.0])
    z = d.initial_state(*w)
    assert d.h @ z == pytest.approx(F_STEP, rel=1e-12)
    assert z[2] == pytest.approx(F_STEP / p.piston_area_m2, rel=1e-12)
    np.testing.assert_allclose(d.phi @ z + d.gamma @ w, z, rtol=1e-9, atol=1e-12)


# --- invalid designs --------------------------------------------------------------------
@pytest.mark.parametrize("kw, name", [
    (dict(augmented_poles_re=[30.0, -400, -400, -100, -60]), "observer.augmented_poles_re"),
    (dict(augmented_poles_re=[0.0, -400, -400, -100, -60]), "observer.augmented_poles_re"),
    (dict(augmented_poles_re=[-30.0, -400, -400, -100]), "observer.augmented_poles"),
    (dict(augmented_poles_im=[0.0, 1646.9, 1646.9, 0, 0]), "observer.augmented_poles_im"),
    (dict(augmented_poles_im=[5.0, 1646.9, -1646.9, 0, 0]), "observer.augmented_poles_im"),
    (dict(augmented_poles_re=[-30.0] * 5, augmented_poles_im=[0.0] * 5), "observer.augmented_poles"),
    (dict(structure="thesis", state_poles_re=[1.0, -400, -400, -3]), "observer.state_poles_re"),
    (dict(structure="thesis", state_poles_re=[-0.1, -400, -400, -3, -5],
          state_poles_im=[0.0, 1646.9, -1646.9, 0, 0]), "observer.state_poles"),
    (dict(structure="thesis", state_poles_im=[0.0, 1646.9, 1646.9, 0]), "observer.state_poles_im"),
    # notes: moving both slow poles to -100/-300 makes the joint observer unstable for any L1
    (dict(structure="thesis", state_poles_re=[-100.0, -400, -400, -300]), "observer.structure"),
])
def test_invalid_designs_raise_parameter_error(kw, name):
    with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
        design(**kw)


# --- performance on the linear plant -----------------------------------------------------
@pytest.fixture(scope="module")
def step_run(sim):
    return sim.simulate(lambda t: F_STEP * (t >= 0.5), 12.0)


@pytest.fixture(scope="module")
def sine_run(sim):
    return sim.simulate(lambda t: 2e3 * np.sin(2 * np.pi * 1.0 * t), 6.0)


@pytest.fixture(scope="module")
def noise_run(sim):
    return sim.simulate(lambda t: F_STEP * (t >= 0.5), 11.0,
                        position_noise=(1e-6, 0.3e-6), speed_noise=0.05, seed=1)


# (2 % settling, 0.5 % settling) in s, measured; pinned to +-15 %
SETTLING = {"augmented": (0.141, 0.188), "thesis": (0.135, 2.46)}


@pytest.mark.parametrize("structure", STRUCTURES)
def test_step_load_settling_time(sim, step_run, structure):
    d_hat = sim.estimate(design(structure), step_run)
    assert np.all(d_hat[step_run.t < 0.5] == 0.0)        # nothing before the load
    ts2 = sim.settling_time(step_run.t, d_hat, F_STEP, 0.5, 0.02)
    ts05 = sim.settling_time(step_run.t, d_hat, F_STEP, 0.5, 0.005)
    want2, want05 = SETTLING[structure]
    assert ts2 == pytest.approx(want2, rel=0.15)
    assert ts05 == pytest.approx(want05, rel=0.15)
    assert abs(d_hat[-1] - F_STEP) < 1.0                  # converges exactly on the model
    if structure == "augmented":
        assert ts2 < 0.2 and ts05 < 0.25
    else:
        assert ts05 > 2.0                                 # the slow joint mode shows here


def fit_sine(t, y, f):
    m = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)])
    a, b, offset = np.linalg.lstsq(m, y, rcond=None)[0]
    return np.hypot(a, b), np.degrees(np.arctan2(b, a)), offset


# (amplitude ratio - 1, phase lag deg), measured
SINE = {"augmented": (-0.0229, 14.85), "thesis": (-0.0204, 13.66)}


@pytest.mark.parametrize("structure", STRUCTURES)
def test_sinusoidal_load_amplitude_and_phase(sim, sine_run, structure):
    r = sine_run
    d_hat = sim.estimate(design(structure), r)
    keep = r.t >= 2.0                                     # 4 whole periods after the transient
    amp_true, ph_true, _ = fit_sine(r.t[keep], r.disturbance_n[keep], 1.0)
    amp, ph, offset = fit_sine(r.t[keep], d_hat[keep], 1.0)
    assert amp_true == pytest.approx(2e3, rel=1e-9)
    amp_err, lag = amp / amp_true - 1.0, ph_true - ph
    assert abs(amp_err) < 0.05 and 0.0 < lag < 20.0
    want_err, want_lag = SINE[structure]
    assert amp_err == pytest.approx(want_err, abs=0.005)
    assert lag == pytest.approx(want_lag, abs=1.0)
    assert abs(offset) < 5.0


@pytest.mark.parametrize("structure", STRUCTURES)
def test_measurement_noise_does_not_bias_the_estimate(sim, noise_run, structure):
    r = noise_run
    assert np.all(np.abs(r.position_m / 1e-6 - np.round(r.position_m / 1e-6)) < 1e-6)  # quantised
    d_hat = sim.estimate(design(structure), r)
    keep = r.t >= 6.0                                     # the last 5 s, transients gone
    err = d_hat[keep] - r.disturbance_n[keep]
    assert abs(err.mean()) < 0.01 * F_STEP
    if structure == "augmented":
        assert abs(err.mean()) < 2.0 and err.std() < 10.0
    else:  # 17 kN per rad/s of speed gain: unbiased, but ~5x noisier (measured std 10.8 N)
        assert 5.0 < err.std() < 50.0


def test_designs_from_the_disk_cache_are_the_computed_ones(tmp_path, monkeypatch):
    """``_stored``: a cold cache is filled, a warm one gives the same arrays bit for bit, and a
    damaged, unusable or switched-off cache only means computing again.
    """
    from eha_fdd.core import observers

    def fresh(structure):   # past the per-process memo, to reach the cache
        return observers.design_observer.__wrapped__(EhaParams(), ObserverParams(structure=structure), 1e-3)

    monkeypatch.setenv(observers.CACHE_ENV, "")
    computed = {s: fresh(s) for s in ("thesis", "augmented")}
    cache = tmp_path / "cache"
    monkeypatch.setenv(observers.CACHE_ENV, str(cache))
    for _ in ("cold", "warm"):
        for s, want in computed.items():
            got = fresh(s)
            for name in ("phi", "gamma", "gain", "F", "G"):
                np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
    stored = sorted(cache.glob("*.npy"))
    assert len(stored) == 4 and not list(cache.glob("*.tmp"))   # gain and expm per structure
    for f in stored:
        f.write_bytes(b"not an array")
    np.testing.assert_array_equal(fresh("thesis").phi, computed["thesis"].phi)
    unusable = tmp_path / "a-file"
    unusable.write_text("")
    monkeypatch.setenv(observers.CACHE_ENV, str(unusable))   # neither readable nor writable as a directory
    np.testing.assert_array_equal(fresh("augmented").gamma, computed["augmented"].gamma)


def test_an_unplaceable_design_is_not_cached(tmp_path, monkeypatch):
    from eha_fdd.core import observers

    monkeypatch.setenv(observers.CACHE_ENV, str(tmp_path))
    bad = ObserverParams(augmented_poles_re=[-30.0] * 5, augmented_poles_im=[0.0] * 5)   # 5-fold, 2 outputs
    for _ in range(2):
        with pytest.raises(ParameterError, match="observer.augmented_poles"):
            observers.design_observer.__wrapped__(EhaParams(), bad, 1e-3)
    assert not list(tmp_path.glob("place_poles*"))
