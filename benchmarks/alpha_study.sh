#!/usr/bin/env bash
# The α̂ study on the toy (issue 30, item 3; docs/results/alpha_study): for each value.alpha_steps of
# plugins/qdffdt_toy/sweeps/alpha_study_toy.toml, its learned-α̂ runs, then plugins/qdffdt_toy/sweeps/alpha_study_toy_fixed.toml
# regenerated from them (benchmarks/alpha_study_fixed.py) and its fixed-α̂ runs; then the seed-matched control
# at 2000 steps (benchmarks/alpha_study_matched.py) and the report (benchmarks/alpha_study_plot.py).
# One 1-thread job at a time: 90 runs, 40-90 s each on a shared AMD EPYC core (about 70 minutes here).
# Usage: bash benchmarks/alpha_study.sh [RUNS] [MATCHED]   (defaults /tmp/alpha-study/runs, /tmp/alpha-study/matched;
# finished runs are skipped, killed ones resume)
set -euo pipefail
RUNS=${1:-/tmp/alpha-study/runs}
MATCHED=${2:-/tmp/alpha-study/matched}
export OMP_NUM_THREADS=1
for a in 2000 5000 500 3000; do   # the learned sweep file's order: middle, after, before, end of the slide
  qdffdt-bench sweep --suites toy --tasks stitch-paper --variants qdffdt --preset paper --seeds 10 \
    --set value.alpha_steps=$a --out "$RUNS" --jobs 1 --threads 1
  python benchmarks/alpha_study_fixed.py "$RUNS"
  qdffdt-bench sweep plugins/qdffdt_toy/sweeps/alpha_study_toy_fixed.toml --out "$RUNS" --jobs 1 --threads 1
done
qdffdt-bench sweep plugins/qdffdt_toy/sweeps/alpha_study_toy.toml --out "$RUNS" --jobs 1 --threads 1   # all done: a check
python benchmarks/alpha_study_matched.py "$RUNS" "$MATCHED" --alpha-steps 2000 --seeds 10
python benchmarks/alpha_study_plot.py "$RUNS" --out docs/results/alpha_study --matched "$MATCHED" \
  --compare-steps 5000,500 --compare-steps 5000,3000 --compare-steps 3000,2000
