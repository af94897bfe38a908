#!/usr/bin/env bash
# cpu-preset comparison (docs/suites/mujoco.md's table): 5 variants × 3 seeds per task, then the report.
# Usage: bash benchmarks/mujoco_table.sh [OUT] [TASK ...]
#   default OUT runs/mujoco-cpu; default tasks hopper-medium-replay walker2d-medium-replay halfcheetah-medium
set -euo pipefail
OUT=${1:-runs/mujoco-cpu}
shift || true
TASKS=${*:-hopper-medium-replay walker2d-medium-replay halfcheetah-medium}
export OMP_NUM_THREADS=1
for task in $TASKS; do
  for variant in qdffdt dffdt qrc-transformer qrc-mlp dt; do
    qdffdt-bench run --suite mujoco --task "$task" --variant "$variant" --preset cpu --out "$OUT"
  done
done
qdffdt-bench report "$OUT"
