"""Per start: how often one BFGS start ends within 1 % of the power rule's reference, from the
coordinates probe's ``--per-start`` records (`benchmarks/probe_log_coordinates.py`), and what
that rate means for a multistart of k starts.

    python tools/per_start_table.py MACHINES PROBE.jsonl --refs POWER.jsonl [POWER.jsonl ...]

Per seed and variant: the starts within 1 % of the reference (the best design any method found
at zeta 0.15 that meets 0.20, `bench_bfgs.power_references`) out of those recorded, with the
median ending; then, over the seeds, the expected number of seeds a k-start multistart meets
if its starts hit independently at the observed rate p of each seed (1 - (1 - p)^k summed).
"""
import argparse
import json
import pathlib
import sys
from collections import defaultdict

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_bfgs import power_references  # noqa: E402


def hit_chance(n, h, k):
    """P(at least one of k independent starts hits) at the observed rate h / n."""
    return 1 - (1 - h / n) ** k


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("machines", type=int)
    ap.add_argument("probe", nargs="+")
    ap.add_argument("--refs", nargs="+", required=True)
    ap.add_argument("--ks", default="1,9,20,40")
    args = ap.parse_args(argv)
    refs = power_references(args.machines, args.refs)
    ends = defaultdict(list)  # (variant, seed) -> endings
    for f in args.probe:
        for line in open(f):
            if not line.strip():
                continue
            r = json.loads(line)
            if r["machines"] != args.machines:
                continue
            for name, v in r.items():
                if isinstance(v, dict) and "per_start" in v:
                    ends[(name, r["seed"])] += [float(x) for x in v["per_start"]]
    variants = sorted({n for n, _ in ends})
    seeds = sorted({s for _, s in ends})
    ks = [int(k) for k in args.ks.split(",")]
    print("| seed | reference | " + " | ".join(f"{v}: within 1 % (median, % above)"
                                                for v in variants) + " |")
    print("|---" * (2 + len(variants)) + "|")
    expect = {v: {k: 0.0 for k in ks} for v in variants}
    for s in seeds:
        ref = refs[s][0]
        cells = []
        for v in variants:
            e = sorted(ends.get((v, s), []))
            if not e:
                cells.append("-")
                continue
            h = sum(x <= 1.01 * ref for x in e)
            med = e[len(e) // 2]
            cells.append(f"{h}/{len(e)} ({(med / ref - 1) * 100:+.1f} %)")
            for k in ks:
                expect[v][k] += hit_chance(len(e), h, k)
        print(f"| {s} | {ref:.6g} | " + " | ".join(cells) + " |")
    for v in variants:
        print(f"{v}: expected seeds of {len(seeds)} within 1 % with k starts: " +
              ", ".join(f"k={k} {expect[v][k]:.1f}" for k in ks))


if __name__ == "__main__":
    main()
