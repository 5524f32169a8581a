"""Four PSS on a synthetic four-machine power system, tuned against two operating points.

The plant is `hinf_opt.cases.families.power_system(seed=1, machines=4)`: a Heffron-Phillips style
multi-machine model with lightly damped local and inter-area modes and the system's
reference-angle mode (an eigenvalue at 0 that no PSS moves: the angles are absolute, the speeds
do not see it).  Each machine gets the same kind of PSS, from its speed to its voltage
reference: washout 10 s and two *identical* lead-lag stages (``tie_stages=True``: T2 = T1,
T4 = T3), gain kG.

    minimise   max over {light, heavy} of  max_w sigma_max( W(jw) T_{pm -> speed}(jw) )   (4x4)
    subject to damping >= 0.15 for every mode with 0.6 <= |Im| <= 16 rad/s (both models)
               closed loop stable with margin 1e-4 (both models)
               the reference mode left out of both, and listed in the result

Run:  python examples/four_machine.py [--quick]
"""

from __future__ import annotations

import argparse
import sys

import hinf_opt as ho
from hinf_opt.cases.families import power_system_problem
from hinf_opt.model.structures import LeadLag


def build(seed: int = 1, grid_points: int = 200) -> ho.Problem:
    data = power_system_problem(seed, 4, operating_points=("light", "heavy"),
                                grid_points=grid_points)
    pss = LeadLag(stages=2, washout=10.0, tie_stages=True, kG=(0.0, 50.0), T1=(0.01, 3.0),
                  T3=(0.01, 1.0))
    loops = [ho.Loop(lp.measurements, lp.controls, lp.name, pss) for lp in data["loops"]]
    ch = data["channel"]
    zeta, band = data["damping"]["zeta_min"], data["damping"]["band"]
    return ho.Problem(
        data["plants"], loops,
        objective=ho.Hinf(ch["inputs"], ch["outputs"], grid=data["grid"]),
        constraints=[ho.Damping(zeta, band=band, exclude_fixed=True),
                     ho.Stable(margin=1e-4, exclude_fixed=True)],
        name="four_machine")


def solve(prob: ho.Problem, *, quick: bool = False, seed: int = 1):
    # refine=2: the exact peaks join the grid until the sampled objective is the true norm
    sqp = ho.IpoptMultistart(starts=4 if quick else 16, seed=seed, refine=2).solve(prob)
    # polish_starts=0: the polish starts from PBIL's candidates only (the local multistart is
    # `sqp` beside it; by default the hybrid would also polish from that multistart's starts)
    ga = ho.PBIL.hybrid(population=20 if quick else 30, generations=25 if quick else 60,
                        seed=seed, progress=False, refine=2, polish_starts=0).solve(prob)
    return sqp, ga


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small budgets (about a minute)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    prob = build()
    print(prob.describe())
    sqp, ga = solve(prob, quick=args.quick, seed=args.seed)
    print(ho.compare([sqp, ga]))
    for r in (sqp, ga):
        print(r.summary())
        for f in r.fixed_modes:
            print(f"  fixed mode left out on {f['model']}: {complex(*f['eigenvalue']):.3g} "
                  f"({f['kind']})")
    return 0 if sqp.feasible and ga.feasible else 1


if __name__ == "__main__":
    sys.exit(main())
