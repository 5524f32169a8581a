"""The higher-floor table of the power benchmarks (`benchmarks/bench_bfgs.py power`): per seed,
the best design any method found at 0.15 that meets 0.20 (every design re-evaluated by this
checkout's exact problem), and each method's 0.20 ending against it.

    python tools/power_table.py MACHINES FILE.jsonl [FILE.jsonl ...]   # later records of a method replace earlier ones
"""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_bfgs import power_table  # noqa: E402

if __name__ == "__main__":
    power_table(int(sys.argv[1]), sys.argv[2:])
