#!/usr/bin/env bash
# Smoke-preset comparison on Pong and Breakout: qrc-transformer, qrc-mlp, qdffdt, 1 seed each.
# Usage: bash benchmarks/atari_smoke.sh [OUT]   (default runs/atari-smoke)
set -euo pipefail
OUT=${1:-runs/atari-smoke}
export OMP_NUM_THREADS=1
for task in pong breakout; do
  for variant in qrc-transformer qrc-mlp qdffdt; do
    qdffdt-bench run --suite atari --task "$task" --variant "$variant" --preset smoke --out "$OUT"
  done
done
qdffdt-bench report "$OUT"
