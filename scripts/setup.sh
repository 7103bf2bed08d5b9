#!/usr/bin/env bash
# Installs everything smuco-bench needs on a fresh Debian machine, idempotently:
# system packages for headless rendering (EGL for MuJoCo, Vulkan for SAPIEN), a virtual
# environment in .venv, PyTorch (the CPU build where no GPU is present) and the project with its
# test extras; it ends by checking that SAPIEN finds a rendering device.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
PY=${PYTHON:-python3}

need_apt=()
have_pkg() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }

# MuJoCo renders headless through EGL with Mesa's llvmpipe (MUJOCO_GL=egl).
for p in libegl1 libegl-mesa0 libgl1-mesa-dri libgles2; do have_pkg "$p" || need_apt+=("$p"); done
# The report's test opens the HTML page in a real headless browser.
for p in chromium; do have_pkg "$p" || need_apt+=("$p"); done
# The Slurm executor's test starts a one-node cluster on this machine (tests/slurm_cluster.py).
for p in munge slurmctld slurmd slurm-client; do have_pkg "$p" || need_apt+=("$p"); done
# SAPIEN (the manipulation tasks) renders with Vulkan: the loader and, without a GPU, Mesa's
# lavapipe, which has the device extension SAPIEN needs (VK_KHR_external_semaphore_fd) only from
# Mesa 24.3 on. Debian 12's own Mesa is 22.3: there it comes from bookworm-backports (25.0.7);
# Debian 13's own package is 25.0.7.
need_vulkan=()
mesa=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
if ! have_pkg mesa-vulkan-drivers || ! dpkg --compare-versions "$mesa" ge 24.3; then
  need_vulkan+=(mesa-vulkan-drivers)
fi
have_pkg libvulkan1 || need_vulkan+=(libvulkan1)
backports=
if [ ${#need_vulkan[@]} -gt 0 ] && [ "$(cut -d. -f1 /etc/debian_version 2>/dev/null)" = 12 ]; then
  backports=bookworm-backports
else
  need_apt+=("${need_vulkan[@]}")
fi

if [ ${#need_apt[@]} -gt 0 ] || [ -n "$backports" ]; then
  if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
  sources=(/etc/apt/sources.list /etc/apt/sources.list.d/)
  if [ -n "$backports" ] && ! grep -rqs "$backports" "${sources[@]}"; then
    echo "setup: adding $backports to apt's sources"
    printf '%s\n' "Types: deb" "URIs: http://deb.debian.org/debian" "Suites: $backports" \
      "Components: main" "Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg" |
      $SUDO tee "/etc/apt/sources.list.d/$backports.sources" >/dev/null
  fi
  $SUDO apt-get update -qq
  if [ ${#need_apt[@]} -gt 0 ]; then
    echo "setup: installing system packages: ${need_apt[*]}"
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
  fi
  if [ -n "$backports" ]; then
    # libvulkan1 too: -t lets apt take from backports whatever the new Mesa needs.
    echo "setup: installing from $backports: mesa-vulkan-drivers libvulkan1"
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
      -t "$backports" mesa-vulkan-drivers libvulkan1 >/dev/null
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV"
  "$PY" -m venv "$VENV"
fi
pip() { "$VENV/bin/python" -m pip "$@"; }

gpu=0
if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then gpu=1; fi
if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
  if [ "$gpu" = 1 ]; then
    echo "setup: GPU found, installing the default (CUDA) PyTorch build"
    pip install -q torch
  else
    # With no torch installed a bare requirement pulls a multi-GB CUDA build; pin the CPU one.
    echo "setup: no GPU, installing the CPU PyTorch build"
    pip install -q "torch==2.13.0"
  fi
fi

stamp="$VENV/.smuco-bench-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing smuco-bench with its test extras"
  pip install -q -e ".[test]"
  touch "$stamp"
fi
# Two checks in one interpreter (importing torch takes seconds). Without a GPU, torch must
# still be the CPU build installed above: no dependency (mani-skill's pytorch_kinematics among
# them) may have replaced it. And without a rendering device every SAPIEN task fails: say so
# here, in one line.
"$VENV/bin/python" - "$gpu" "$VENV" <<'EOF'
import sys

import sapien
import torch

gpu, venv = sys.argv[1] == "1", sys.argv[2]
if not gpu and (torch.version.cuda is not None or not torch.__version__.endswith("+cpu")):
    sys.exit(f"setup: torch {torch.__version__} is not the CPU build; remove {venv} and rerun")
try:
    sapien.render.RenderSystem()
except RuntimeError as err:
    sys.exit(f"setup: SAPIEN finds no rendering device ({err}); it needs a GPU or Mesa >= 24.3")
EOF
echo "setup: ready ($VENV)"
