#!/usr/bin/env python3
"""Build models/*.json from the team's checked transcription of the thesis appendices.

Run once: ``python tools/build_models.py ../shared/reference``.  The numbers come from
``thesis_models.json`` / ``thesis_targets.json`` (see their RECONSTRUCTION.md for every OCR
decision); this script only re-shapes them into hinf_opt's model format, adds the weights, grids
and optimisation set-ups of the thesis scripts (App. D-I), and keeps the provenance with the data.
The generated files are the source of truth afterwards; they are committed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

THESIS = ("PhD dissertation on sub-optimal H-infinity PSS design/tuning with SQP and PBIL "
          "shared/thesis/000_146b7df4be94f908.txt)")

# ---- weights of the thesis scripts (MATLAB augtf rows) -------------------------------------------
PSS_W1 = {"num": list(1000 * np.polymul([0.0144, 1], [0.0144, 1])),
          "den": list(np.polymul([4.547, 1], [4.547, 1])),
          "printed": "numw1=1000*conv([0.0144 1],[0.0144 1]); denw1=conv([4.547 1],[4.547 1])"}
PSS_W2 = {"num": [0.001], "den": [1.0], "printed": "w2=[0.001;1;...]"}
PSS_W3 = {"num": list(0.01 * np.polymul([0.441, 1], [0.441, 1])),
          "den": list(np.polymul([0.00441, 1], [0.00441, 1])),
          "printed": "numw3=0.01*conv([0.441 1],[0.441 1]); denw3=conv([0.00441 1],[0.00441 1])"}
# App. E.2.1 passes w1=gamma*[denw1;numw1], w2=[numw2;denw2], w3=[denw3;numw3]: W1 and W3 are the
# inverted rows, and gamma scales numerator and denominator alike (it has no effect).
CH3_W1 = {"num": [1 / 900, 2 / 30, 1.0], "den": list(np.array([1.0, 2.0, 1.0]) / 100 / 1.5),
          "printed": "numw1=[1 2 1]/100/1.5; denw1=[1/30/30 2/30 1]; w1=gamma*[denw1;numw1]"}
CH3_W2 = {"num": [1 / 100, 1 / 10], "den": [1.0, 1 / 10],
          "printed": "numw2=[1/100 1/10]; denw2=[1 1/10]; w2=[numw2;denw2]"}
CH3_W3 = {"num": [1 / 10, 1.0], "den": [3.16 / 300, 3.16],
          "printed": "numw3=3.16*[1/300 1]; denw3=[1/10 1]; w3=[denw3;numw3]"}

GRID_D = {"logspace": [0.01, 1.5, 200], "printed": "w=logspace(0.01,1.5,200)"}
GRID_G = {"logspace": [-2.5, 2.2, 20000], "printed": "w=logspace(-2.5,2.2,20000)"}

NAME_MAP = {"SMIB": "smib", "Ch3_SISO_example": "ch3_siso", "3M9B": "wscc_3m9b",
            "Eskom_2PSS": "eskom_2pss", "Eskom_PSS_governor": "eskom_pss_gov"}
TARGET_KEY = {"smib": "SMIB", "ch3_siso": "Ch3_SISO_example", "wscc_3m9b": "3M9B",
              "eskom_2pss": "Eskom_2PSS", "eskom_pss_gov": "Eskom_PSS_governor"}


def clean(signal: str) -> str:
    """'dVref_G1 (PSS machine)' -> 'dVref_G1': signal names without spaces."""
    return signal.split(" (")[0].strip()


def tf_of(c):
    if "num" in c:
        return [float(x) for x in c["num"]], [float(x) for x in c["den"]]
    z = [complex(*x) if isinstance(x, list) else x for x in c["zeros"]]
    p = [complex(*x) if isinstance(x, list) else x for x in c["poles"]]
    return list(c["gain"] * np.real(np.poly(z))), list(np.real(np.poly(p)))


def controller_entry(c, loop):
    num, den = tf_of(c)
    e = {"num": num, "den": den}
    for k in ("zeros", "poles", "gain", "printed", "note", "table"):
        if k in c:
            e[k] = c[k]
    return {loop: e}


def main(ref: Path, out: Path):
    models = json.load(open(ref / "thesis_models.json"))
    targets = json.load(open(ref / "thesis_targets.json"))
    for m in models["models"]:
        case = NAME_MAP[m["name"]]
        spec = CASES[case]
        loops = []
        for i, lp in enumerate(m["pss_loops"]):
            entry = {"name": spec["loop_names"][i],
                     "from_output": clean(m["output_names"][lp["from_output"] - 1]),
                     "to_input": clean(m["input_names"][lp["to_input"] - 1]),
                     "sign": lp["sign"]}
            if spec.get("measurement"):
                entry["measurement"] = spec["measurement"][i]
            loops.append(entry)
        controllers = {}
        for key, c in m["controllers"].items():
            if case in ("eskom_2pss", "eskom_pss_gov"):
                continue
            controllers[spec["controller_names"][key]] = {
                "loops": controller_entry(c, spec["loop_names"][0]),
                "table": c.get("table", ""), **({"note": c["note"]} if "note" in c else {})}
        if case in ("eskom_2pss", "eskom_pss_gov"):
            controllers["thesis"] = {"loops": {}, "table": "Table 17" if case == "eskom_2pss" else
                                     "Table 18"}
            for lp, lname in zip(m["pss_loops"], spec["loop_names"]):
                controllers["thesis"]["loops"].update(
                    controller_entry(m["controllers"][lp["controller"]], lname))
        tables = {}
        for key, t in m["tables"].items():
            cname = None if key == "open_loop" else (
                "thesis" if key in ("pss1+pss2", "pss+governor") else spec["controller_names"][key])
            entry = {"table": t["table"], "controller": cname}
            if "eig" in t:
                entry["eig"] = t["eig"]
            if "zeta_wn" in t:
                entry["zeta_wn"] = t["zeta_wn"]
            entry["fitted"] = cname in spec.get("fitted", [])
            entry["reproduced"] = cname not in spec.get("not_reproduced", [])
            tables[cname or "open_loop"] = entry
        tgt = targets["models"][TARGET_KEY[case]]["cases"]
        tdict = {}
        for key, t in tgt.items():
            cname = "none" if key.startswith("open_loop") else (
                "thesis" if key == "__both__" else spec["controller_names"][key])
            sampled = {k[len("sampled_thesis_"):]: v for k, v in t.items()
                       if k.startswith("sampled_thesis_") and not k.endswith("_at_w")}
            tdict[cname] = {"objective": sampled, "hinf_exact": t["hinf_exact"],
                            "peak_frequency": t["peak_w"], "min_damping": t["min_damping_plant_K"],
                            "closed_loop_stable": t["closed_loop_stable"]}
        doc = {
            "format": "hinf_opt.model/1",
            "name": case,
            "title": spec["title"],
            "provenance": {
                "thesis": THESIS,
                "appendix": m["source_appendix"],
                "tables": sorted({t["table"] for t in m["tables"].values()}),
                "transcription": "shared/reference/thesis_models.json (see RECONSTRUCTION.md)",
                "targets": "shared/reference/thesis_targets.json (see CASES.md)",
                "notes": [m["notes"]] if m.get("notes") else [],
            },
            "ocr_corrections": m["ocr_corrections"],
            "plant": {"A": m["A"], "B": m["B"], "C": m["C"], "D": m["D"],
                      "states": m["state_names"], "inputs": [clean(s) for s in m["input_names"]],
                      "outputs": [clean(s) for s in m["output_names"]],
                      "descriptions": {clean(s): s for s in m["input_names"] + m["output_names"]
                                       if clean(s) != s}},
            "loops": loops,
            "weights": spec["weights"],
            "problems": spec["problems"],
            "controllers": controllers,
            "tables": tables,
            "targets": tdict,
        }
        path = out / f"{case}.json"
        path.write_text(json.dumps(doc, indent=1) + "\n")
        print("wrote", path)


PSS_WEIGHTS = {"W1": PSS_W1, "W2": PSS_W2, "W3": PSS_W3,
               "source": "App. D.2/F.2/G.2/H.2/I.2 (same weights on both channels)"}

CASES = {
    "smib": {
        "title": "Single machine infinite bus, one PSS (thesis ch. 2, App. D)",
        "loop_names": ["pss"], "measurement": ["w1 - y2"],
        "controller_names": {"conventional": "conventional", "sqp_suboptimal": "sqp"},
        "weights": PSS_WEIGHTS,
        "problems": {},
    },
    "ch3_siso": {
        "title": "Chapter 3 SISO mixed-sensitivity example (MATLAB Robust Control Toolbox plant, "
                 "App. E)",
        "loop_names": ["K"],
        "controller_names": {"hinf_optimal_zpk_gain_fitted": "hinf_optimal", "pbil_zpk": "pbil"},
        "fitted": ["hinf_optimal"], "not_reproduced": ["pbil"],
        "weights": {"W1": CH3_W1, "W2": CH3_W2, "W3": CH3_W3, "source": "App. E.2.1"},
        "problems": {},
    },
    "wscc_3m9b": {
        "title": "WSCC 3-machine 9-bus system, one PSS on generator 1 (thesis ch. 4, App. F/G)",
        "loop_names": ["pss"], "measurement": ["w1 - y2"],
        "controller_names": {"conventional": "conventional", "pbil_constrained": "pbil_constrained",
                             "pbil_unconstrained": "pbil_unconstrained", "sqp_fitted": "sqp"},
        "fitted": ["sqp"],
        "weights": PSS_WEIGHTS,
        "problems": {},
    },
    "eskom_2pss": {
        "title": "Eskom Natal system, two PSS (Drakensberg, Tutuka) tuned together (ch. 5, App. H)",
        "loop_names": ["pss1", "pss2"],
        "controller_names": {},
        "weights": PSS_WEIGHTS,
        "problems": {},
    },
    "eskom_pss_gov": {
        "title": "Eskom Natal system, PSS and speed governor at Drakensberg tuned together (ch. 5, "
                 "App. I)",
        "loop_names": ["pss", "governor"],
        "controller_names": {},
        "weights": PSS_WEIGHTS,
        "problems": {},
    },
}

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from problem_specs import PROBLEMS  # noqa: E402  (the thesis scripts' set-ups)

    for k, v in PROBLEMS.items():
        CASES[k]["problems"] = v
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/reference"),
         Path(__file__).resolve().parent.parent / "models")
