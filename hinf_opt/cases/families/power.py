"""Multi-machine small-signal power-system models: a random connected network, a solved power
flow, swing equation, flux decay and a fast static exciter per machine (the multi-machine
Heffron-Phillips model), one `Plant` per operating point."""


from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ...model.systems import Plant

from .common import count_arg, family_rng


# =============================================================================================
# multi-machine power systems
# =============================================================================================

TIE_X = (2.5, 5.0)  # tie reactance per circuit, times (1/rating_a + 1/rating_b) of its areas
DAMPING = (0.5, 8.0)  # machine damping D, machine base (pu power / pu speed)

#: operating-point presets: ``load`` = total load / total machine rating; ``exciter_gain`` scales
#: every exciter gain K_A; ``outage`` takes one circuit of the first double tie line out.
OPERATING_POINTS: dict[str, dict[str, Any]] = {
    "light": {"load": 0.40, "exciter_gain": 1.0, "outage": False},
    "nominal": {"load": 0.70, "exciter_gain": 1.0, "outage": False},
    "heavy": {"load": 0.85, "exciter_gain": 1.0, "outage": False},
    "weak": {"load": 0.85, "exciter_gain": 1.0, "outage": True},
}


def _stator(Y, Eq, delta, xdp):
    """Network solution of machines ``E'_k = E'q_k exp(j delta_k)`` behind ``x'_d`` (no transient
    saliency), ``I = Y E'`` with ``Y`` the network reduced to the internal nodes.

    Returns E', I, Pe (electrical power), Id (d-axis current, positive demagnetising) and the
    complex terminal voltages ``V = E' - j x'_d I``.
    """
    E = Eq * np.exp(1j * delta)
    current = Y @ E
    Pe = np.real(E * np.conj(current))
    Id = -np.imag(current * np.exp(-1j * delta))
    V = E - 1j * xdp * current
    return E, current, Pe, Id, V


def _k_matrices(Y, Eq, delta, xd, xdp) -> dict[str, np.ndarray]:
    """The multi-machine Heffron-Phillips matrices at an operating point (analytic Jacobians).

    ``dPe = K1 ddelta + K2 dE'q``; ``T'do dE'q/dt = dEfd - K3 dE'q - K4 ddelta``;
    ``dVt = K5 ddelta + K6 dE'q`` (K3 = I + (xd - x'd) dId/dE'q, K4 = (xd - x'd) dId/ddelta).
    """
    E, current, Pe, Id, V = _stator(Y, Eq, delta, xdp)
    rot = np.exp(1j * delta)
    dE_dd = np.diag(1j * E)
    dE_de = np.diag(rot)
    dI_dd = Y * (1j * E)[None, :]
    dI_de = Y * rot[None, :]
    K1 = np.real(dE_dd * np.conj(current)[:, None] + E[:, None] * np.conj(dI_dd))
    K2 = np.real(dE_de * np.conj(current)[:, None] + E[:, None] * np.conj(dI_de))
    back = np.exp(-1j * delta)[:, None]
    dId_dd = -np.imag(dI_dd * back + np.diag(-1j * current * back[:, 0]))
    dId_de = -np.imag(dI_de * back)
    xdd = (xd - xdp)[:, None]
    K3 = np.eye(len(Eq)) + xdd * dId_de
    K4 = xdd * dId_dd
    dV_dd = dE_dd - 1j * xdp[:, None] * dI_dd
    dV_de = dE_de - 1j * xdp[:, None] * dI_de
    Vt = np.abs(V)[:, None]
    K5 = np.real(np.conj(V)[:, None] * dV_dd) / Vt
    K6 = np.real(np.conj(V)[:, None] * dV_de) / Vt
    return {"K1": K1, "K2": K2, "K3": K3, "K4": K4, "K5": K5, "K6": K6, "Pe": Pe, "Id": Id,
            "Vt": np.abs(V), "I": current, "E": E, "V": V}


def _reduce(Ybus, gen_bus, xdp):
    """Kron reduction of the bus network plus machine reactances to the machines' internal
    nodes. Returns (Y_red, M) with bus voltages ``V_bus = M E'``."""
    nb = Ybus.shape[0]
    n = len(gen_bus)
    yg = 1.0 / (1j * xdp)
    P = np.zeros((n, nb))
    P[np.arange(n), gen_bus] = 1.0
    Y_II = np.diag(yg)
    Y_IB = -yg[:, None] * P
    Y_BB = Ybus + P.T @ np.diag(yg) @ P
    M = -np.linalg.solve(Y_BB, Y_IB.T)
    return Y_II + Y_IB @ M, M



@dataclass
class _Network:
    n_buses: int
    gen_bus: np.ndarray  # terminal bus of each machine
    load_bus: np.ndarray
    lines: list  # (from, to, r, x, kind), kind in {"transformer", "area", "tie"}
    area_of_machine: np.ndarray
    load_weight: np.ndarray  # share of the total load at each load bus
    q_ratio: np.ndarray  # Q/P of each load


def _draw_network(rng, n: int, n_areas: int, S: np.ndarray) -> _Network:
    """A random connected network: per machine a terminal bus and a step-up transformer; per
    area a random spanning tree plus extra lines over the machines' high-voltage buses and
    1 + (machines in area) // 3 load buses; a chain of weak double-circuit ties between areas."""
    area_of_machine = np.array([k * n_areas // n for k in range(n)])
    lines: list = []
    load_bus: list[int] = []
    nb = n
    members_of_area: list[list[int]] = [[] for _ in range(n_areas)]
    for k in range(n):
        lines.append((k, nb, 0.0, 0.15 / S[k], "transformer"))
        members_of_area[area_of_machine[k]].append(nb)
        nb += 1
    load_area = []
    for a in range(n_areas):
        members = members_of_area[a]
        for _ in range(1 + len(members) // 3):
            load_bus.append(nb)
            load_area.append(a)
            members.append(nb)
            nb += 1
        order = rng.permutation(members)
        for i in range(1, len(order)):
            x = rng.uniform(0.02, 0.08)
            lines.append((int(order[i]), int(order[rng.integers(0, i)]), 0.1 * x, x, "area"))
        for _ in range(int(round(0.3 * len(members)))):
            i, j = rng.choice(len(members), size=2, replace=False)
            x = rng.uniform(0.03, 0.10)
            lines.append((int(members[i]), int(members[j]), 0.1 * x, x, "area"))
    rating = np.bincount(area_of_machine, weights=S, minlength=n_areas)
    pairs = [(a, a + 1) for a in range(n_areas - 1)] + ([(n_areas - 1, 0)] if n_areas > 2 else [])
    for (a, b) in pairs:  # a chain of areas, closed into a ring from 3 areas on
        i = int(rng.choice(members_of_area[a]))
        j = int(rng.choice(members_of_area[b]))
        # per circuit; scaled by the pair's reduced rating so inter-area modes stay slow
        x = rng.uniform(TIE_X[0], TIE_X[1]) * (1 / rating[a] + 1 / rating[b])
        lines += [(i, j, 0.1 * x, x, "tie")] * 2
    w = rng.uniform(0.2, 1.0, size=len(load_bus)) * rng.uniform(0.75, 1.25, size=n_areas)[load_area]
    return _Network(nb, np.arange(n), np.array(load_bus), lines, area_of_machine, w / w.sum(),
                    rng.uniform(0.1, 0.3, size=len(load_bus)))


def _connected(n_buses: int, lines) -> bool:
    parent = list(range(n_buses))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for (i, j, *_rest) in lines:
        parent[find(i)] = find(j)
    return len({find(i) for i in range(n_buses)}) == 1


def _outage_line(net: _Network) -> int | None:
    """Index of the circuit an outage takes out: the strongest tie circuit (else area line)
    whose loss keeps the network connected."""
    for kinds in (("tie",), ("area",)):
        cand = [i for i, ln in enumerate(net.lines) if ln[4] in kinds]
        for i in sorted(cand, key=lambda i: net.lines[i][3]):
            rest = net.lines[:i] + net.lines[i + 1:]
            if _connected(net.n_buses, rest):
                return i
    return None


def _ybus(net: _Network, P_load, outage: bool) -> np.ndarray:
    Y = np.zeros((net.n_buses, net.n_buses), dtype=complex)
    skip = _outage_line(net) if outage else None
    for idx, (i, j, r, x, _kind) in enumerate(net.lines):
        if idx == skip:
            continue
        y = 1.0 / (r + 1j * x)
        Y[i, i] += y
        Y[j, j] += y
        Y[i, j] -= y
        Y[j, i] -= y
    # constant-impedance loads, sized at nominal voltage: S = P + jQ -> y = P - jQ
    Y[net.load_bus, net.load_bus] += P_load * (1.0 - 1j * net.q_ratio)
    return Y


def _power_flow(Y, P_set, V_set, xd, xdp, *, tol=1e-11, max_iter=50):
    """Internal angles (machine 1 at 0) and E'q with Pe_k = P_set_k (k >= 2) and
    |V_t,k| = V_set_k for every machine (machine 1 is the slack): Newton with the analytic
    Jacobian [K1, K2; K5, K6]. Returns (delta, Eq), or None when it does not converge."""
    n = len(P_set)
    delta = np.zeros(n)
    Eq = np.full(n, 1.1)
    for _ in range(max_iter):
        k = _k_matrices(Y, Eq, delta, xd, xdp)
        f = np.concatenate([k["Pe"][1:] - P_set[1:], k["Vt"] - V_set])
        if not np.all(np.isfinite(f)):
            return None
        if np.max(np.abs(f)) < tol:
            return delta, Eq
        J = np.block([[k["K1"][1:, 1:], k["K2"][1:, :]], [k["K5"][:, 1:], k["K6"]]])
        try:
            step = np.linalg.solve(J, -f)
        except np.linalg.LinAlgError:
            return None
        scale = min(1.0, 0.5 / max(float(np.max(np.abs(step))), 1e-300))
        delta[1:] += scale * step[: n - 1]
        Eq += scale * step[n - 1:]
    return None


def _draw_machines(rng, n: int, f_base: float) -> dict[str, Any]:
    """Machine and exciter data, on the system base (S = machine rating / system base)."""
    S = rng.uniform(0.6, 1.8, size=n)
    H = rng.uniform(3.0, 8.0, size=n)
    return {
        "S": S,
        "H": H,  # s, machine base
        "M": 2.0 * H * S,  # 2H on the system base
        "D": rng.uniform(DAMPING[0], DAMPING[1], size=n) * S,
        "xd": rng.uniform(1.4, 2.0, size=n) / S,
        "xdp": rng.uniform(0.22, 0.35, size=n) / S,
        "Tdo": rng.uniform(4.0, 9.0, size=n),
        "KA": rng.uniform(50.0, 200.0, size=n),
        "TA": rng.uniform(0.01, 0.05, size=n),
        "V_set": rng.uniform(1.0, 1.05, size=n),
        "dispatch": rng.uniform(0.85, 1.15, size=n),
        "wb": 2.0 * math.pi * f_base,
    }


def _state_matrices(K, par, ka_scale: float, reference_mode: bool):
    """A, B (inputs [vref; pm]) and the output rows of speeds and electrical powers.

    States per machine k (machine-major): delta_k (rad), omega_k (pu), E'q_k, Efd_k.  Without the
    reference mode, machine 1 has no angle state and the others' angles are relative to it.
    """
    n = len(par["M"])
    wb, M, D = par["wb"], par["M"], par["D"]
    Tdo, KA, TA = par["Tdo"], par["KA"] * ka_scale, par["TA"]
    ns = 4 * n
    iD, iW, iE, iF = (np.arange(n) * 4 + j for j in range(4))
    A = np.zeros((ns, ns))
    A[iD, iW] = wb
    A[np.ix_(iW, iD)] = -K["K1"] / M[:, None]
    A[np.ix_(iW, iE)] = -K["K2"] / M[:, None]
    A[iW, iW] -= D / M
    A[np.ix_(iE, iE)] = -K["K3"] / Tdo[:, None]
    A[np.ix_(iE, iD)] = -K["K4"] / Tdo[:, None]
    A[iE, iF] = 1.0 / Tdo
    A[np.ix_(iF, iD)] = -(KA / TA)[:, None] * K["K5"]
    A[np.ix_(iF, iE)] = -(KA / TA)[:, None] * K["K6"]
    A[iF, iF] = -1.0 / TA
    B = np.zeros((ns, 2 * n))
    B[iF, np.arange(n)] = KA / TA
    B[iW, n + np.arange(n)] = 1.0 / M
    C_spd = np.zeros((n, ns))
    C_spd[np.arange(n), iW] = 1.0
    C_pe = np.zeros((n, ns))
    C_pe[:, iD] = K["K1"]
    C_pe[:, iE] = K["K2"]
    if reference_mode:
        return A, B, C_spd, C_pe
    # relative angles x_rel = T x (delta_k - delta_1 for k >= 2, delta_1 dropped).  K1, K4 and K5
    # have zero row sums (Pe, Id and Vt depend on angle differences only), so A x = A Tp x_rel
    # for x = Tp x_rel + delta_1 (1 on every angle) and A_rel = T A Tp exactly.
    keep = [i for i in range(ns) if i != iD[0]]
    T = np.eye(ns)[keep]
    for k in range(1, n):
        T[keep.index(iD[k]), iD[0]] = -1.0
    Tp = np.eye(ns)[:, keep]
    return T @ A @ Tp, T @ B, C_spd @ Tp, C_pe @ Tp


#: what `power_system` guarantees at every operating point (it redraws until they hold)
EM_FREQUENCY_HZ = (0.1, 2.0)  # every electromechanical mode
INTER_AREA_HZ = (0.1, 0.8)  # electromechanical modes classified inter-area
EM_DAMPING = (-0.05, 0.12)  # damping ratio of every electromechanical mode
OTHER_MODES_MAX_REAL = -1e-3  # every other mode (but the reference mode) is stable


def _modes(A, kinds, machine, area_of_machine, M, reference_mode: bool) -> list[dict]:
    """Mode table: one row per eigenvalue with Im >= 0, kind in {"reference", "local",
    "inter-area", "other"}. Electromechanical = complex, with more than half of its (normalised,
    absolute) participation in angle and speed states; inter-area = the areas' centres of inertia
    take part (|sum over areas of sum_k M_k v_k| >= half of sum_k M_k |v_k|, v = speed shape)."""
    ev, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    P = np.abs(V * W.T)
    P = P / P.sum(axis=0, keepdims=True)
    mech = np.isin(np.array(kinds), ("delta", "omega"))
    spd_rows = [i for i, k in enumerate(kinds) if k == "omega"]
    spd_machine = np.array([machine[i] for i in spd_rows])
    n_areas = int(area_of_machine.max()) + 1
    ref = int(np.argmin(np.abs(ev))) if reference_mode else -1
    rows = []
    for i, lam in enumerate(ev):
        if lam.imag < 0:
            continue
        part = float(P[mech, i].sum())
        kind = "other"
        if i == ref:
            kind = "reference"
        elif lam.imag > 1e-6 and part > 0.5:
            kind = "local"
            if n_areas > 1:
                v = V[spd_rows, i] * M[spd_machine]
                coi = sum(abs(v[area_of_machine[spd_machine] == a].sum()) for a in range(n_areas))
                if coi >= 0.5 * np.abs(v).sum():
                    kind = "inter-area"
        mag = abs(lam)
        rows.append({
            "eigenvalue": complex(lam),
            "frequency_hz": float(lam.imag / (2 * math.pi)),
            "damping": float(-lam.real / mag) if mag > 0 else 1.0,
            "kind": kind,
            "mechanical_participation": part,
            "dominant_machines": tuple(int(k) + 1 for k in np.argsort(
                -np.bincount(machine, weights=P[:, i], minlength=len(M)))[:3]),
        })
    order = {"reference": 0, "inter-area": 1, "local": 2, "other": 3}
    rows.sort(key=lambda r: (order[r["kind"]], r["frequency_hz"], r["eigenvalue"].real))
    return rows


@dataclass
class PowerSystem:
    """What `power_system` returns: the plants by operating point and the data behind them.

    ``plants[op]`` is a `hinf_opt.Plant` with inputs ``vref1..vrefN, pm1..pmN``, outputs
    ``spd1..spdN`` (and ``pe1..peN``) and states ``mac<k>.delta, mac<k>.omega, mac<k>.eqp,
    mac<k>.efd`` (``mac<k>.delta_rel1`` = delta_k - delta_1 without the reference mode), the same
    names at every operating point. ``modes[op]`` is the mode table (see `_modes`);
    ``reference_eigenvalue[op]`` the eigenvalue of the reference-angle mode (None without it).
    """

    plants: dict[str, Plant]
    modes: dict[str, list[dict]]
    reference_eigenvalue: dict[str, complex | None]
    machines: dict[str, np.ndarray]
    operating_points: dict[str, dict[str, Any]]
    area_of_machine: np.ndarray
    network: dict[str, Any]
    seed: Any
    draws: int
    settings: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, op: str) -> Plant:
        return self.plants[op]

    def electromechanical(self, op: str) -> list[dict]:
        return [r for r in self.modes[op] if r["kind"] in ("local", "inter-area")]


def _resolve_ops(operating_points) -> dict[str, dict[str, Any]]:
    if isinstance(operating_points, str):
        operating_points = (operating_points,)
    if isinstance(operating_points, Mapping):
        items = list(operating_points.items())
    else:
        items = []
        for name in operating_points:
            if name not in OPERATING_POINTS:
                raise ValueError(f"unknown operating point {name!r}; presets: "
                                 f"{', '.join(OPERATING_POINTS)} (or pass a mapping name -> "
                                 "{'load': ..., 'exciter_gain': ..., 'outage': ...})")
            items.append((name, OPERATING_POINTS[name]))
    if not items:
        raise ValueError("operating_points is empty")
    out = {}
    for name, spec in items:
        spec = dict(spec)
        unknown = set(spec) - {"load", "exciter_gain", "outage"}
        if unknown:
            raise ValueError(f"operating point {name!r}: unknown key(s) {sorted(unknown)}; "
                             "known: load, exciter_gain, outage")
        load = float(spec.get("load", 0.7))
        gain = float(spec.get("exciter_gain", 1.0))
        if not 0.05 <= load <= 1.2:
            raise ValueError(f"operating point {name!r}: load must be in 0.05..1.2 (total load "
                             f"/ total rating), got {load}")
        if not 0.1 <= gain <= 10:
            raise ValueError(f"operating point {name!r}: exciter_gain must be in 0.1..10, "
                             f"got {gain}")
        out[str(name)] = {"load": load, "exciter_gain": gain,
                          "outage": bool(spec.get("outage", False))}
    return out


def _operating_point(par, net, spec, reference_mode, electrical_power):
    """One operating point: power flow, K matrices, state space, checks. None if it fails."""
    S = par["S"]
    P_tot = spec["load"] * S.sum()
    Ybus = _ybus(net, P_tot * net.load_weight, spec["outage"])
    Yr, Mv = _reduce(Ybus, net.gen_bus, par["xdp"])
    share = S * par["dispatch"]
    share = share / share.sum()
    P_set = P_tot * share
    for _ in range(30):  # distributed slack: every machine takes its share of the actual load
        pf = _power_flow(Yr, P_set, par["V_set"], par["xd"], par["xdp"])
        if pf is None:
            return None
        delta, Eq = pf
        K = _k_matrices(Yr, Eq, delta, par["xd"], par["xdp"])
        P_set = K["Pe"].sum() * share
        if np.max(np.abs(K["Pe"] - P_set)) < 1e-10 * P_set.sum():
            break
    else:
        return None
    Efd = Eq + (par["xd"] - par["xdp"]) * K["Id"]
    V_bus = Mv @ K["E"]
    V_load = np.abs(V_bus[net.load_bus])
    if (np.ptp(delta) > math.radians(90) or np.any(Efd < 0.5) or np.any(Efd > 3.5)
            or np.any(V_load < 0.9) or np.any(V_load > 1.1) or np.any(K["Pe"] < 0.05 * S)):
        return None
    A, B, C_spd, C_pe = _state_matrices(K, par, spec["exciter_gain"], reference_mode)
    C = np.vstack([C_spd, C_pe]) if electrical_power else C_spd
    data = {"P": K["Pe"], "delta": delta, "Eq": Eq, "Efd": Efd, "Vt": K["Vt"],
            "V_load": V_load, "Y_reduced": Yr, **{f"K{i}": K[f"K{i}"] for i in range(1, 7)}}
    return A, B, C, data


def power_system(seed, machines: int, *, operating_points=("light", "heavy"),
                 reference_mode: bool = True, electrical_power: bool = False,
                 f_base: float = 60.0, areas: int | None = None,
                 max_draws: int = 500) -> PowerSystem:
    """A multi-machine small-signal power-system model at several operating points.

    Per machine k: swing equation ``d delta_k/dt = w_b omega_k``,
    ``M_k d omega_k/dt = pm_k - Pe_k - D_k omega_k``; flux decay
    ``T'do_k dE'q_k/dt = Efd_k - E'q_k - (x_d - x'_d)_k I_d,k``; a fast static exciter
    ``T_A dEfd_k/dt = -Efd_k + K_A (vref_k - V_t,k)``. The network (random, connected: a
    step-up transformer per machine, areas built on random spanning trees, 1 + (machines in
    area)//3 constant-impedance loads per area, weak double-circuit ties between areas; two or
    more areas from 4 machines on) is Kron-reduced to the machines' internal nodes (no
    transient saliency, x_q = x'_d), a power flow with machine 1 as the slack and every terminal
    voltage held gives the operating point, and the linearisation is the multi-machine
    Heffron-Phillips model ``dPe = K1 ddelta + K2 dE'q``, ``dVt = K5 ddelta + K6 dE'q``,
    ``(x_d - x'_d) dI_d = (K3 - I) dE'q + K4 ddelta`` with analytic Jacobians.

    Parameters are drawn per seed: machine ratings 0.6..1.8 (system base), H 3..8 s, D 0.5..8
    pu (it stands for the damper windings the flux-decay model lacks), x_d 1.4..2.0, x'_d
    0.22..0.35 (machine base), step-up transformers 0.15, T'do 4..9 s, K_A 50..200, T_A
    0.01..0.05 s, terminal voltages 1.00..1.05; area lines 0.02..0.10 (R/X = 0.1), ties
    `TIE_X` x (1/rating_a + 1/rating_b) per circuit, load power factors 0.96..0.995, loads
    spread unevenly over areas (so the ties carry power), dispatch proportional to rating
    (x 0.85..1.15) with a distributed slack. The whole draw is repeated (deterministically,
    at most ``max_draws`` times) until every operating point has a converged power flow within
    limits (internal angle spread <= 90 deg, 0.5 <= Efd <= 3.5, load voltages 0.9..1.1, no
    machine below 5 % of rating), exactly ``machines - 1`` electromechanical modes, each in
    `EM_FREQUENCY_HZ` with damping in `EM_DAMPING` (inter-area ones in `INTER_AREA_HZ`), and
    every other mode stable (Re < `OTHER_MODES_MAX_REAL`) but the reference mode. Typical
    result (seeds 0-4, 2..16 machines, light/heavy): local modes 1.1..1.9 Hz at damping
    -0.016..0.045 (median 0.018 light, 0.007 heavy), inter-area modes 0.45..0.8 Hz at
    -0.001..0.086 (median 0.04 / 0.033); 1..28 draws, at most ~1 s.
    Machines are split into ``areas`` (default: 1 below 4 machines, else min(4, max(2, n//3)))
    in index order; ``f_base`` sets w_b = 2 pi f_base; ``electrical_power`` adds outputs
    ``pe<k>`` = K1 ddelta + K2 dE'q.

    With ``reference_mode=True`` the angles are absolute: Pe, I_d and V_t depend on angle
    differences only, so K1, K4, K5 have zero row sums, the synchronising matrix is singular and
    A has an eigenvalue at 0 (to rounding) whose eigenvector is "all angles up by the same
    amount": unobservable from the speeds and unmoved by any speed-input PSS. With
    ``reference_mode=False`` angles are relative to machine 1 and that eigenvalue is gone.

    Operating points are preset names (`OPERATING_POINTS`: light, nominal, heavy, weak) or a
    mapping ``name -> {"load": total load / total rating, "exciter_gain": scale of every K_A,
    "outage": take the strongest tie circuit out}``; they change the loading (so K1..K6, i.e.
    synchronising and damping torques) and optionally exciter gains and the network, never the
    state or signal names.
    """
    n = count_arg(machines, "machines", 2, 16)
    ops = _resolve_ops(operating_points)
    if areas is None:
        n_areas = 1 if n < 4 else min(4, max(2, n // 3))
    else:
        n_areas = count_arg(areas, "areas", 1, n)
    rng = family_rng(seed, 2, n, n_areas)
    states, kinds, machine_of = [], [], []
    for k in range(n):
        for kind in ("delta", "omega", "eqp", "efd"):
            if kind == "delta" and not reference_mode:
                if k == 0:
                    continue
                name = f"mac{k + 1}.delta_rel1"
            else:
                name = f"mac{k + 1}.{kind}"
            states.append(name)
            kinds.append(kind)
            machine_of.append(k)
    machine_of = np.array(machine_of)
    inputs = [f"vref{k + 1}" for k in range(n)] + [f"pm{k + 1}" for k in range(n)]
    outputs = [f"spd{k + 1}" for k in range(n)]
    if electrical_power:
        outputs += [f"pe{k + 1}" for k in range(n)]
    for draw in range(1, max_draws + 1):
        par = _draw_machines(rng, n, f_base)
        net = _draw_network(rng, n, n_areas, par["S"])
        plants, modes, ref_eig, op_data = {}, {}, {}, {}
        for op, spec in ops.items():
            res = _operating_point(par, net, spec, reference_mode, electrical_power)
            if res is None:
                break
            A, B, C, data = res
            table = _modes(A, kinds, machine_of, net.area_of_machine, par["M"], reference_mode)
            if not _acceptable(table, n):
                break
            plants[op] = Plant(A, B, C, np.zeros((C.shape[0], B.shape[1])), state_names=states,
                               input_names=inputs, output_names=outputs,
                               name=f"power_system(seed={seed}, machines={n})[{op}]")
            modes[op] = table
            ref = [r["eigenvalue"] for r in table if r["kind"] == "reference"]
            ref_eig[op] = ref[0] if ref else None
            op_data[op] = {**spec, **data}
        else:
            return PowerSystem(
                plants=plants, modes=modes, reference_eigenvalue=ref_eig,
                machines={k: v for k, v in par.items() if k not in ("wb",)},
                operating_points=op_data, area_of_machine=net.area_of_machine + 1,
                network={"n_buses": net.n_buses, "lines": list(net.lines),
                         "load_bus": net.load_bus, "load_weight": net.load_weight,
                         "q_ratio": net.q_ratio, "outage_line": _outage_line(net)},
                seed=seed, draws=draw,
                settings={"machines": n, "areas": n_areas, "reference_mode": reference_mode,
                          "electrical_power": electrical_power, "f_base": f_base,
                          "omega_base": par["wb"]})
    raise RuntimeError(f"power_system(seed={seed!r}, machines={n}): no draw in {max_draws} met "
                       f"the specification at operating points {list(ops)}; try another seed or "
                       "milder operating points")


def _acceptable(table, n) -> bool:
    em = [r for r in table if r["kind"] in ("local", "inter-area")]
    if len(em) != n - 1:
        return False
    for r in em:
        if not EM_FREQUENCY_HZ[0] <= r["frequency_hz"] <= EM_FREQUENCY_HZ[1]:
            return False
        if not EM_DAMPING[0] <= r["damping"] <= EM_DAMPING[1]:
            return False
        if r["kind"] == "inter-area" and not (
                INTER_AREA_HZ[0] <= r["frequency_hz"] <= INTER_AREA_HZ[1]):
            return False
    return all(r["eigenvalue"].real < OTHER_MODES_MAX_REAL for r in table if r["kind"] == "other")
