#!/usr/bin/env bash
# FOUND-IT-rs one-command set-up (README, command 1).
#
# Installs everything the toolkit, its tests and its benchmarks need, from the package registries only,
# then runs the main job. Idempotent: a second run installs nothing new and only reruns the main job.
#   ./setup.sh            set up, then run the main job
#   ./setup.sh --no-run   set up only
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
ROOT=$PWD
RUN_MAIN=1
for arg in "$@"; do
  case "$arg" in
    --no-run) RUN_MAIN=0 ;;
    *) echo "setup.sh: unknown argument '$arg'" >&2; exit 2 ;;
  esac
done

say() { printf '\n==> %s\n' "$*"; }

# 1. System packages (Debian). libusb/libgomp: open3d-cpu's Python module needs them to import.
APT_PACKAGES=(python3-venv pkg-config libusb-1.0-0 libgomp1)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  say "apt-get install ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# 2. Python peers in a project-local venv (.venv/), reinstalled only when requirements change.
if [ ! -x .venv/bin/python ]; then
  say "python3 -m venv .venv"
  python3 -m venv .venv
fi
REQ_HASH=$(cat python/requirements.txt python/requirements-nodeps.txt | sha256sum | cut -d' ' -f1)
if [ "$(cat .venv/.requirements.sha256 2>/dev/null)" != "$REQ_HASH" ]; then
  say "pip install -r python/requirements.txt (+ requirements-nodeps.txt without dependencies)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -r python/requirements.txt
  .venv/bin/python -m pip install -q --no-deps -r python/requirements-nodeps.txt
  echo "$REQ_HASH" > .venv/.requirements.sha256
fi

# 3. The ONNX Runtime shared library for `ort` (load-dynamic), taken from the onnxruntime wheel.
ORT_DIR=.local/onnxruntime
ORT_SRC=$(.venv/bin/python - <<'PY'
import glob, os, onnxruntime
caps = glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), "capi", "libonnxruntime.so*"))
print(sorted(caps)[-1] if caps else "")
PY
)
if [ -z "$ORT_SRC" ]; then echo "setup.sh: libonnxruntime.so not found in the onnxruntime wheel" >&2; exit 1; fi
mkdir -p "$ORT_DIR"
if ! cmp -s "$ORT_SRC" "$ORT_DIR/libonnxruntime.so"; then
  say "copy $(basename "$ORT_SRC") -> $ORT_DIR/libonnxruntime.so"
  cp "$ORT_SRC" "$ORT_DIR/libonnxruntime.so.tmp" && mv "$ORT_DIR/libonnxruntime.so.tmp" "$ORT_DIR/libonnxruntime.so"
fi

# 4. The Rust toolchain is the machine's (rustup); check it is there.
command -v cargo >/dev/null || { echo "setup.sh: cargo not found; install Rust with rustup first" >&2; exit 1; }

if [ "$RUN_MAIN" -eq 1 ]; then
  say "main job"
  exec bash scripts/main-job.sh
fi
say "set-up done (main job skipped)"
