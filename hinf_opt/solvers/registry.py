"""The solvers by name, once: what ``hinf-opt tune --solver`` and ``hinf-opt bench --solvers``
accept, in the order the reports list them.  How each command builds a solver from a name is its
own (`cli.tune.build_solver`: the user's settings; `bench.solvers.run_solver`: an evaluation
budget), but both take the names, and the facts below, from here."""

from __future__ import annotations

__all__ = ["SOLVERS", "NAMES", "RESUMABLE", "LOCAL", "POLISHED"]

#: name -> what it is (the class behind it and how it is set up)
SOLVERS = {
    "ipopt": "IpoptMultistart: the epigraph NLP on the sampled grid from seeded starts (SQP)",
    "bfgs": "BFGS: the nonsmooth BFGS-SQP on the exact norm from seeded starts, then from "
            "perturbations of the best ending",
    "pbil": "PBIL: the thesis' population-based incremental learning",
    "pbil+ipopt": "PBIL.hybrid: PBIL's global search, then IPOPT from its best designs and "
                  "from IPOPT's own starts",
    "pbil+bfgs": "PBIL.hybrid(polish_solver='bfgs'): PBIL, then BFGS from its best designs and "
                 "from BFGS's own starts",
    "cmaes": "CMAES: CMA-ES with IPOP restarts",
    "de": "DifferentialEvolution: scipy's differential evolution",
}
NAMES = tuple(SOLVERS)
#: the local multistart solvers (they take a number of starts)
LOCAL = ("ipopt", "bfgs")
#: PBIL with or without a polish (they take a population and generations, and a polish)
POLISHED = ("pbil", "pbil+ipopt", "pbil+bfgs")
#: the runs `hinf-opt tune --resume` can continue from a checkpoint
RESUMABLE = LOCAL + POLISHED
