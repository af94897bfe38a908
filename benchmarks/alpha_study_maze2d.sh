#!/usr/bin/env bash
# The α̂ study on Maze2D umaze at the cpu preset (issue 30, item 3; docs/results/alpha_study): for each
# value.alpha_steps of plugins/qdffdt_maze/sweeps/alpha_study_maze2d.toml (1500, 3000, 1000), its 5 learned-α̂ runs, then
# alpha_study_maze2d_fixed.toml regenerated from them (benchmarks/alpha_study_fixed.py) and its 5 fixed-α̂
# runs. One 1-thread job at a time: 30 runs of about 9-10 minutes each on an AMD EPYC core (about 5 hours);
# finished runs are skipped and killed ones resume, so it can be stopped and started again.
# Usage: bash benchmarks/alpha_study_maze2d.sh [RUNS]   (default /tmp/alpha-study-maze2d/runs)
set -euo pipefail
RUNS=${1:-/tmp/alpha-study-maze2d/runs}
LEARNED=plugins/qdffdt_maze/sweeps/alpha_study_maze2d.toml
export OMP_NUM_THREADS=1
for a in 1500 3000 1000; do   # the learned sweep file's order
  qdffdt-bench sweep --suites maze2d --tasks umaze --variants qdffdt --preset cpu --seeds 5 \
    --set value.alpha_steps=$a --out "$RUNS" --jobs 1 --threads 1
  python benchmarks/alpha_study_fixed.py "$RUNS" --learned $LEARNED
  qdffdt-bench sweep plugins/qdffdt_maze/sweeps/alpha_study_maze2d_fixed.toml --out "$RUNS" --jobs 1 --threads 1
done
qdffdt-bench sweep $LEARNED --out "$RUNS" --jobs 1 --threads 1   # all done: a check
