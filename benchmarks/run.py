"""Run the benchmarks and rewrite their sections of docs/benchmarks.md.

    python -m benchmarks.run            # every benchmark (several hours on a 2-core laptop)
    python -m benchmarks.run tabular pg # only these

Each benchmark module also runs alone with its own options (``python -m benchmarks.dqn --help``).
"""

from __future__ import annotations

import argparse
import importlib

# name -> (module, argv): the default settings each section of docs/benchmarks.md was made with
BENCHMARKS = {
    "tabular": ("benchmarks.tabular", []),
    "curves": ("benchmarks.curves", []),
    "pg": ("benchmarks.pg", []),
    "ppo_learning": ("benchmarks.ppo", ["learning"]),
    "ppo_throughput": ("benchmarks.ppo", ["throughput"]),
    "dqn": ("benchmarks.dqn", []),
    "dqn_throughput": ("benchmarks.dqn", ["--throughput"]),
    "dqn_fast_variants": ("benchmarks.dqn", ["--fast-variants"]),
    "grading": ("benchmarks.grading", []),
    "seed_study": ("benchmarks.seed_study", []),
    "pendulum": ("benchmarks.continuous", ["pendulum"]),
    "throughput": ("benchmarks.continuous", ["throughput"]),
    "overestimation": ("benchmarks.continuous", ["overestimation"]),
    "mujoco": ("benchmarks.continuous", ["mujoco"]),
    "impala_throughput": ("benchmarks.impala", ["throughput"]),
    "impala_collapse": ("benchmarks.impala", ["collapse"]),
    "impala_scaling": ("benchmarks.impala", ["scaling"]),
    "bcq": ("benchmarks.bcq", []),
    "sim_to_real": ("benchmarks.sim_to_real", []),
    "td3_vs_ppo": ("benchmarks.td3_vs_ppo", ["run"]),
    "profile": ("benchmarks.profile", []),
}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"benchmarks to run (default: all): {', '.join(BENCHMARKS)}")
    names = parser.parse_args(argv).names or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        parser.error(f"unknown benchmark {', '.join(unknown)}; choose from {', '.join(BENCHMARKS)}")
    for name in names:
        module, args = BENCHMARKS[name]
        print(f"== {name}", flush=True)
        importlib.import_module(module).main(args)


if __name__ == "__main__":
    main()
