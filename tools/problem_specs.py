"""The optimisation set-ups of the thesis scripts (App. D-I), as stored in models/*.json.

Read from the scripts line by line (see shared/reference/CASES.md); every quirk is said in a note.
"""

PSS_CHANNEL = [{"inputs": ["w1"], "outputs": ["z2", "z6"], "name": "w1->[z2;z6]"}]
ESKOM_CHANNELS = [{"inputs": ["w1"], "outputs": ["z1", "z5"], "name": "T11"},
                  {"inputs": ["w2"], "outputs": ["z2", "z6"], "name": "T22"}]
GRID_D = {"logspace": [0.01, 1.5, 200], "printed": "w=logspace(0.01,1.5,200)"}
GRID_G = {"logspace": [-2.5, 2.2, 20000], "printed": "w=logspace(-2.5,2.2,20000)"}

GRID_WIDE = {"logspace": [-2, 2.2, 400]}

PROBLEMS = {
    "smib": {
        "thesis": {
            "source": "App. D.3 (SQP with MATLAB constr)",
            "loops": {"pss": {"structure": {"type": "Polynomial", "args": {"num_order": 2,
                                                                           "den_order": 2},
                                            "bounds": {"k": [0, 20], "a1": [0, 100],
                                                       "a2": [0, 100], "b1": [0, 100],
                                                       "b2": [0, 100]}},
                              "x0": [1, 12, 23, 12, 2.3]}},
            "channels": PSS_CHANNEL, "grid": GRID_D, "min_damping": 0.274,
            "notes": [
                "The script bounds only the gain x(1) in [0, 20]; the coefficient bounds [0, 100] "
                "are ours (the multistart needs a box; every thesis design lies inside).",
                "Degenerate as printed: the PSS is fed w1 - y2, so the channel w1 -> [z2; z6] is "
                "[-W1 T; W3 T] and K = 0 gives objective 0: only the damping floor makes the "
                "problem meaningful. The grid starts at 1.023 rad/s, so a controller pole near s = 0 "
                "is invisible to it: variant 'well_posed' adds the exact norm band down to 0.01 "
                "rad/s via a wider grid."],
        },
        "well_posed": {
            "source": "ours: App. D.3 on a grid that covers the controller's low-frequency poles",
            "loops": {"pss": {"structure": {"type": "Polynomial", "args": {"num_order": 2,
                                                                           "den_order": 2},
                                            "bounds": {"k": [0, 20], "a1": [0, 100],
                                                       "a2": [0, 100], "b1": [0, 100],
                                                       "b2": [0, 100]}},
                              "x0": [1, 12, 23, 12, 2.3]}},
            "channels": PSS_CHANNEL, "grid": {"logspace": [-2, 2, 400]}, "min_damping": 0.274,
            "notes": ["Same as 'thesis' but the grid spans 0.01..100 rad/s, so designs that put "
                      "a pole below the thesis grid's 1.023 rad/s are not rewarded."],
        },
    },
    "wscc_3m9b": {
        "constrained": {
            "source": "App. F.3 (PBIL, 22 bits, LR 0.1, MP 0.02, MS 0.05, 30 x 100)",
            "loops": {"pss": {"structure": {"type": "LeadLag", "args": {"stages": 2},
                                            "bounds": {"T1": [0, 100], "T2": [0, 100],
                                                       "T3": [1e-4, 100], "T4": [1e-4, 100],
                                                       "kG": [0, 20]}}}},
            "channels": PSS_CHANNEL, "grid": GRID_D, "min_damping": 0.202,
            "pbil": {"bits": 22, "learning_rate": 0.1, "mutation_prob": 0.02,
                     "mutation_shift": 0.05, "population": 30, "generations": 100},
            "notes": ["Time constants in [0, 100] in the script; the denominator's are kept >= 1e-4 "
                      "so that the realisation stays proper (T3 T4 divides).",
                      "The script has no fixed damping threshold: a sample replaces the "
                      "generation's best only if it is stable with a lower norm AND a higher "
                      "minimum damping. Our floor 0.202 is the thesis PBIL design's damping; "
                      "override with min_damping (the thesis SQP design has 0.2494).",
                      "Mutation shift: the script uses the learning rate (0.1) as the shift; "
                      "Table 13 lists MS = 0.05, which we use."],
        },
        "unconstrained": {
            "source": "App. G.3 (PBIL, 30 x 100; keeps only samples with objective >= 1 and a "
                      "stable loop)",
            "loops": {"pss": {"structure": {"type": "LeadLag", "args": {"stages": 2},
                                            "bounds": {"T1": [0, 100], "T2": [0, 100],
                                                       "T3": [1e-4, 100], "T4": [1e-4, 100],
                                                       "kG": [0, 100]}}}},
            "channels": PSS_CHANNEL, "grid": GRID_G, "min_damping": None,
            "objective_lower_bound": 1.0,
            "pbil": {"bits": 22, "learning_rate": 0.1, "mutation_prob": 0.02,
                     "mutation_shift": 0.05, "population": 30, "generations": 100},
            "notes": ["No damping floor; the script's 'norm >= 1' rule is kept as an objective "
                      "lower bound (K = 0 gives objective 0 on this channel).",
                      "As printed the script calls [z,opdamp]=pbilobjunc(xx), so 'opdamp' is the "
                      "norm and no stability test is made; we read the intended F-style call: "
                      "stable, norm >= 1, smallest norm."],
        },
        "well_posed": {
            "source": "ours: App. F.3 on a grid that covers the controller's low-frequency poles",
            "loops": {"pss": {"structure": {"type": "LeadLag", "args": {"stages": 2},
                                            "bounds": {"T1": [0, 100], "T2": [0, 100],
                                                       "T3": [1e-4, 100], "T4": [1e-4, 100],
                                                       "kG": [0, 20]}}}},
            "channels": PSS_CHANNEL, "grid": GRID_WIDE, "min_damping": 0.202,
            "pbil": {"bits": 22, "learning_rate": 0.1, "mutation_prob": 0.02,
                     "mutation_shift": 0.05, "population": 30, "generations": 100},
            "notes": ["The thesis grid starts at 1.023 rad/s: designs with a pole near s = 0 "
                      "(a time constant at 100 s) look good on it but have an exact norm of "
                      "20-40 at DC. This grid spans 0.01..158 rad/s."],
        },
    },
    "eskom_2pss": {
        "thesis": {
            "source": "App. H.3 (PBIL 80 x 80, 6 variables)",
            "loops": {"pss1": {"structure": {"type": "FirstOrder", "args": {},
                                             "bounds": {"k": [1e-3, 100], "a": [2e-4, 20],
                                                        "b": [2e-4, 20]}}},
                      "pss2": {"structure": {"type": "FirstOrder", "args": {},
                                             "bounds": {"k": [1e-5, 100], "a": [1e-5, 20],
                                                        "b": [1e-5, 20]}}}},
            "channels": ESKOM_CHANNELS, "grid": GRID_G, "min_damping": 0.2342,
            "selection": "max_min_damping",
            "pbil": {"bits": 22, "learning_rate": 0.1, "mutation_prob": 0.02,
                     "mutation_shift": 0.05, "population": 80, "generations": 80},
            "notes": ["Degenerate objective: T11 and T22 peak at DC at W1(0) = 1000 times a "
                      "sensitivity that no controller moves (999.79 with no PSS); see variant "
                      "'well_posed'.",
                      "The script keeps the sample with the largest minimum damping: in effect it "
                      "maximises damping and only records the norm. As an optimisation problem we "
                      "minimise the norm subject to the thesis design's damping (0.2342); the "
                      "objective is dominated by the DC value of W1 = 1000 (999.79 with no PSS).",
                      "Lower bounds 1e-3 (gain) and 2e-4 (zero, pole): the script adds 1e-5 before "
                      "scaling by 100 or 20."],
        },
    },
    "eskom_pss_gov": {
        "thesis": {
            "source": "App. I.3 (PBIL 80 x 80)",
            "loops": {"pss": {"structure": {"type": "SecondOrder", "args": {},
                                            "bounds": {"k": [1e-3, 100], "a": [1e-3, 100],
                                                       "b": [1e-3, 100], "c": [1e-3, 100],
                                                       "d": [1e-3, 100]}}},
                      "governor": {"structure": {"type": "Governor", "args": {},
                                                 "bounds": {"k": [1e-3, 100], "a": [1e-3, 100],
                                                            "b": [1e-3, 100],
                                                            "c": [1e-3, 100]}}}},
            "channels": ESKOM_CHANNELS, "grid": GRID_G, "min_damping": 0.2141,
            "selection": "max_min_damping",
            "pbil": {"bits": 22, "learning_rate": 0.1, "mutation_prob": 0.02,
                     "mutation_shift": 0.05, "population": 80, "generations": 80},
            "notes": ["The printed script passes pss=[pss1 pss4 pss5] and gov=[gov1 gov2 gov4] "
                      "(3 of 5 and 3 of 4 parameters; it would stop with an index error), so it "
                      "cannot be what produced the thesis result; we tune all 9 decoded variables.",
                      "Lower bounds 1e-3: the script adds 1e-5 before scaling by 100.",
                      "The script keeps the sample with the largest minimum damping (floor 0.01, "
                      "later ties win); we minimise the norm subject to the thesis design's "
                      "damping 0.2141."],
        },
    },
    "ch3_siso": {
        "thesis": {
            "source": "App. E.2 (PBIL 60 x 150, 17 variables; the 17th, gamma, is inert)",
            "loops": {"K": {"structure": {"type": "GainZerosPoles",
                                          "args": {"real_zeros": 5, "zero_pairs": 1,
                                                   "real_poles": 6, "pole_pairs": 1},
                                          "bounds": {"k": [0, 500], "zp1_re": [0, 20],
                                                     "zp1_im": [0, 15], "z1": [0, 300],
                                                     "z2": [0, 300], "z3": [0, 300],
                                                     "z4": [0, 300], "z5": [0, 300],
                                                     "pp1_re": [0, 20], "pp1_im": [0, 15],
                                                     "p1": [0, 20], "p2": [0, 15],
                                                     "p3": [0, 300], "p4": [0, 300],
                                                     "p5": [0, 300], "p6": [0, 300]}}}},
            "channels": [{"inputs": ["w1"], "outputs": ["z1", "z3"], "name": "T11"}],
            "grid": GRID_G, "min_damping": 0.149,
            "pbil": {"bits": 22, "learning_rate": 0.1, "mutation_prob": 0.02,
                     "mutation_shift": 0.05, "population": 60, "generations": 150},
            "notes": ["Damping floor: the plant's own minimum damping (0.149), as the script. The "
                      "script also accepts only samples with damping < 0.25 (App. E.2.3, OCR line "
                      "6598; three nested ifs with one body printed): not used here.",
                      "Script order xZ(1..16) = [zp1_re, zp1_im, z1..z4, pp1_re, pp1_im, p1..p6, k, "
                      "z5]; bounds as scaled there (qd*(20), qd*(15), qd*(300), kG = qd*(500)).",
                      "The script's gamma scales W1's numerator and denominator alike: inert, "
                      "dropped."],
        },
    },
}


def _well_posed(case):
    import copy

    spec = copy.deepcopy(PROBLEMS[case]["thesis"])
    spec["source"] = "ours: " + spec["source"] + ", W3 T channels only"
    spec["channels"] = [{"inputs": ["w1"], "outputs": ["z5"], "name": "W3T11"},
                        {"inputs": ["w2"], "outputs": ["z6"], "name": "W3T22"}]
    spec["notes"] = ["The thesis objective max(||T11||, ||T22||) is the DC value of W1 S, "
                     "W1(0) = 1000 times a sensitivity near 1 that no controller moves (999.79 "
                     "with no PSS; even on 1..158 rad/s it is W1 at the band edge). This variant "
                     "keeps the part the controllers do move, the weighted complementary "
                     "sensitivities W3 T of both loops, under the same damping floor (K = 0 "
                     "gives 0 here, so the floor is what makes it meaningful, as for SMIB)."]
    return spec


for _c in ("eskom_2pss", "eskom_pss_gov"):
    PROBLEMS[_c]["well_posed"] = _well_posed(_c)
