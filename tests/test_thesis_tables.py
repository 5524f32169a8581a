"""The thesis eigenvalue tables, reproduced from the model files.

Tolerance: each tabulated eigenvalue's nearest computed eigenvalue within 1 % relative
(|l_computed - l_thesis| / |l_thesis|).  The thesis prints 3-5 significant figures and its
matrices 2-5; RECONSTRUCTION.md shows by Monte Carlo that 0.1-0.8 % is what that rounding alone
produces.  Tables whose controller is partly fitted rather than read are marked and get the
tolerance their fit achieves (stated per table).
"""

import pytest

from conftest import nearest_relative_errors

# (case, table key, thesis table, tolerance, fitted?)
TABLES = [
    ("smib", "open_loop", "Table 1", 0.01, False),
    ("smib", "conventional", "Table 2", 0.01, False),
    ("smib", "sqp", "Table 4", 0.01, False),
    ("ch3_siso", "open_loop", "Table 5", 0.01, False),
    # gain not printed; 2910 fitted to the gain-dependent poles (RECONSTRUCTION.md: 2.7 %)
    ("ch3_siso", "hinf_optimal", "Table 7", 0.03, True),
    ("wscc_3m9b", "open_loop", "Table 11/14", 0.01, False),
    ("wscc_3m9b", "conventional", "Table 11/14", 0.01, False),
    ("wscc_3m9b", "pbil_constrained", "Table 11", 0.01, False),
    ("wscc_3m9b", "pbil_unconstrained", "Table 14", 0.01, False),
    # numerator's constant term and gain fitted (k = 0.7572, c = 1.800): 0.30 %
    ("wscc_3m9b", "sqp", "Table 11/14", 0.01, True),
    ("eskom_2pss", "open_loop", "Table 16", 0.01, False),
    ("eskom_2pss", "thesis", "Table 17", 0.01, False),
    ("eskom_pss_gov", "open_loop", "Table 16", 0.01, False),
    ("eskom_pss_gov", "thesis", "Table 18", 0.01, False),
]


@pytest.mark.parametrize("case,key,table,tol,fitted", TABLES,
                         ids=[f"{c}-{k}" for c, k, *_ in TABLES])
def test_eigenvalue_table(all_cases, case, key, table, tol, fitted):
    c = all_cases[case]
    t = c.tables[key]
    assert t["table"].startswith(table)
    assert t["fitted"] == fitted
    if key == "open_loop":
        ev = c.plant.poles()
    else:
        ev = c.closed_loop(t["controller"]).eigenvalues()
    err = nearest_relative_errors(ev, t["eig"])
    assert err.max() <= tol, f"{case} {table}: max rel. error {err.max():.3%} (rows: {err})"


def test_every_table_with_eigenvalues_is_checked(all_cases):
    checked = {(c, k) for c, k, *_ in TABLES}
    for name, c in all_cases.items():
        for key, t in c.tables.items():
            if "eig" in t:
                assert (name, key) in checked, f"{name}/{key} has an eigenvalue table no test checks"


def test_ch3_pbil_table_is_marked_not_reproduced(all_cases):
    t = all_cases["ch3_siso"].tables["pbil"]
    assert t["reproduced"] is False and "eig" not in t


def test_closed_loop_eigenvalues_are_plant_plus_controller_order(all_cases):
    c = all_cases["eskom_pss_gov"]
    cl = c.closed_loop("thesis")
    assert cl.eigenvalues().size == c.plant.n_states + 2 + 2
    # weight states are excluded from the damping set but present in the full closed loop
    assert cl.eigenvalues(loop_only=False).size == cl.A.shape[0] > cl.eigenvalues().size
