#!/usr/bin/env bash
# α̂ against the number of alpha-network steps (issue 14, Eq. 3): stages 1-2 only (V at the spec's
# v_steps, then value.alpha_steps of Eq. 3; one policy step and a one-episode evaluation so each run
# finishes), dffdt (the V/alpha networks are the same as qdffdt's), the paper preset's 256-wide networks.
# Usage: bash benchmarks/alpha_steps.sh [OUT]   (default runs/alpha-sep; ~1 min per run on one core)
# then:  qdffdt-bench report OUT --layout fig7 --out OUT/fig7
set -euo pipefail
OUT=${1:-runs/alpha-sep}
export OMP_NUM_THREADS=1
stages_only=(--variant dffdt --seeds 1 --out "$OUT" --set train.steps=1 --set eval.episodes=1 --set eval.n_envs=1
             --set train.eval_every=1 --set train.threads=1)
for a in 30 100 300 1000 10000 50000; do
  qdffdt-bench run --suite mujoco --task hopper-medium-replay "${stages_only[@]}" --set value.alpha_steps=$a
done
for a in 100 1000 10000; do  # the smoke preset's 100k-step umaze data (the paper preset's is 1M)
  qdffdt-bench run --suite maze2d --task umaze "${stages_only[@]}" --set value.alpha_steps=$a \
    --set data.dataset_id=qdffdt/maze2d/umaze-smoke-v0 --set data.collect_steps=100000
done
qdffdt-bench report "$OUT" --layout fig7 --out "$OUT/fig7"
