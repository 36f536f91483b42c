#!/usr/bin/env bash
# One-time set-up on a fresh machine: Debian packages (when root), a virtual environment in .venv,
# the CPU build of torch and geotok with the extras named by the first argument (comma-separated; default:
# all of them). Safe to run again: it only installs what is missing, and a later call asking for more
# extras installs those.
#   bash scripts/setup.sh                 # everything (tests, docs, deployment, hardware)
#   bash scripts/setup.sh raven,sim,viz   # what the RAVEN demo needs
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(gfortran libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libusb-1.0-0)
if command -v apt-get >/dev/null 2>&1 && [[ $(id -u) -eq 0 ]]; then
  missing=()
  for p in "${APT_PACKAGES[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  if ((${#missing[@]})); then
    echo "[setup] apt-get install ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  fi
else
  echo "[setup] not root or no apt-get: make sure these are installed: ${APT_PACKAGES[*]}"
fi

PYTHON=${PYTHON:-python3}
if [[ ! -x .venv/bin/python ]]; then
  echo "[setup] creating .venv"
  "$PYTHON" -m venv .venv
fi
ALL_EXTRAS=raven,sim,real,viz,test,docs,deploy,interop
wanted=${1:-$ALL_EXTRAS}
stamp=.venv/.geotok-installed  # the extras installed so far, comma-separated
installed=""
if [[ -f $stamp && ! pyproject.toml -nt $stamp ]]; then
  installed=$(cat "$stamp")
  [[ -n $installed ]] || installed=raven,sim,real,viz,test,docs,deploy  # an empty stamp: all extras of its day
fi
missing=""
for extra in ${wanted//,/ }; do
  [[ ",$installed," == *",$extra,"* ]] || missing+="${missing:+,}$extra"
done
if [[ -n $missing || ! -f $stamp ]]; then
  extras=$(printf '%s\n' ${installed//,/ } ${wanted//,/ } | sort -u | paste -sd, -)
  echo "[setup] installing geotok[$extras]"
  .venv/bin/python -m pip install -q --upgrade pip
  # --no-compile: no byte-compiling of every installed module (most of torch's install time); Python
  # compiles what it imports, once, on first import.
  # The CPU wheel first, so that torch>=2.1 below is already satisfied (no multi-GB CUDA build).
  .venv/bin/python -m pip install -q --no-compile "torch==${GEOTOK_TORCH_VERSION:-2.13.0}"
  .venv/bin/python -m pip install -q --no-compile -e ".[$extras]"
  printf '%s' "$extras" > "$stamp"
fi
echo "[setup] ready: $(.venv/bin/python -c 'import torch, geotok; print("torch", torch.__version__, "geotok", geotok.__version__)')"
