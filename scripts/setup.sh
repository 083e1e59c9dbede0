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
# tests (tests/policy_transport/test_openpi_server.py). Its 0.1.2 wheel imports typing_extensions without declaring it.
if ! .venv-openpi/bin/python -c "import openpi_client.websocket_client_policy" 2>/dev/null; then
  [ -x .venv-openpi/bin/python ] || "$PYTHON" -m venv .venv-openpi
  .venv-openpi/bin/python -m pip --disable-pip-version-check -q install openpi-client==0.1.2 typing_extensions
fi
# The real lerobot in a venv of its own (lerobot 0.4.4 pins torch < 2.11 and pulls in much it does not need to read or
# write a dataset): the reader of what the project writes and the writer of a dataset it did not, in the tests
# (tests/test_lerobot_dataset.py runs tests/lerobot_side/check.py with it). The project's torch pair first (local
# wheels), lerobot without its dependencies, then what LeRobotDataset needs for reading and writing; pip reports
# lerobot's unmet pins (torch, torchcodec, wandb, ...) as conflicts and carries on. About 2 minutes on a fresh machine.
if ! .venv-lerobot/bin/python -c "from lerobot.datasets.lerobot_dataset import LeRobotDataset" 2>/dev/null; then
  [ -x .venv-lerobot/bin/python ] || "$PYTHON" -m venv .venv-lerobot
  LRPIP=".venv-lerobot/bin/python -m pip --disable-pip-version-check -q"
  $LRPIP install torch==2.14.1 torchvision==0.29.1
  $LRPIP install --no-deps lerobot==0.4.4
  if ! $LRPIP install "datasets>=4.0,<5" "huggingface-hub<0.36" "av>=15,<16" pandas "draccus==0.10.0" termcolor \
      "packaging>=24.2,<26" "accelerate>=1.10,<2" "jsonlines>=4,<5" "einops>=0.8,<0.9" "deepdiff>=7,<9" \
      >.venv-lerobot/pip.log 2>&1; then
    cat .venv-lerobot/pip.log >&2
    exit 1
  fi
  grep -v "^lerobot .* requires\|dependency resolver does not currently\|^WARNING: Location" .venv-lerobot/pip.log >&2 || true
  .venv-lerobot/bin/python -c "from lerobot.datasets.lerobot_dataset import LeRobotDataset"
fi
