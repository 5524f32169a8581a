"""The PSS tuning problem on a generated power system, as plain data."""


from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ...model.systems import GeneralizedPlant

from .common import count_arg
from .power import power_system


# =============================================================================================
# the PSS tuning problem on a generated power system
# =============================================================================================

#: default bounds of each PSS (LeadLag(stages=2, washout=10.0)); see `power_system_problem`
PSS_BOUNDS = {"kG": (0.0, 50.0), "T_num": (0.01, 3.0), "T_den": (0.01, 1.0)}


def _speed_weight(scale: float, w_low: float, w_high: float):
    """(num, den) of ``scale (s / (s + w_low))^2 w_high / (s + w_high)``."""
    num = np.array([scale * w_high, 0.0, 0.0])
    den = np.polymul(np.polymul([1.0, w_low], [1.0, w_low]), [1.0, w_high])
    return num, den  # degree 2 over degree 3


def _siso_ss(num, den):
    """Controllable canonical realisation of a strictly proper SISO num/den."""
    den = np.asarray(den, float)
    num = np.asarray(num, float)
    lead = den[0]
    d = den[1:] / lead
    nn = len(d)
    b = np.concatenate([np.zeros(nn - len(num)), num / lead])
    A = np.zeros((nn, nn))
    A[0, :] = -d
    A[1:, :-1] = np.eye(nn - 1)
    B = np.zeros((nn, 1))
    B[0, 0] = 1.0
    C = b[None, :]
    return A, B, C


def power_system_problem(seed, machines: int, *, operating_points=("light", "heavy"),
                         reference_mode: bool = True, zeta_min: float = 0.15,
                         band: tuple[float, float] = (0.6, 16.0),
                         weight_band: tuple[float, float] = (1.0, 30.0),
                         control_weight: float | None = None, grid_points: int = 400,
                         pss_bounds: Mapping[str, tuple[float, float]] | None = None,
                         **model_kwargs) -> dict[str, Any]:
    """The PSS tuning problem a user would set up on `power_system` (plain data, no
    TuningProblem).

    Returns a dict with

    - ``plants``: ``{op: GeneralizedPlant}``, exogenous ``pm1..pmN`` (mechanical-power
      disturbances), controls ``vref1..vrefN``, performance ``zspd1..zspdN`` (= W(s) spd_k)
      [and ``zu1..zuN`` = ``control_weight * vref_k`` if given], measurements ``spd1..spdN``
      taken straight from the plant (no ``e = w - y``), weight states outside
      ``damping_states``;
    - ``loops``: one `hinf_opt.Loop` per machine, ``spd<k> -> vref<k>``, named ``pss<k>``, with a
      ``LeadLag(stages=2, washout=10.0)`` structure and `PSS_BOUNDS`;
    - ``channel``: ``{"inputs": (pm1..pmN), "outputs": (zspd1..zspdN[, zu1..zuN])}`` (N x N);
    - ``grid``: ``grid_points`` log-spaced frequencies from 0.1 to 100 rad/s;
    - ``damping``: ``{"zeta_min", "band"}``: every closed-loop mode with natural frequency
      ``|lambda|`` in ``band`` (rad/s) must have damping >= zeta_min; every mode must be stable
      except the ``fixed_modes``;
    - ``fixed_modes``: ``{op: [eigenvalues no loop can move]}``: the reference-angle mode (at 0)
      when ``reference_mode`` is on (exclude it from stability constraints);
    - ``open_loop_objective``: ``{op: sampled max sigma of the channel with every PSS off}``;
      the weight is scaled so that the largest of these is 1;
    - ``weights``, ``sign``, ``notes`` and ``model`` (the `PowerSystem`).

    Sign: the loops close ``u = +K y`` on the generalised plant (hinf_opt's standard form) with
    ``y = spd`` and ``u = vref``, so a PSS ``K(s) = kG Tw s/(Tw s + 1) (T1 s + 1)(T2 s + 1) /
    ((T3 s + 1)(T4 s + 1))`` with ``kG > 0`` adds damping, as a PSS on the voltage reference
    does. (With `hinf_opt.augment` / augw instead, the measurement is ``e = w - y``, and a
    thesis loop ``u = -K y`` is ``u = +K e``; we do not use augw here because its ``w`` is a
    reference on ``y`` rather than the machines' power disturbances.)

    Weights: ``W(s) = c (s / (s + w_l))^2 w_h / (s + w_h)`` on every speed, ``(w_l, w_h) =
    weight_band``: a band-pass over the electromechanical band. Below it the speed deviation
    after a power disturbance is set by the common-frequency mode (1/sum D at DC), which the PSS
    washouts do not see and which is the governors' job: unweighted, it would put a floor under
    the objective that no PSS moves (the degeneracy of the thesis' Eskom problems). Above it sit
    the exciter modes. ``c`` makes the open-loop objective 1 at the worst operating point, so the
    objective reads as "fraction of the uncontrolled worst-case speed response".

    Bounds (`PSS_BOUNDS`): kG in [0, 50] pu (a PSS adds damping with kG > 0; tens of pu is the
    usual range on a static exciter of gain 50..200); lead time constants T1, T2 in
    [0.01, 3] s and lag ones T3, T4 in [0.01, 1] s: each stage's phase peaks at
    1/sqrt(T_lead T_lag), which these ranges put anywhere from 0.6 to 100 rad/s with up to
    ~25x lead ratio per stage, covering the 2.5..12.6 rad/s electromechanical band; lags are
    allowed too (T_lag > T_lead); the positive lower bound on T3, T4 keeps the realisation
    proper. The washout is fixed at 10 s (corner 0.1 rad/s, below every electromechanical
    mode).
    """
    from ...model.closed_loop import Loop
    from ...model.structures import LeadLag

    zeta_min = float(zeta_min)
    if not 0.0 <= zeta_min < 1.0:
        raise ValueError(f"zeta_min must be in [0, 1), got {zeta_min}")
    band = (float(band[0]), float(band[1]))
    if not 0.0 <= band[0] < band[1]:
        raise ValueError(f"band must satisfy 0 <= low < high (rad/s), got {band}")
    w_l, w_h = (float(weight_band[0]), float(weight_band[1]))
    if not 0.0 < w_l < w_h:
        raise ValueError(f"weight_band must satisfy 0 < low < high (rad/s), got {weight_band}")
    grid_points = count_arg(grid_points, "grid_points", 10, 100000)
    model = power_system(seed, machines, operating_points=operating_points,
                         reference_mode=reference_mode, **model_kwargs)
    n = model.settings["machines"]
    grid = np.logspace(-1.0, 2.0, grid_points)
    num1, den1 = _speed_weight(1.0, w_l, w_h)
    s = 1j * grid
    W_grid = np.polyval(num1, s) / np.polyval(den1, s)
    open_loop = {}
    for op, G in model.plants.items():
        H = G.frequency_response(grid)[:, :n, n:2 * n]  # pm -> spd
        open_loop[op] = float(np.max(np.abs(W_grid) * np.linalg.svd(H, compute_uv=False)[:, 0]))
    scale = 1.0 / max(open_loop.values())
    open_loop = {op: v * scale for op, v in open_loop.items()}
    num, den = _speed_weight(scale, w_l, w_h)
    Aw1, Bw1, Cw1 = _siso_ss(num, den)
    nw = Aw1.shape[0]
    Aw = np.kron(np.eye(n), Aw1)
    Bw = np.kron(np.eye(n), Bw1)
    Cw = np.kron(np.eye(n), Cw1)
    plants = {}
    for op, G in model.plants.items():
        ns = G.n_states
        C_spd = G.C[:n]
        A = np.block([[G.A, np.zeros((ns, n * nw))], [Bw @ C_spd, Aw]])
        B1 = np.vstack([G.B[:, n:2 * n], np.zeros((n * nw, n))])
        B2 = np.vstack([G.B[:, :n], np.zeros((n * nw, n))])
        C1 = np.hstack([np.zeros((n, ns)), Cw])
        D12 = np.zeros((n, n))
        perf = [f"zspd{k + 1}" for k in range(n)]
        if control_weight is not None:
            C1 = np.vstack([C1, np.zeros((n, ns + n * nw))])
            D12 = np.vstack([D12, float(control_weight) * np.eye(n)])
            perf += [f"zu{k + 1}" for k in range(n)]
        C2 = np.hstack([C_spd, np.zeros((n, n * nw))])
        states = list(G.state_names) + [f"W{k + 1}.x{j + 1}" for k in range(n)
                                        for j in range(nw)]
        gp = GeneralizedPlant.from_blocks(
            A, B1, B2, C1, C2, None, D12, None, None,
            exogenous=[f"pm{k + 1}" for k in range(n)],
            controls=[f"vref{k + 1}" for k in range(n)], performance=perf,
            measurements=[f"spd{k + 1}" for k in range(n)], state_names=states,
            name=f"power_system_problem(seed={seed}, machines={n})[{op}]")
        plants[op] = GeneralizedPlant(gp.A, gp.B, gp.C, gp.D, gp.n_w, gp.n_z,
                                      state_names=gp.state_names, exogenous=gp.exogenous,
                                      controls=gp.controls, performance=gp.performance,
                                      measurements=gp.measurements, name=gp.name,
                                      damping_states=G.state_names)
    bounds = dict(PSS_BOUNDS)
    if pss_bounds:
        bounds.update(pss_bounds)
    loops = [Loop(f"spd{k + 1}", f"vref{k + 1}", name=f"pss{k + 1}",
                  structure=LeadLag(stages=2, washout=10.0, **bounds)) for k in range(n)]
    perf_names = plants[next(iter(plants))].performance
    fixed = {op: ([model.reference_eigenvalue[op]] if model.reference_eigenvalue[op] is not None
                  else []) for op in plants}
    return {
        "plants": plants,
        "loops": loops,
        "channel": {"inputs": tuple(f"pm{k + 1}" for k in range(n)), "outputs": tuple(perf_names)},
        "grid": grid,
        "damping": {"zeta_min": zeta_min, "band": band},
        "fixed_modes": fixed,
        "open_loop_objective": open_loop,
        "weights": {"speed": {"num": num.tolist(), "den": den.tolist()},
                    "control": control_weight, "band": (w_l, w_h), "scale": scale},
        "sign": "u = +K y with y = spd (plant speeds), u = vref: a PSS with kG > 0 adds damping",
        "notes": ("minimise the sampled max over operating points of sigma_max of the weighted "
                  "pm -> speed channel subject to the damping specification"),
        "model": model,
    }
