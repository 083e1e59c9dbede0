#!/usr/bin/env bash
# One-step set-up on a fresh machine: a virtual environment in .venv with the project and everything its tests and
# the simulated robots need. Idempotent and quick when already done.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
PIP=".venv/bin/python -m pip --disable-pip-version-check -q"
# torch before anything else, pinned, so no requirement resolves to a build from the network. The full-model extra
# needs timm, and timm imports torchvision; PyPI's torchvision does not load beside the torch 2.13.0 CPU wheel, so
# the pair is torch 2.14.1 + torchvision 0.29.1 (both on this machine kind's local package disk; a CUDA build that
# runs on the CPU).
if ! .venv/bin/python -c "import torch, torchvision" 2>/dev/null; then
  $PIP install torch==2.14.1 torchvision==0.29.1
fi
$PIP install -e ".[franka,full-model,test,view]"
# openpi-client in a venv of its own (it pins numpy < 2): the real client of `cogact-serve --openpi-listen` in the
# tests (tests/runtime_policy/test_openpi_server.py). Its 0.1.2 wheel imports typing_extensions without declaring it.
if ! .venv-openpi/bin/python -c "import openpi_client.websocket_client_policy" 2>/dev/null; then
  [ -x .venv-openpi/bin/python ] || "$PYTHON" -m venv .venv-openpi
  .venv-openpi/bin/python -m pip --disable-pip-version-check -q install openpi-client==0.1.2 typing_extensions
fi
