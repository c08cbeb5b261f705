#!/usr/bin/env bash
# One idempotent set-up for a fresh Debian/Ubuntu machine (or a developer's laptop):
#   1. system libraries: libusb (Open3D), and a SAPIEN-capable Vulkan driver only where SAPIEN
#      finds no render device (Debian 12's Mesa 22 lavapipe is too old: Mesa >= 24.3 is needed,
#      which Debian 12 gets from bookworm-backports);
#   2. a Python 3.12 virtual environment in .venv with this project installed editable.
# Safe to re-run: each step checks before it acts.
set -euo pipefail
cd "$(dirname "$0")/.."
log() { printf '[setup] %s\n' "$*"; }

SUDO=""
if [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi
APT_UPDATED=0
apt_install() {
  command -v apt-get >/dev/null 2>&1 || { log "no apt-get: install $* with your package manager"; return 0; }
  if [ "$APT_UPDATED" -eq 0 ]; then $SUDO apt-get update -qq; APT_UPDATED=1; fi
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

# --- Python 3.12 ---------------------------------------------------------------------------
find_python() {
  for cand in python3.12 "$HOME/.pyenv/versions/3.12.1/bin/python3.12" /root/.pyenv/versions/3.12.1/bin/python3.12; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
      echo "$cand"; return 0
    fi
  done
  if command -v pyenv >/dev/null 2>&1 && PYENV_VERSION=3.12.1 python3.12 -V >/dev/null 2>&1; then
    echo "env PYENV_VERSION=3.12.1 python3.12"; return 0
  fi
  return 1
}

# --- system libraries ----------------------------------------------------------------------
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then
  log "installing libusb (needed by Open3D)"; apt_install libusb-1.0-0
fi
if ! ldconfig -p 2>/dev/null | grep -q libvulkan.so.1; then
  log "installing the Vulkan loader"; apt_install libvulkan1
fi

# --- venv ----------------------------------------------------------------------------------
if [ ! -x .venv/bin/python ]; then
  PY=$(find_python) || { log "Python 3.12 is required (LeRobot 0.6.1 needs >= 3.12)"; exit 1; }
  log "creating .venv with $PY"
  $PY -m venv .venv
fi
STAMP=.venv/.genh2r-installed
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  log "installing the project and its dependencies into .venv (first time: ~2.5 GB download)"
  LOG=.venv/pip-install.log
  if ! { .venv/bin/python -m pip install -q --upgrade pip && .venv/bin/python -m pip install -e ".[dev]"; } >"$LOG" 2>&1; then
    tail -n 40 "$LOG"; log "pip install failed (full log: $LOG)"; exit 1
  fi
  .venv/bin/python -m pip check >>"$LOG" 2>&1 || { tail -n 20 "$LOG"; log "pip check failed"; exit 1; }
  touch "$STAMP"
fi

# --- FFmpeg's shared libraries for torchcodec ---------------------------------------------
# LeRobot picks its video backend at import: torchcodec (a pip wheel) needs the system's FFmpeg 4-7
# libraries; without them every lerobot command printed a traceback per FFmpeg version and fell back to
# pyav. Install the newest libavdevice the distribution has (it pulls avcodec, avformat, avutil, ...).
if ! .venv/bin/python -c 'import torchcodec' >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  if [ "$APT_UPDATED" -eq 0 ]; then $SUDO apt-get update -qq; APT_UPDATED=1; fi
  for pkg in libavdevice61 libavdevice60 libavdevice59 libavdevice58; do
    if apt-cache show "$pkg" >/dev/null 2>&1; then
      log "installing FFmpeg's libraries ($pkg) for torchcodec"; apt_install "$pkg"; break
    fi
  done
  .venv/bin/python -c 'import torchcodec' >/dev/null 2>&1 || log "torchcodec still does not load: LeRobot falls back to pyav"
fi

# --- a render device SAPIEN accepts -------------------------------------------------------
has_render_device() { .venv/bin/python -m genh2r_plugin.sim.render_check >/dev/null 2>&1; }
if ! has_render_device; then
  if grep -qs 'bookworm' /etc/os-release; then
    log "SAPIEN finds no render device: installing Mesa lavapipe from bookworm-backports"
    SRC=/etc/apt/sources.list.d/debian.sources
    if [ -f "$SRC" ] && ! grep -q 'bookworm-backports' "$SRC"; then
      # Add the backports suite to the machine's own Debian entry, reusing its URIs.
      $SUDO sed -i '0,/^Suites: bookworm\b\(.*\)$/s//Suites: bookworm\1 bookworm-backports/' "$SRC"
      APT_UPDATED=0
    elif [ ! -f "$SRC" ] && ! grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
      MIRROR=$(grep -hoE '^deb [^ ]+' /etc/apt/sources.list 2>/dev/null | head -n1 | cut -d' ' -f2)
      echo "deb ${MIRROR} bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/backports.list >/dev/null
      APT_UPDATED=0
    fi
    apt_install -t bookworm-backports mesa-vulkan-drivers mesa-libgallium libdrm2 libdrm-amdgpu1 libvulkan1
  else
    log "SAPIEN finds no render device: installing mesa-vulkan-drivers (needs Mesa >= 24.3)"
    apt_install mesa-vulkan-drivers libvulkan1
  fi
  has_render_device || { log "still no render device: SAPIEN scenes will not build"; exit 1; }
fi
log "ready: $(.venv/bin/python -c 'import genh2r_plugin, sapien, mani_skill, lerobot; print("genh2r", genh2r_plugin.__version__, "sapien", sapien.__version__, "mani_skill", mani_skill.__version__, "lerobot", lerobot.__version__)')"
