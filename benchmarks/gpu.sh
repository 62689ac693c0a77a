#!/usr/bin/env bash
# The GPU benchmark, prepared to run as one command on a machine with an NVIDIA GPU:
#   python3.11 -m venv .venv && .venv/bin/pip install -q -c constraints.txt -e '.[test,cuda]'
#   bash benchmarks/gpu.sh [ENVS ...]            (default: 1024 4096)
# Prints JAX's devices, then env-steps/s of the full env step beside bare physics for both
# backends (MJX on the GPU, the C engine on the host's cores) and of training (our PPO; Brax's
# too when it is installed), at each batch size. Every figure is measured in this one run.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
ENVS=("${@:-1024 4096}")
read -r -a ENVS <<< "${ENVS[*]}"
"$PY" -c "import jax; print('devices:', jax.devices())"
"$PY" benchmarks/env_throughput.py --envs "${ENVS[@]}" --physics mjx mujoco
TRAINERS=(ours)
"$PY" -c "import brax" 2>/dev/null && TRAINERS+=(brax)
for n in "${ENVS[@]}"; do
    "$PY" benchmarks/train_throughput.py --envs "$n" --physics mjx mujoco --trainers "${TRAINERS[@]}"
done
