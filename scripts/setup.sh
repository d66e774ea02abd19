#!/usr/bin/env bash
# Set up everything tracekit needs on a fresh machine, idempotently:
#   - the Python virtual environment .venv with the pinned packages of scripts/requirements.txt
#     (ONNX Runtime's shared library, rosbags, rerun-sdk, pyarrow, h5py, ...);
#   - the Debian packages of apt_packages below;
#   - the build of the tracekit binary (dev profile, see Cargo.toml).
# Quick when already done: pip is skipped when the requirements have not changed.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

# Debian packages the build or the tests need; installed only when missing.
# xvfb, mesa-vulkan-drivers, libvulkan1: the real Rerun viewer without a GPU (an X server
# in memory and Mesa's software Vulkan), for the screenshot check of tests/viewer.rs.
# slurm-wlm, munge: the one-node SLURM of scripts/slurm/local-cluster.sh (tests/scale.rs).
apt_packages=(xvfb mesa-vulkan-drivers libvulkan1 slurm-wlm munge)
missing=()
for pkg in "${apt_packages[@]}"; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ]; then
    echo "setup: installing ${missing[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi

python="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv with $($python --version)"
    "$python" -m venv .venv
fi
stamp=.venv/.requirements.sha256
want="$(sha256sum scripts/requirements.txt | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
    echo "setup: installing Python packages into .venv"
    .venv/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip
    .venv/bin/python -m pip install --quiet --disable-pip-version-check -r scripts/requirements.txt
    echo "$want" > "$stamp"
fi

if [ "${TRACEKIT_SKIP_BUILD:-0}" != 1 ]; then
    echo "setup: building tracekit"
    cargo build --quiet --bin tracekit
fi
echo "setup: done"
