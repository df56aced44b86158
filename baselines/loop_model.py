"""The linearized adaptive loop as matrices: continuous X' = A X and sampled X[k+1] = Phi X[k].

baselines/stability.py states the model (PAPER.md Sec. 1-5: deformations, payload velocity,
estimates and, in force mode, the agents' velocities, about the equilibrium, one axis) and
turns these matrices into growth rates; this module builds them: the plant, its command,
the zero-order hold over the control period dt (`expm`, numpy only) and the quotient by the
neutral subspace of weight splits (Proposition 1).
"""

from __future__ import annotations

import math

import numpy as np

from calt_env.config import GRAVITY


def loop_matrices(
    action_mode: str,
    dt: float,
    gain: np.ndarray,
    gamma: np.ndarray,
    stiffness: np.ndarray,
    agent_mass: np.ndarray,
    payload_mass: float,
    gravity: float = GRAVITY,
    sign: str = "corrected",
    adapt: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """(A, Phi): the continuous closed loop X' = A X and the sampled one X[k+1] = Phi X[k] of
    one axis (adapt=True: the vertical, with the estimates; False: a horizontal axis), each
    restricted to the complement of the neutral subspace (orthonormal coordinates).

    Full states, N agents: force mode (z (N), v (N), v_c, Mhat (N)); velocity mode
    (z (N), v_c, Mhat (N)) and, sampled, the previous command u[k-1] (N) after them. Per-agent
    arrays are (N,); units as in linear_loop_growth.
    """
    N = stiffness.size
    k, m, M, g = stiffness, agent_mass, payload_mass, gravity
    c = gamma * g if sign == "corrected" else -gamma  # Mhat' = -c xi_z
    agents = np.arange(N)
    force = action_mode == "force"
    # the plant s' = Ap s + Bp u, its command u = Ks s + Km Mhat, observed velocity Cy s
    if force:  # s = (z, v, v_c), u = F
        ns, v, vc = 2 * N + 1, N + agents, 2 * N
        Ap, Bp = np.zeros((ns, ns)), np.zeros((ns, N))
        Ap[agents, v], Ap[agents, vc] = 1.0, -1.0
        Ap[v, agents], Ap[vc, agents] = -k / m, k / M
        Bp[v, agents] = 1.0 / m
        Ks = np.zeros((N, ns))
        Ks[agents, v] = -gain
        Km = g * np.eye(N)
    else:  # s = (z, v_c), u = x_i'
        ns, vc = N + 1, N
        Ap, Bp = np.zeros((ns, ns)), np.zeros((ns, N))
        Ap[agents, vc], Ap[vc, agents] = -1.0, k / M
        Bp[agents, agents] = 1.0
        Ks = np.zeros((N, ns))
        Ks[agents, agents] = -gain * k
        Km = np.diag(g * gain)
    # zero-order hold: expm([[Ap, Bp], [0, 0]] dt) = [[Ad, Bd], [0, I]]
    Z = np.zeros((ns + N, ns + N))
    Z[:ns, :ns], Z[:ns, ns:] = Ap, Bp
    E = expm(Z * dt)
    Ad, Bd = E[:ns, :ns], E[:ns, ns:]
    if not adapt:
        return Ap + Bp @ Ks, Ad + Bd @ Ks
    C = np.diag(c)
    if force:
        Cy = np.zeros((N, ns))
        Cy[agents, v] = 1.0
        A = np.block([[Ap + Bp @ Ks, Bp @ Km], [-C @ Cy, np.zeros((N, N))]])
        Phi = np.block([[Ad + Bd @ Ks, Bd @ Km], [-dt * C @ Cy, np.eye(N)]])
    else:  # continuous: the observed velocity is u; sampled: the previous step's u
        A = np.block([[Ap + Bp @ Ks, Bp @ Km], [-C @ Ks, -C @ Km]])
        Phi = np.block([
            [Ad + Bd @ Ks, Bd @ Km, np.zeros((ns, N))],
            [np.zeros((N, ns)), np.eye(N), -dt * C],
            [Ks, Km, np.zeros((N, N))],
        ])  # fmt: skip
    # neutral subspace: v = 0, sum Mhat = 0, k_i z_i = g Mhat_i (a split of the weight)
    P = np.zeros((Phi.shape[0], N - 1))
    split = np.eye(N)[:, : N - 1] - np.eye(N)[:, [N - 1]]  # (N, N-1): e_j - e_N
    P[:N] = g * split / k[:, None]
    P[ns : ns + N] = split
    return _quotient(A, P[: A.shape[0]]), _quotient(Phi, P)


def _quotient(A: np.ndarray, P: np.ndarray) -> np.ndarray:
    """A on the orthogonal complement of span(P), which A maps to 0 (or to itself):
    Q^T A Q for an orthonormal basis Q of P's complement."""
    if P.shape[1] == 0:
        return A
    Q = np.linalg.qr(P, mode="complete")[0][:, P.shape[1] :]
    return Q.T @ A @ Q


def expm(a: np.ndarray) -> np.ndarray:
    """The matrix exponential e^a of a square matrix (n, n): scaling and squaring with a
    Taylor polynomial of degree 18 (numpy only: scipy is not a runtime dependency). The
    scaled matrix has 1-norm <= 1/2, where the truncation error is below 1e-22."""
    norm = np.linalg.norm(a, 1)
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    x = a / 2.0**s
    result = term = np.eye(a.shape[0])
    for j in range(1, 19):
        term = term @ x / j
        result = result + term
    for _ in range(s):
        result = result @ result
    return result
