"""Static output feedback on an open-loop unstable MIMO plant (a seeded random
`hinf_opt.cases.families.random_sof` instance): K is a constant 2 x 3 matrix of sign-indefinite gains,

    minimise  max_w sigma_max(T_zw(jw))   subject to   the closed loop strictly stable,

the COMPleib-style benchmark problem.  Both the IPOPT multistart and PBIL.hybrid must return a
stable closed loop: PBIL searches the gains linearly over [-b, b] (a log search would miss every
negative gain), and every feasible design is checked against its exact H-infinity norm.

Run:  python examples/sof_unstable.py [--seed N]
"""

from __future__ import annotations

import argparse
import sys

import hinf_opt as ho
from hinf_opt.cases.families import random_sof


def build(seed: int = 3, n_states: int = 12) -> ho.Problem:
    sof = random_sof(seed, n_states, 2, 3)
    gp = sof.plant
    return ho.Problem(gp, [sof.loop],
                      objective=ho.Hinf(gp.exogenous, gp.performance, grid=sof.grid),
                      constraints=[ho.Stable(margin=1e-3)], name=f"sof_{seed}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    prob = build(args.seed)
    print(prob.describe())
    sqp = ho.IpoptMultistart(starts=8, seed=1).solve(prob)
    ga = ho.PBIL.hybrid(population=30, generations=40, seed=1, progress=False,
                        polish_starts=0).solve(prob)  # candidates only: beside the multistart
    print(ho.compare([sqp, ga]))
    for r in (sqp, ga):
        print(r.summary())
    return 0 if sqp.feasible and ga.feasible else 1


if __name__ == "__main__":
    sys.exit(main())
