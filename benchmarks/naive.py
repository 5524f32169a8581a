"""The naive baseline: one candidate evaluated with python-control only (what a hand-rolled
script does): controller transfer functions -> state space -> LFT with the generalised plant ->
frequency response on the grid -> sigma-max per channel; closed-loop poles -> damping."""

import warnings

import control
import numpy as np


def make_naive(problem):
    gp = problem.plant
    S_y = np.zeros((len(problem.loops), gp.n_y))
    S_u = np.zeros((gp.n_u, len(problem.loops)))
    for i, lp in enumerate(problem.loops):
        S_y[i, gp.measurement_index(lp.measurements)[0]] = 1
        S_u[gp.control_index(lp.controls)[0], i] = 1
    P = control.ss(gp.A, np.hstack([gp.B1, gp.B2 @ S_u]), np.vstack([gp.C1, S_y @ gp.C2]),
                   np.block([[gp.D11, gp.D12 @ S_u], [S_y @ gp.D21, S_y @ gp.D22 @ S_u]]))
    chans = [(gp.exogenous_index(c.inputs), gp.performance_index(c.outputs))
             for c in problem.channels]
    n = len(problem.loops)
    w = problem.grid

    def evaluate(theta):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Ks = [control.ss(lp.structure.tf(th)) for lp, th in
                  zip(problem.loops, problem.split(theta))]
            K = Ks[0] if n == 1 else control.append(*Ks)
            T = P.lft(K, n, n)
            H = np.moveaxis(T.frequency_response(w).frdata, -1, 0)
            f = max(np.linalg.svd(H[:, iz][:, :, iw], compute_uv=False)[:, 0].max()
                    for iw, iz in chans)
            lam = T.poles()
            zeta = -lam.real / np.abs(lam)
        return f, zeta.min()

    return evaluate
