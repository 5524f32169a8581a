"""Static-output-feedback H-infinity problems (COMPleib class): open-loop unstable MIMO plants
around a known stabilising static gain."""


from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...model.systems import GeneralizedPlant

from .common import count_arg, family_rng


# =============================================================================================
# static-output-feedback problems
# =============================================================================================


@dataclass
class SOFInstance:
    """What `random_sof` returns.

    ``plant``: the generalised plant (u = K y closes the loop, COMPleib's convention);
    ``known_gain``: a stabilising static gain K0 (n_u x n_y), ``A + B2 K0 C2`` is the drawn stable
    matrix; ``open_loop_poles`` / ``unstable_poles`` (Re > 0) / ``closed_loop_poles`` (with
    K0); ``loop``: a `hinf_opt.Loop` from every measurement to every control with a
    `StaticGain` whose symmetric bounds contain 5 K0; ``grid``: a frequency grid covering the
    poles (rad/s).
    """

    plant: GeneralizedPlant
    known_gain: np.ndarray
    open_loop_poles: np.ndarray
    unstable_poles: np.ndarray
    closed_loop_poles: np.ndarray
    loop: Any
    grid: np.ndarray
    seed: Any
    settings: dict[str, Any] = field(default_factory=dict)


def _stable_matrix(rng, n: int) -> np.ndarray:
    """A real n x n matrix with eigenvalues in the open left half plane: complex pairs with
    natural frequencies log-uniform in [0.1, 10] rad/s and damping 0.05..0.8, real poles
    -[0.1, 10] rad/s (log-uniform), in a random basis of condition number 10..100."""
    n_pairs = int(rng.integers(n // 4, n // 2 + 1))
    blocks = []
    for _ in range(n_pairs):
        wn = 10 ** rng.uniform(-1, 1)
        z = rng.uniform(0.05, 0.8)
        sig, wd = -z * wn, wn * math.sqrt(1 - z * z)
        blocks.append(np.array([[sig, wd], [-wd, sig]]))
    for _ in range(n - 2 * n_pairs):
        blocks.append(np.array([[-(10 ** rng.uniform(-1, 1))]]))
    L = np.zeros((n, n))
    i = 0
    for b in blocks:
        k = b.shape[0]
        L[i:i + k, i:i + k] = b
        i += k
    q1, _ = np.linalg.qr(rng.standard_normal((n, n)))
    q2, _ = np.linalg.qr(rng.standard_normal((n, n)))
    cond = 10 ** rng.uniform(1, 2)
    T = q1 @ np.diag(np.exp(np.linspace(-0.5, 0.5, n) * math.log(cond))[rng.permutation(n)]) @ q2
    return T @ L @ np.linalg.inv(T)


def random_sof(seed, n_states: int, n_inputs: int, n_outputs: int, n_w: int | None = None,
               n_z: int | None = None, *, max_draws: int = 200) -> SOFInstance:
    """A static-output-feedback H-infinity problem of the COMPleib class.

    ``x' = A x + B1 w + B2 u, z = C1 x + D12 u, y = C2 x + D21 w`` (D11 = 0, D22 = 0),
    closed by ``u = K y``. Construction: a stable A_cl (`_stable_matrix`), B2 and C2 with
    unit-norm columns / rows, a sign-indefinite K0 (standard normal), ``A = A_cl - B2 K0 C2``,
    with K0 scaled up (x1.25 per step, at most x40 from ``||A_cl|| / ||B2 K0 C2||``) until A
    has an eigenvalue with real part >= 0.1 rad/s; the whole draw is repeated if none does. So
    the plant is open-loop unstable and K0 stabilises it exactly (A + B2 K0 C2 = A_cl).

    Performance channels (n_w >= n_outputs, n_z >= n_inputs): ``w = [d; v]`` with
    ``n_w - n_outputs`` process disturbances ``d`` (B1 = [B1d, 0], B1d standard normal / sqrt(n))
    and one sensor noise per output (D21 = [0, 0.1 I]: full row rank); ``z = [zx; zu]`` with
    ``n_z - n_inputs`` state combinations (C1 = [C1x; 0], C1x standard normal / sqrt(n)) and the
    control effort (D12 = [0; 0.1 I]: full column rank); D12' C1 = 0 and B1 D21' = 0 (the
    standard orthogonality). Defaults: ``n_w = n_outputs + n_inputs``, ``n_z = n_outputs +
    n_inputs``. Signals: exogenous ``d1.., v1..``, controls ``u1..``, performance ``zx1.., zu1..``,
    measurements ``y1..``; states ``x1..``.
    """
    from ...model.closed_loop import Loop
    from ...model.structures import StaticGain

    n = count_arg(n_states, "n_states", 4, 60)
    m = count_arg(n_inputs, "n_inputs", 1, 4)
    p = count_arg(n_outputs, "n_outputs", 1, 4)
    n_w = p + m if n_w is None else count_arg(n_w, "n_w", p, p + 20)
    n_z = p + m if n_z is None else count_arg(n_z, "n_z", m, m + 20)
    rng = family_rng(seed, 1, n, m, p, n_w, n_z)
    nd, nzx = n_w - p, n_z - m
    A, draws = None, 0
    while A is None:
        draws += 1
        if draws > max_draws:
            raise RuntimeError(f"random_sof(seed={seed!r}): no open-loop unstable draw in "
                               f"{max_draws} tries")
        A_cl = _stable_matrix(rng, n)
        B2 = rng.standard_normal((n, m))
        B2 /= np.linalg.norm(B2, axis=0, keepdims=True)
        C2 = rng.standard_normal((p, n))
        C2 /= np.linalg.norm(C2, axis=1, keepdims=True)
        K0 = rng.standard_normal((m, p))
        base = np.linalg.norm(A_cl, 2) / np.linalg.norm(B2 @ K0 @ C2, 2)
        c = base * 0.05
        while c <= 40 * base:
            cand = A_cl - c * B2 @ K0 @ C2
            if np.max(np.linalg.eigvals(cand).real) >= 0.1:
                A = cand
                break
            c *= 1.25
    K0 = c * K0
    B1 = np.hstack([rng.standard_normal((n, nd)) / math.sqrt(n), np.zeros((n, p))])
    D21 = np.hstack([np.zeros((p, nd)), 0.1 * np.eye(p)])
    C1 = np.vstack([rng.standard_normal((nzx, n)) / math.sqrt(n), np.zeros((m, n))])
    D12 = np.vstack([np.zeros((nzx, m)), 0.1 * np.eye(m)])
    exo = [f"d{i + 1}" for i in range(nd)] + [f"v{i + 1}" for i in range(p)]
    perf = [f"zx{i + 1}" for i in range(nzx)] + [f"zu{i + 1}" for i in range(m)]
    ctrl = [f"u{i + 1}" for i in range(m)]
    meas = [f"y{i + 1}" for i in range(p)]
    gp = GeneralizedPlant.from_blocks(
        A, B1, B2, C1, C2, None, D12, D21, None, exogenous=exo, controls=ctrl,
        performance=perf, measurements=meas, state_names=[f"x{i + 1}" for i in range(n)],
        name=f"random_sof(seed={seed}, n={n}, m={m}, p={p})")
    ol = np.linalg.eigvals(A)
    bound = float(max(10.0, math.ceil(5 * np.max(np.abs(K0)))))
    loop = Loop(tuple(meas), tuple(ctrl), name="K",
                structure=StaticGain(m, p, D=(-bound, bound)))
    return SOFInstance(
        plant=gp, known_gain=K0, open_loop_poles=ol, unstable_poles=ol[ol.real > 0],
        closed_loop_poles=np.linalg.eigvals(A + B2 @ K0 @ C2), loop=loop,
        grid=np.logspace(-2, 2, 300), seed=seed,
        settings={"n_states": n, "n_inputs": m, "n_outputs": p, "n_w": n_w, "n_z": n_z,
                  "draws": draws, "gain_scale": c})
