#!/usr/bin/env bash
# Set up torchagent in ./.venv on a fresh machine:
#   1. the CPU build of PyTorch 2.13.0 first (this machine keeps that file locally; a plain
#      `pip install torch` would download a multi-GB CUDA build),
#   2. torchagent itself, editable, with its viz, test, cluster (Ray, for library builds on a
#      cluster and their tests), usd (usd-core, for USD export), rl (Gymnasium, for
#      torchagent.envs and its tests) and mppi (pytorch-mppi, evaluate's pytorch-mppi method) extras,
#   3. Debian's libosmesa6 for off-screen rendering, when it is missing and we may install it.
# Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  .venv/bin/pip install -q "torch==2.13.0" || .venv/bin/pip install -q "torch>=2.13.0"
fi
.venv/bin/pip install -q -e ".[viz,test,cluster,usd,rl,mppi]"
if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6 >/dev/null) \
      || echo "setup: could not install libosmesa6; off-screen rendering (render, the viz tests) will not work" >&2
  else
    echo "setup: libosmesa6 is missing; install it (apt-get install libosmesa6) for off-screen rendering" >&2
  fi
fi
echo "setup: ready (.venv/bin/torchagent)"
