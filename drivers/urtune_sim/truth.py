"""The simulator's truth: the exact small-signal response of its own discrete map.

The sampled closed model (rigid body + drivetrain + the robot's controller + latency) is
linearised about the equilibrium "at rest at pose q, held by the controller" by central
finite differences of the very step function the simulator runs (`SimCore.step`), giving
x[k+1] = A·x[k] + B·u[k], y[k] = C·x[k]. Then P(z) = C·(zI − A)⁻¹·B at z = e^{jωTs} and
dP/dω = −C·(zI − A)⁻²·B · jTs·z. The step is smooth at the equilibrium (the limits are
inactive for small signals), so central differences are exact to ~1e-9 relative.

Coulomb friction is in the small-signal model as a test sees it: the tested joint travels
one way during urtune's tests (the velocity offset), so its own friction (and the
controller's compensation of it) is a constant torque with no small-signal part, and is
left out; the held joints stay within ±v_c of rest, where their friction's slope c·τc/v_c
is real static-friction stiffness that couples into the tested joint, and is kept.
(`frictionless=True` gives the older truth with every joint's friction left out.) Encoder
quantisation and noise are measurement effects, not dynamics, and are left out.

For several joints tuned together (`frequency_response_matrix`): the matrix P(e^{jωTs})
from the commands of the tuned joints to their measured velocities, either as the joint
survey sees it (the tuned joints travel, their friction out; the others held, theirs kept)
or with every joint's friction out (`frictionless=True`: all six moving).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .config import SimConfig
from .core import SimCore

__all__ = ["LinearModel", "linear_core", "linearise", "frequency_response", "frequency_response_matrix"]


@dataclass(frozen=True)
class LinearModel:
    """x[k+1] = A x[k] + B u[k], y[k] = C x[k] (y: measured velocities, u: commands)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    ts: float
    q: np.ndarray

    def response(self, joint: int, omega, *, input_joint: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """P(e^{jωTs}) and dP/dω from the command of `input_joint` (default `joint`) to
        the measured velocity of `joint`, for each ω in `omega` (rad/s)."""
        return frequency_response(self, joint, omega, input_joint=input_joint)

    def response_matrix(self, omega, joints: Sequence[int] | None = None) -> np.ndarray:
        """P(e^{jωTs}) from the commands of `joints` (default all six) to their measured
        velocities: shape (len(omega), n, n), entry [k, i, m] from joint m's command to joint i."""
        return frequency_response_matrix(self, omega, joints)


def linear_core(config: SimConfig, joint: int | Sequence[int] | None = None, *,
                frictionless: bool = False) -> SimCore:
    """A noise-free, quantisation-free copy of the simulator's step, with the Coulomb
    friction of `joint` (the travelling one, or each of several) removed — of every joint
    if `frictionless` or no joint is given."""
    if frictionless or joint is None:
        return SimCore(config.model_copy(update={"noise_std": 0.0, "encoder_bits": 0, "coulomb": 0.0}))
    core = SimCore(config.model_copy(update={"noise_std": 0.0, "encoder_bits": 0}))
    for j in ([joint] if isinstance(joint, (int, np.integer)) else joint):
        core.remove_friction(int(j))
    return core


def linearise(core: SimCore, q: np.ndarray, *, h: float = 1e-6) -> LinearModel:
    """Linearise `core`'s step about rest at pose q (central differences, step h)."""
    q = np.asarray(q, dtype=float)
    core.reset(q)
    x0 = core.state_vector()
    n, m = x0.size, 6

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        core.set_state_vector(x)
        core.set_command(u)
        core.step()
        return core.state_vector()

    u0 = np.zeros(m)
    A = np.empty((n, n))
    B = np.empty((n, m))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        A[:, i] = (f(x0 + e, u0) - f(x0 - e, u0)) / (2 * h)
    for i in range(m):
        e = np.zeros(m)
        e[i] = h
        B[:, i] = (f(x0, e) - f(x0, -e)) / (2 * h)
    C = np.zeros((m, n))
    C[:, 6:12] = np.eye(m)  # measured velocity = q̇ after the step (semi-implicit Euler)
    core.reset(q)
    return LinearModel(A, B, C, core.ts, q.copy())


def frequency_response(lin: LinearModel, joint: int, omega, *, input_joint: int | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """P(e^{jωTs}) = C(zI − A)⁻¹B and its exact derivative in ω, for each ω."""
    j_in = joint if input_joint is None else input_joint
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    b = lin.B[:, j_in].astype(complex)
    c = lin.C[joint]
    eye = np.eye(lin.A.shape[0])
    P = np.empty(w.size, dtype=complex)
    dP = np.empty(w.size, dtype=complex)
    for k, wk in enumerate(w):
        z = np.exp(1j * wk * lin.ts)
        M = z * eye - lin.A
        x = np.linalg.solve(M, b)
        x2 = np.linalg.solve(M, x)
        P[k] = c @ x
        dP[k] = -(c @ x2) * (1j * lin.ts * z)
    return P, dP


def frequency_response_matrix(lin: LinearModel, omega, joints: Sequence[int] | None = None) -> np.ndarray:
    """P(e^{jωTs}) = C_J (zI − A)⁻¹ B_J for the joints J (default all six), for each ω:
    shape (len(omega), n, n), [k, i, m] from the command of J[m] to the velocity of J[i]."""
    idx = list(range(lin.B.shape[1])) if joints is None else [int(j) for j in joints]
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    b = lin.B[:, idx].astype(complex)
    c = lin.C[idx]
    eye = np.eye(lin.A.shape[0])
    P = np.empty((w.size, len(idx), len(idx)), dtype=complex)
    for k, wk in enumerate(w):
        P[k] = c @ np.linalg.solve(np.exp(1j * wk * lin.ts) * eye - lin.A, b)
    return P
