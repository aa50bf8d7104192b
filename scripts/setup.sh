#!/usr/bin/env bash
# Idempotent machine set-up for rcp-maniskill: Vulkan CPU driver + virtualenv + the package.
# Fast when already done: every step checks first and is skipped when satisfied.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY=${PYTHON:-python3}
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"

# 1. Mesa >= 24.3 (lavapipe) from bookworm-backports: SAPIEN fails on bookworm's 22.3 with
#    "failed to find a rendering device".
mesa_ok() {
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge 24.3
}
if ! mesa_ok; then
  if grep -qs "bookworm" /etc/os-release && ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/bookworm-backports.list >/dev/null
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t bookworm-backports \
    mesa-vulkan-drivers libvulkan1 >/dev/null
fi

# 2. Virtualenv + the package. torch/torchvision are installed first at the versions that lie on
#    this machine's disk (a plain `torch` would pull a several-GB download elsewhere).
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
stamp="$VENV/.rcp-installed"
# pip warns about every missing entry of this machine's local indexes; keep the log readable.
pipq() { "$VENV/bin/pip" "$@" 2>&1 | { grep -v "^WARNING: Location 'file://" || true; }; return "${PIPESTATUS[0]}"; }
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ scripts/setup.sh -nt "$stamp" ]; then
  pipq install -q --upgrade pip setuptools wheel
  pipq install -q "torch==2.14.1" "torchvision==0.29.1"
  pipq install -q -e ".[dev]"
  # sapien 3.0.3 declares `opencv-python` (GUI build); we want only the headless one to own cv2.
  # Both ship the same `cv2` folder, so remove the GUI one and reinstall headless over it.
  if "$VENV/bin/pip" show -q opencv-python >/dev/null 2>&1; then
    headless=$("$VENV/bin/python" -c "from importlib.metadata import version; print(version('opencv-python-headless'))")
    pipq uninstall -q -y opencv-python
    pipq install -q --force-reinstall --no-deps "opencv-python-headless==$headless"
  fi
  touch "$stamp"
fi
