"""Joint state + disturbance observer of the EHA (Sections 5.1.2-5.1.3).

Both selectable structures reduce to one 5-state linear observer

    z' = F z + G w,   w = [torque command u_M, measured position, measured motor speed]
    x_hat = z[:4],    d_hat = h . z

discretised once for the fixed step. ``thesis`` is the printed method: a
Luenberger observer with gain L (Eq. 5.13 poles, ``place_checked``) fed with the
disturbance estimate of the auxiliary-variable observer (Eq. 5.18-5.19), z = [x_hat, zeta].
Substituting Eq. 5.18 into 5.19 gives d_hat' = -L_1 m L[1, :] (y - C x_hat): the
joint observer is an augmented observer whose disturbance gain is forced to be
proportional to the velocity row of L -- which is why its slow modes survive.
``augmented`` drops that constraint: disturbance as a random-walk fifth state and
all five poles placed together, z = [x_hat, d_hat].

Discretisation is exact zero-order hold of the whole observer (inputs held over
the step), so the discrete error dynamics are exactly expm((A - L C) T): forward
Euler is unstable at these pole magnitudes (|1 + lambda T| = 1.75 for -400+1647j at 1 ms).

Gains are placed by ``scipy.signal.place_poles`` (method YT: what ``control.place`` wraps, called
directly because importing python-control costs a fresh process ~0.5 s of CPU), and each design
is kept per process by its parameters (``_kept``): a screening worker or a Monte-Carlo study
builds thousands of detectors from a few parameter sets. The two scipy results a design needs
(the placed gain, the ZOH matrix exponential) are also kept on disk by their exact inputs
(``_stored``, in ``cache_dir()``): importing scipy.signal and scipy.linalg for them costs a fresh
process ~0.9 s of CPU, more than replaying minutes of a recording.
"""
from __future__ import annotations

import functools
import hashlib
import os
import tempfile
import warnings
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from .model import LinearModel, eha_model, load_sim_model
from .params import EhaParams, LoadSimObserverParams, LoadSimParams, ObserverParams
from .spec import ParameterError

# Typical magnitudes of [position m, velocity m/s, pressure Pa, speed rad/s, force N]:
# pole placement and expm run on states scaled by these, since the raw entries span 1e-3..1e10.
STATE_SCALE = np.array([1e-3, 1e-2, 1e7, 1e2, 1e4])
INPUT_SCALE = np.array([1.0, 1e-3, 1e2])  # torque N*m, position m, speed rad/s


@dataclass(frozen=True)
class ObserverDesign:
    """A discrete 5-state observer z[k+1] = phi z[k] + gamma w[k] and how to read it.

    w = [torque command u_M N*m, measured position m, measured motor speed rad/s]; z[:4] the
    model's states (``model.states``), z[4] zeta (Eq. 5.18, thesis) or d_hat (augmented).
    """

    structure: str
    F: np.ndarray            # continuous 5x5
    G: np.ndarray            # continuous 5x3
    h: np.ndarray            # d_hat = h . z
    phi: np.ndarray          # discrete 5x5
    gamma: np.ndarray        # discrete 5x3
    sample_time_s: float
    gain: np.ndarray         # the placed gain (4x2 thesis L, 5x2 augmented L)
    model: LinearModel

    def continuous_poles(self) -> np.ndarray:
        """Eigenvalues of F [rad/s], sorted; shape (5,)."""
        return np.sort_complex(np.linalg.eigvals(self.F))

    def discrete_poles(self) -> np.ndarray:
        """Eigenvalues of phi, sorted; shape (5,)."""
        return np.sort_complex(np.linalg.eigvals(self.phi))

    def dc_gain_to_disturbance(self) -> np.ndarray:
        """Steady-state d_hat per unit of each input [N per N*m, N per m, N per rad/s]."""
        return self.h @ np.linalg.solve(np.eye(5) - self.phi, self.gamma)

    def initial_state(self, torque_n_m: float, position_m: float, speed_rad_per_s: float) -> np.ndarray:
        """Equilibrium start: at rest the torque balance (Eq. 3.56) gives the load pressure and
        the force balance (Eq. 3.57) the disturbance, so a recording that starts under load
        does not start with a 10 kN observer transient.

        Parameters
        ----------
        torque_n_m, position_m, speed_rad_per_s : float
            The first sample's inputs [N*m, m, rad/s].

        Returns
        -------
        ndarray, shape (5,)
            z at rest.

        """
        A, B = self.model.A, self.model.B
        p_l = (torque_n_m * B[3, 0] + A[3, 3] * speed_rad_per_s) / -A[3, 2]
        d = A[1, 2] * p_l / -B[1, 1]
        # velocity is 0, so d_hat = h[4] z[4] in both structures
        return np.array([position_m, 0.0, p_l, speed_rad_per_s, d / self.h[4]])


def place_checked(A: np.ndarray, C: np.ndarray, poles: np.ndarray, what: str) -> np.ndarray:
    """Observer gain L with eig(A - L C) = poles (``control.place`` on the dual), verified.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        The continuous-time system matrix [SI].
    C : ndarray, shape (p, n)
        Its output matrix.
    poles : array_like of complex, shape (n,)
        [rad/s]; complex ones in conjugate pairs.
    what : str
        The parameter the poles come from, for the error message.

    Returns
    -------
    ndarray, shape (n, p)

    Raises
    ------
    ParameterError
        If the poles cannot be placed, or placement missed them.

    """
    def listed(values) -> str:
        return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"

    def place(a, c, p):
        from scipy.signal import place_poles

        with warnings.catch_warnings():   # non-convergence is caught by the check below, in one line
            warnings.simplefilter("ignore")
            return place_poles(a, c, p, method="YT").gain_matrix

    try:
        lt = _stored("place_poles_yt", place, np.asarray(A.T, dtype=float), np.asarray(C.T, dtype=float),
                     np.atleast_1d(np.squeeze(np.asarray(poles))))
    except Exception as exc:  # scipy raises several types for unplaceable sets
        raise ParameterError(f"parameter '{what}': poles {listed(poles)} cannot be placed ({exc})") from None
    L = np.asarray(lt).T
    got = np.sort_complex(np.linalg.eigvals(A - L @ C))
    want = np.sort_complex(np.asarray(poles, dtype=complex))
    if not np.allclose(got, want, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(want).max())):
        raise ParameterError(f"parameter '{what}': with this model (eha.*) placement reached {listed(got)}, "
                             f"asked {listed(want)}")
    return L


def _poles(re: list, im: list, n: int, name: str) -> np.ndarray:
    if len(re) != n or len(im) != n:
        raise ParameterError(f"parameter '{name}_re'/'{name}_im': need {n} values each, got {len(re)}/{len(im)}")
    poles = np.array(re) + 1j * np.array(im)
    for p in poles[np.abs(poles.imag) > 0]:
        if not np.any(np.isclose(poles, np.conj(p))):
            raise ParameterError(f"parameter '{name}_im': complex pole {p} has no conjugate")
    if np.any(poles.real >= 0):
        raise ParameterError(f"parameter '{name}_re': observer poles must be in the left half plane")
    return poles


def _discretise(F: np.ndarray, G: np.ndarray, T: float, state_scale: np.ndarray = STATE_SCALE,
                input_scale: np.ndarray = INPUT_SCALE) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH in scaled coordinates, then unscaled."""
    n, m = len(state_scale), len(input_scale)
    s, si = np.diag(state_scale), np.diag(1 / state_scale)
    fs, gs = si @ F @ s, si @ G @ np.diag(input_scale)
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = fs, gs
    e = _stored("expm", _expm, block * T)
    phi = s @ e[:n, :n] @ si
    gamma = s @ e[:n, n:] @ np.diag(1 / input_scale)
    return phi, gamma


def _expm(m: np.ndarray) -> np.ndarray:
    from scipy.linalg import expm
    return expm(m)


CACHE_ENV = "EHA_FDD_CACHE_DIR"


def cache_dir() -> Path | None:
    """Where ``_stored`` keeps results: $EHA_FDD_CACHE_DIR (empty: nowhere, always computed), else
    $XDG_CACHE_HOME/eha_fdd, else ~/.cache/eha_fdd.
    """
    if CACHE_ENV in os.environ:
        return Path(os.environ[CACHE_ENV]) if os.environ[CACHE_ENV] else None
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "eha_fdd"


def _stored(name: str, compute, *arrays: np.ndarray) -> np.ndarray:
    """``compute(*arrays)`` (one array), read from ``cache_dir()`` if it was stored there for the
    same inputs, byte for byte, and the same numpy and scipy versions (so it is what ``compute``
    would return); else computed and stored. A cache that cannot be read or written (missing,
    read-only, a damaged file) only means computing; an exception of ``compute`` is never stored.
    """
    import scipy

    where = cache_dir()
    key = hashlib.sha256(f"{name} numpy {np.__version__} scipy {scipy.__version__}".encode())
    for a in arrays:
        key.update(f"{a.dtype.str}{a.shape}".encode())
        key.update(np.ascontiguousarray(a).tobytes())
    path = where / f"{name}-{key.hexdigest()[:40]}.npy" if where else None
    if path is not None:
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError):
            pass
    out = np.asarray(compute(*arrays))
    if path is not None:
        tmp = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "wb") as f:
                np.save(f, out, allow_pickle=False)
            os.replace(tmp, path)     # whole or not at all, for concurrent workers
        except OSError:
            if tmp is not None:
                Path(tmp).unlink(missing_ok=True)
    return out


_KEPT_DESIGNS = 32     # parameter sets whose designs a process keeps (oldest dropped first)


def _read_only(design):
    """The design with its arrays (its model's too) made read-only: it is shared by every detector
    built from the same parameters, so a mutation fails loudly rather than leaks.
    """
    parts = [getattr(design, f.name) for f in fields(design)]
    for value in parts + [x for v in parts if isinstance(v, tuple) for x in v]:
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return design


def _kept(design):
    """``design`` memoised by the repr of its arguments (parameter dataclasses: every field, floats
    exactly); a ParameterError is raised again each time, never kept.
    """
    kept: dict[str, object] = {}

    @functools.wraps(design)
    def memo(*args):
        key = repr(args)
        if key not in kept:
            if len(kept) >= _KEPT_DESIGNS:
                kept.pop(next(iter(kept)))
            kept[key] = _read_only(design(*args))
        return kept[key]
    return memo


@_kept
def design_observer(eha: EhaParams, p: ObserverParams, sample_time_s: float) -> ObserverDesign:
    """Build the configured sensorless observer (``p.structure``, see the module docstring).

    Parameters
    ----------
    eha : EhaParams
        The model (``model.eha_model``).
    p : ObserverParams
        Structure, poles [rad/s], L_1 [1/s].
    sample_time_s : float
        Discretisation step [s] (exact ZOH).

    Returns
    -------
    ObserverDesign

    Raises
    ------
    ParameterError
        Naming the parameter, if the poles cannot be placed or the discrete observer is unstable.

    """
    model = eha_model(eha)
    A, B, C = model.A, model.B, model.C
    bu, bd = B[:, :1], B[:, 1:]
    s4, s5 = np.diag(STATE_SCALE[:4]), np.diag(STATE_SCALE)
    s4i, syi = np.linalg.inv(s4), np.diag(1 / STATE_SCALE[[0, 3]])
    if p.structure == "augmented":
        poles = _poles(p.augmented_poles_re, p.augmented_poles_im, 5, "observer.augmented_poles")
        Aa = np.block([[A, bd], [np.zeros((1, 5))]])
        Ca = np.hstack([C, np.zeros((2, 1))])
        Ls = place_checked(np.linalg.inv(s5) @ Aa @ s5, syi @ Ca @ s5, poles, "observer.augmented_poles_re")
        L = s5 @ Ls @ syi
        F = Aa - L @ Ca
        G = np.hstack([np.vstack([bu, [[0.0]]]), L])
        h = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    else:
        poles = _poles(p.state_poles_re, p.state_poles_im, 4, "observer.state_poles")
        Ls = place_checked(s4i @ A @ s4, syi @ C @ s4, poles, "observer.state_poles_re")
        L = s4 @ Ls @ syi
        l1 = p.disturbance_gain_per_s
        m, b, ap = eha.mass_kg, eha.viscous_friction_n_s_per_m, eha.piston_area_m2
        h = np.array([0.0, -l1 * m, 0.0, 0.0, -1.0])                          # Eq. 5.18: d_hat = -zeta - L_1 m x_2
        zeta_row = np.array([0.0, -l1 * l1 * m + l1 * b, -l1 * ap, 0.0, -l1])  # Eq. 5.19
        # x_hat' = (A - L C) x_hat + B_d d_hat + B_u u + L y: the state observer fed d_hat (Fig. 5.3)
        F = np.vstack([np.hstack([A - L @ C, np.zeros((4, 1))]) + bd @ h[None, :], zeta_row])
        G = np.vstack([np.hstack([bu, L]), np.zeros((1, 3))])
    phi, gamma = _discretise(F, G, sample_time_s)
    if np.max(np.abs(np.linalg.eigvals(phi))) >= 1.0:
        raise ParameterError(f"parameter 'observer.structure' ({p.structure}): the joint discrete observer "
                             "is unstable with these poles/gains")
    return ObserverDesign(p.structure, F, G, h, phi, gamma, sample_time_s, L, model)


@dataclass(frozen=True)
class FeedbackDesign:
    """A discrete observer z[k+1] = phi z[k] + gamma w[k] that takes a measured load pressure
    among its inputs w (``inputs`` names them, ``states`` the entries of z); d_hat = h . z.
    """

    name: str
    F: np.ndarray
    G: np.ndarray
    h: np.ndarray
    phi: np.ndarray
    gamma: np.ndarray
    sample_time_s: float
    gain: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]

    def continuous_poles(self) -> np.ndarray:
        """Eigenvalues of F [rad/s], sorted."""
        return np.sort_complex(np.linalg.eigvals(self.F))

    def discrete_poles(self) -> np.ndarray:
        """Eigenvalues of phi, sorted."""
        return np.sort_complex(np.linalg.eigvals(self.phi))


def _stable(phi: np.ndarray, what: str) -> None:
    if np.max(np.abs(np.linalg.eigvals(phi))) >= 1.0:
        raise ParameterError(f"parameter '{what}': the discrete observer is unstable with these poles/gains")


@_kept
def design_pressure_observer(eha: EhaParams, p: ObserverParams, sample_time_s: float) -> FeedbackDesign:
    """EHA disturbance observer with pressure feedback: the force balance Eq. 3.57 alone, driven
    by the measured load pressure p_L = p_a - a p_b (the model's A_p p_L is the piston force
    A_p p_a - a A_p p_b), measured position as output, poles ``observer.pressure_poles_*``
    placed with ``place_checked``. z = [position, velocity, disturbance, disturbance rate]:
    the disturbance as an integrated random walk, because on a 9.6 kg piston a random-walk
    estimate's lag behind a 2 kN 2 Hz load (500 N) is 50 m/s^2 of velocity error (validation
    run: velocity RMS error 48 mm/s with 3 states, 7 mm/s with 4).

    It needs neither the pump nor the motor model, so neither the single-chamber pressure
    dynamics that the shuttle valve breaks at low load (Section 5.1.3) nor the torque-balance
    bias (README, Known model bias) enter the estimate.

    Parameters
    ----------
    eha : EhaParams
        Mass, friction, piston area.
    p : ObserverParams
        ``pressure_poles_re/_im`` [rad/s].
    sample_time_s : float
        [s]

    Returns
    -------
    FeedbackDesign
        4 states, inputs [load pressure Pa, position m].

    Raises
    ------
    ParameterError

    """
    poles = _poles(p.pressure_poles_re, p.pressure_poles_im, 4, "observer.pressure_poles")
    m, b, ap = eha.mass_kg, eha.viscous_friction_n_s_per_m, eha.piston_area_m2
    A = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, -b / m, -1.0 / m, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    bp = np.array([[0.0], [ap / m], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0, 0.0]])
    xs, us = np.array([1e-3, 1e-2, 1e4, 1e5]), np.array([1e7, 1e-3])  # [m, m/s, N, N/s]; inputs [Pa, m]
    s, si = np.diag(xs), np.diag(1 / xs)
    L = s @ place_checked(si @ A @ s, C @ s / xs[0], poles, "observer.pressure_poles_re") / xs[0]
    F, G = A - L @ C, np.hstack([bp, L])
    phi, gamma = _discretise(F, G, sample_time_s, xs, us)
    _stable(phi, "observer.pressure_poles_re")
    return FeedbackDesign("eha-pressure", F, G, np.array([0.0, 0.0, 1.0, 0.0]), phi, gamma, sample_time_s, L,
                          ("position_m", "velocity_m_per_s", "disturbance_n", "disturbance_rate_n_per_s"),
                          ("load_pressure_pa", "position_m"))


@_kept
def design_load_sim_observer(ls: LoadSimParams, p: LoadSimObserverParams, sample_time_s: float) -> FeedbackDesign:
    """Load-simulator state + disturbance observer with pressure feedback (Sections 5.1.1, 5.1.3).

    The valve-controlled model of Eq. 5.1-5.2 (``model.load_sim_model``, SI; states extension,
    velocity, p_L, spool) with the disturbance as a random-walk fifth state; outputs the
    measured extension and the measured p_L = p_A - a p_B ("the available pressure feedbacks
    are used", Section 5.1.2); poles Eq. 5.6 plus ``disturbance_pole_rad_per_s``, placed
    together with ``place_checked``. Why not the thesis's joint structure: the
    auxiliary-variable observer of Eq. 5.18-5.19 fed back into an Eq. 5.6 state observer is
    unstable on the SI model for every L_1 (+40 +- 175j at 1 1/s, +359 +- 674j at 100): with SI
    friction (6.5 N*s/mm on 3 kg) Eq. 5.6's lightly damped pair needs a gain that undamps.
    The printed gain of Eq. 5.7 has two columns for the single output of Eq. 5.2; with the
    printed A (Eq. 5.3) and any two-state C it leaves the open-loop poles nearly where they are
    (-500, +0.019, -1.08 +- 136.5j), so it is no design for Eq. 5.6 either.

    z = [x_hat (4), d_hat], w = [valve command V, measured extension m, measured p_L Pa].

    Parameters
    ----------
    ls : LoadSimParams
        The load simulator's physical parameters (SI).
    p : LoadSimObserverParams
        Eq. 5.6 poles and the disturbance pole [rad/s].
    sample_time_s : float
        [s]

    Returns
    -------
    FeedbackDesign

    Raises
    ------
    ParameterError

    """
    poles = _poles(p.state_poles_re + [p.disturbance_pole_rad_per_s], p.state_poles_im + [0.0], 5,
                   "load_sim_observer.state_poles")
    model = load_sim_model(ls)
    A, B = model.A, model.B
    Aa = np.block([[A, B[:, :1]], [np.zeros((1, 5))]])
    Ca = np.array([[1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0, 0.0]])
    xs, ys = np.array([1e-3, 1e-2, 1e7, 1.0, 1e4]), np.array([1e-3, 1e7])  # [m, m/s, Pa, V, N]
    s, si, syi = np.diag(xs), np.diag(1 / xs), np.diag(1 / ys)
    L = s @ place_checked(si @ Aa @ s, syi @ Ca @ s, poles, "load_sim_observer.state_poles_re") @ syi
    F = Aa - L @ Ca
    G = np.hstack([np.vstack([B[:, 1:], [[0.0]]]), L])
    phi, gamma = _discretise(F, G, sample_time_s, xs, np.array([1.0, 1e-3, 1e7]))
    _stable(phi, "load_sim_observer.state_poles_re")
    return FeedbackDesign("load-sim", F, G, np.array([0.0, 0.0, 0.0, 0.0, 1.0]), phi, gamma, sample_time_s, L,
                          ("extension_m", "velocity_m_per_s", "load_pressure_pa", "spool_v", "disturbance_n"),
                          ("valve_v", "extension_m", "load_pressure_pa"))
