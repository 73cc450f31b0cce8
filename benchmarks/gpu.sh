#!/usr/bin/env bash
# On a CUDA machine: the paper configuration (fc 32, latent 1024, 1024², batch 8) — training steps/s and
# inference fps at batch 1 for fp32 eager, bf16 + channels-last, torch.compile and CUDA graphs, in one run.
# Writes $OUT/results.md and $OUT/results.json. Extra arguments go to train_bench.py (e.g. --seconds 10).
# Goal on one H100: >= 490 fps, and 500 epochs x 100 frames in <= 15 minutes.
# PY picks the interpreter (default .venv/bin/python, which needs a CUDA build of torch:
# TORCH_SPEC=torch make setup).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-benchmarks/out/gpu}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
PYTHONPATH=src "$PY" benchmarks/train_bench.py --device cuda --fc 32 --latent 1024 --resolution 1024 --batch 8 \
  --out "$OUT" "$@"
