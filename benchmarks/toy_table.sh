#!/usr/bin/env bash
# Table 1 protocol on the stitching toy: 10 independently trained models × 100 rollouts per variant.
# Usage: bash benchmarks/toy_table.sh [OUT]   (default runs/toy-table); then `qdffdt-bench report OUT`.
set -euo pipefail
OUT=${1:-runs/toy-table}
export OMP_NUM_THREADS=1
run() { qdffdt-bench run --suite toy --task stitch --seeds 10 --out "$OUT" "$@"; }
run --variant dt                      # K = 3 (the spec's context_len)
run --variant ssdt                    # K = 1
for lam in 100 10 1 0.1; do           # QT's η = 1/λ ∈ {0.01, 0.1, 1, 10}
  run --variant qrc-transformer --set train.lambda_bc=$lam
done
run --variant dffdt
run --variant qdffdt
run --variant rc-mlp
run --variant qrc-mlp
qdffdt-bench report "$OUT"
