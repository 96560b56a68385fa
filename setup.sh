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
.venv/bin/python -m uw_manipulator.warmup
echo "setup.sh: .venv ready ($(.venv/bin/python --version))"
