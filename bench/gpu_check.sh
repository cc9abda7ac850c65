#!/bin/bash
# Issue 26's GPU checks in one run on the `device` machine: the CUDA tests (tests/test_device.py), then the
# GPU benchmark (E = 1, 5, 15, 50 members, VQ K = 5e5, SB3 on the same GPU). That machine's image has torch
# with CUDA but not gymnasium, MuJoCo or SB3: they travel as Python 3.12 wheels in .whl/ (an ignored folder),
# fetched here first with `bash bench/gpu_check.sh --fetch`. Then, with the device tool:
#   run(command="bash bench/gpu_check.sh", carry=[".whl"], timeout_s=540)
# and record $OUT/bench.log's table in BENCHMARKS.md with the GPU it names.
set -uo pipefail
WHEELS="gymnasium==1.4.0 farama-notifications==0.0.6 mujoco==4.1.0 mujoco-core==4.1.0 glfw==2.11.1 pyopengl==4.0.0
        stable-baselines3==2.9.2"
if [ "${1:-}" = --fetch ]; then
  mkdir -p .git/info .whl && { grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo /.whl/ >> .git/info/exclude; }
  exec python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 -d .whl $WHEELS
fi
OUT=${OUT:-/tmp/gpu-check}
mkdir -p "$OUT"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl || exit 1
export PYTHONPATH=/tmp/site:$PWD/src MUJOCO_GL=egl PYTHONUNBUFFERED=1 OMP_NUM_THREADS=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
timeout 300 python3 -m pytest -q -p no:cacheprovider -o addopts="" tests/test_device.py 2>&1 | tee "$OUT/tests.log"
timeout 240 python3 bench/train_throughput.py --device cuda --threads 1 --steps 500 --warmup 1000 --seeds 5 15 50 \
  --codebook-sizes 500000 --peers sb3 --json "$OUT/gpu.json" 2>&1 | tee "$OUT/bench.log"
