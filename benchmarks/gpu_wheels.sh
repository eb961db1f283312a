#!/usr/bin/env bash
# Fetch the wheels the GPU device machine lacks (it has Python 3.12, numpy, scipy, h5py, matplotlib, rich, but no
# Taichi or pydantic, and no internet) into .whl/ (ignored by git through .git/info/exclude), ~59 MB: the
# working tree that travels may hold 64 MiB in all. Then run benchmarks/gpu_check.py there (README, Benchmarks).
set -euo pipefail
cd "$(dirname "$0")/.."
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 -d .whl \
    taichi==1.7.4 pydantic==2.14.4 pydantic-core==2.50.5 annotated-types typing-inspection dill
du -sh .whl
