#!/usr/bin/env bash
# Smoke-preset comparison on the three mazes: 4 variants × 3 seeds each, then the report.
# Usage: bash benchmarks/maze2d_table.sh [OUT]   (default runs/maze2d-smoke)
set -euo pipefail
OUT=${1:-runs/maze2d-smoke}
export OMP_NUM_THREADS=1
for task in umaze medium large; do
  for variant in qdffdt dffdt qrc-transformer qrc-mlp; do
    qdffdt-bench run --suite maze2d --task "$task" --variant "$variant" --preset smoke --seeds 3 --out "$OUT"
  done
done
qdffdt-bench report "$OUT"
