#!/usr/bin/env bash
# Fresh-machine setup: a venv in .venv with the package (regular install, so the ament index,
# share/ and lib/uw_manipulator/ are laid out), the ROS 2 Jazzy wheels and the test tools.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q ".[ros,test]"
# Compile the numerical kernels into the user cache once (~20 s), not in the first run or test.
# -P: without it `-m` imports the source tree of this directory, whose kernels numba caches
# apart from the installed package's (it keys them by the source's path), so the commands and
# tests compiled everything again on first use.
.venv/bin/python -P -m uw_manipulator.warmup
echo "setup.sh: .venv ready ($(.venv/bin/python --version))"
