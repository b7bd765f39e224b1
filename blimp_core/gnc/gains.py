"""Gain synthesis of 3.4: the filter gain L from the LMIs (3.28)/(3.29) and a common controller gain
K_z for the four modes from (3.33)-(3.35), solved with cvxpy (Clarabel). Offline only.

As printed, both are feasibility problems and any feasible point comes back (for the prototype the
plain problem returned K_z = [11.5, 10.9] per cm, 35 times the thesis's, which saturates the motors
at once). So the tool asks for what a designer means: a decay rate alpha (A_cl + alpha I stable,
i.e. the LMI with + 2 alpha P) and the smallest gain that achieves it (minimise |W| with P >= I,
which bounds |L| = |P^-1 W| and |K| = |W P^-1| by |W|). It reports the closed-loop poles per mode.

The controller's decay, unless a designer gives one, is chosen by a rule (choose_controller_decay):
the largest for which (3.35) holds in all four modes and a 1 m step of the reference asks at most
half of u_max of the linear closed loop in every mode, the other half kept for the disturbance's
compensation (3.32) and the legs' feed-forward. The faster loop the rule allows is what the blimp's
motors can give; a slower one only costs tracking (a decay of 0.05 took 60 s to climb 1.5 m).

Everything is solved in the thesis's length unit (cm: b in cm/s^2 per command unit), so the numbers
compare with (3.30) and (3.36); K_z converts to SI by x 100.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from blimp_core.models.params import AltitudeModel

C = np.array([[1.0, 0.0]])
CM_PER_M = 100.0


def mode_matrices_cm(model: AltitudeModel, sigma: int) -> tuple[np.ndarray, np.ndarray]:
    """A_z_sigma, B_z_sigma of (3.2) with b in cm/s^2 per command unit."""
    return (np.array([[0.0, 1.0], [0.0, model.a[sigma - 1]]]),
            np.array([[0.0], [model.b[sigma - 1] * CM_PER_M]]))


@dataclass
class LmiResult:
    P: np.ndarray
    gain: np.ndarray  # L (2,) for the filter, K_z (2,) per cm for the controller
    max_eigenvalues: list[float]  # of the LMI's left-hand side per mode: all < 0 when it holds
    poles: list[np.ndarray]  # closed-loop (or filter) poles per mode

    @property
    def holds(self) -> bool:
        return bool(np.all(np.linalg.eigvalsh(self.P) > 0) and all(e < 0 for e in self.max_eigenvalues))


def _check_modes(model: AltitudeModel, P, gain: np.ndarray, closed_loop) -> LmiResult:
    """P > 0 and M^T P + P M < 0 for M = closed_loop(A_sigma, B_sigma) in every mode."""
    P = np.asarray(P, float)
    eigs, poles = [], []
    for sigma in (1, 2, 3, 4):
        M = closed_loop(*mode_matrices_cm(model, sigma))
        eigs.append(float(np.linalg.eigvalsh(M.T @ P + P @ M).max()))
        poles.append(np.linalg.eigvals(M))
    return LmiResult(P, gain.ravel(), eigs, poles)


def check_filter(model: AltitudeModel, P: np.ndarray, L) -> LmiResult:
    """Evaluate (3.28): P > 0 and (A - L C)^T P + P (A - L C) < 0 for every mode."""
    L = np.asarray(L, float).reshape(2, 1)
    return _check_modes(model, P, L, lambda A, B: A - L @ C)


def check_controller(model: AltitudeModel, P: np.ndarray, K) -> LmiResult:
    """Evaluate (3.33): P > 0 and (A - B K)^T P + P (A - B K) < 0 for every mode (K per cm)."""
    K = np.asarray(K, float).reshape(1, 2)
    return _check_modes(model, P, K, lambda A, B: A - B @ K)


def _solve(problem) -> None:
    import cvxpy as cp

    problem.solve(solver=cp.CLARABEL)
    if problem.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"the LMIs have no solution ({problem.status}): ask for a smaller decay rate")


def synthesize_filter_gain(model: AltitudeModel, decay: float = 0.3, margin: float = 1e-6) -> LmiResult:
    """(3.29) with W = P L, plus a decay rate: A^T P - C^T W^T + P A - W C + 2 decay P < 0, P >= I,
    minimising |W|."""
    import cvxpy as cp

    P = cp.Variable((2, 2), symmetric=True)
    W = cp.Variable((2, 1))
    constraints = [P >> np.eye(2)]
    for sigma in (1, 2, 3, 4):
        A, _ = mode_matrices_cm(model, sigma)
        lhs = A.T @ P - C.T @ W.T + P @ A - W @ C + 2 * decay * P
        constraints.append((lhs + lhs.T) / 2 << -margin * np.eye(2))
    _solve(cp.Problem(cp.Minimize(cp.norm(W, 2)), constraints))
    Pv = P.value
    L = np.linalg.solve(Pv, W.value).ravel()
    return check_filter(model, Pv, L)


def synthesize_controller_gain(model: AltitudeModel, decay: float = 0.05, margin: float = 1e-6) -> LmiResult:
    """(3.35) with Q = P^-1, W = K_z Q, plus a decay rate: Q A^T - W^T B^T + A Q - B W + 2 decay Q < 0,
    Q >= I, minimising |W|; K_z = W Q^-1 (per cm), P = Q^-1."""
    import cvxpy as cp

    Q = cp.Variable((2, 2), symmetric=True)
    W = cp.Variable((1, 2))
    constraints = [Q >> np.eye(2)]
    for sigma in (1, 2, 3, 4):
        A, B = mode_matrices_cm(model, sigma)
        lhs = Q @ A.T - W.T @ B.T + A @ Q - B @ W + 2 * decay * Q
        constraints.append((lhs + lhs.T) / 2 << -margin * np.eye(2))
    _solve(cp.Problem(cp.Minimize(cp.norm(W, 2)), constraints))
    Qv = Q.value
    K = (W.value @ np.linalg.inv(Qv)).ravel()
    return check_controller(model, np.linalg.inv(Qv), K)


STEP = 1.0  # m: the reference step the rule sizes the loop by
STEP_SHARE = 0.5  # of u_max the step may ask
DECAY_GRID = 0.01  # 1/s: the rule's decays are multiples of this
DECAY_LIMIT = 2.0  # 1/s: the fastest the rule tries


def step_peak_command(model: AltitudeModel, K, step: float = STEP, horizon: float = 120.0, dt: float = 0.05) -> float:
    """The largest |u_z| = |K (X - X_ref)| of the linear closed loop (3.2) with (3.32) (no disturbance)
    after a step of the reference by `step` m, over the four modes."""
    K = np.asarray(K, float).reshape(1, 2)
    peak = 0.0
    for sigma in (1, 2, 3, 4):
        A, B = mode_matrices_cm(model, sigma)
        advance = expm((A - B @ K) * dt)
        x = np.array([-step * CM_PER_M, 0.0])  # the error just after the step
        for _ in range(int(horizon / dt)):
            peak = max(peak, abs(float((K @ x)[0])))
            x = advance @ x
    return peak


@dataclass
class DecayChoice:
    decay: float
    result: LmiResult
    step_peak: float  # |u_z| of the 1 m step at that decay
    allowed: float  # STEP_SHARE u_max

    def describe(self) -> str:
        return (f"decay {self.decay:g} 1/s by the rule: the largest (in steps of {DECAY_GRID:g}) for which (3.35) "
                f"holds in all four modes and a {STEP:g} m step of the reference asks at most {STEP_SHARE:g} of "
                f"u_max (peak {self.step_peak:.0f} of {self.allowed:.0f})")


def choose_controller_decay(model: AltitudeModel) -> DecayChoice:
    """The rule: the largest decay, a multiple of DECAY_GRID up to DECAY_LIMIT, for which (3.35) holds in
    all four modes and the 1 m step's peak command (step_peak_command) is within STEP_SHARE u_max. The
    gain grows with the decay, so the first failure bounds the search (bisection)."""
    allowed = STEP_SHARE * model.u_max

    def tried(k: int) -> DecayChoice | None:
        try:
            result = synthesize_controller_gain(model, decay=k * DECAY_GRID)
        except RuntimeError:
            return None
        peak = step_peak_command(model, result.gain)
        return DecayChoice(round(k * DECAY_GRID, 6), result, peak, allowed) if result.holds and peak <= allowed else None

    lo, hi = 1, round(DECAY_LIMIT / DECAY_GRID)
    best = tried(lo)
    if best is None:
        raise RuntimeError(f"no decay of at least {DECAY_GRID:g} 1/s keeps a {STEP:g} m step within "
                           f"{STEP_SHARE:g} u_max = {allowed:.0f}: give one (--controller-decay)")
    top = tried(hi)
    if top is not None:
        return top
    while hi - lo > 1:  # tried(lo) holds, tried(hi) does not
        mid = (lo + hi) // 2
        found = tried(mid)
        if found is None:
            hi = mid
        else:
            lo, best = mid, found
    return best


# The thesis's printed solutions (prototype, cm units).
THESIS_FILTER = (np.array([[213.427, -30.826], [-30.826, 229.629]]), np.array([0.653, 1.059]))  # (3.30)
THESIS_CONTROLLER = (np.array([[5.431, 11.559], [11.559, 46.052]]), np.array([0.332, 1.540]))  # (3.36)


def format_result(title: str, result: LmiResult, unit: str) -> str:
    lines = [f"{title}: {'holds' if result.holds else 'DOES NOT HOLD'}",
             f"  P = [[{result.P[0, 0]:.4g}, {result.P[0, 1]:.4g}], [{result.P[1, 0]:.4g}, {result.P[1, 1]:.4g}]]",
             f"  gain = [{result.gain[0]:.4g}, {result.gain[1]:.4g}] {unit}"]
    for sigma, (e, poles) in enumerate(zip(result.max_eigenvalues, result.poles), 1):
        shown = ", ".join(f"{p.real:.3f}{p.imag:+.3f}j" if abs(p.imag) > 1e-9 else f"{p.real:.3f}" for p in poles)
        lines.append(f"  mode {sigma}: max eigenvalue of the LMI {e:.4g}; poles {shown}")
    return "\n".join(lines)
