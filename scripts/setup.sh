#!/usr/bin/env bash
# Set up everything tracekit needs on a fresh machine, idempotently:
#   - the Python virtual environment .venv with the pinned packages of scripts/requirements.txt
#     (ONNX Runtime's shared library, rosbags, rerun-sdk, pyarrow, h5py, ...);
#   - the Debian packages of apt_packages below;
#   - the build of the tracekit binary (dev profile, see Cargo.toml).
# Quick when already done: pip is skipped when the requirements have not changed.
#
# `setup.sh --sim` also creates .venv-sim: robosuite 1.5.2 and MuJoCo 3.3.7
# (scripts/sim/requirements.txt, about 1.3 GB and 2 minutes) for the simulator benchmark of
# scripts/sim and tests/sim.rs, which skip without it; rendering uses EGL (libegl1,
# libgl1-mesa-dri, Mesa's llvmpipe on the CPU).
#
# `setup.sh --lerobot` also creates .venv-lerobot: the real LeRobot (Python 3.12,
# scripts/requirements-lerobot.txt; torch with CUDA libraries, about 5.7 GB and 7 minutes)
# for scripts/check_lerobot.py and tests/lerobot.rs, which skip without it.
set -euo pipefail
with_lerobot=0
with_sim=0
for arg in "$@"; do
    case "$arg" in
        --lerobot) with_lerobot=1 ;;
        --sim) with_sim=1 ;;
        *) echo "setup: unknown option $arg (known: --lerobot, --sim)" >&2; exit 2 ;;
    esac
done
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

# A venv DIR made by PYTHON with the pinned REQUIREMENTS; pip runs only when they changed.
make_venv() {
    local dir="$1" py="$2" requirements="$3" what="$4"
    if [ ! -x "$dir/bin/python" ]; then
        echo "setup: creating $dir with $("$py" --version)"
        "$py" -m venv "$dir"
    fi
    local stamp="$dir/.requirements.sha256" want
    want="$(sha256sum "$requirements" | cut -d' ' -f1)"
    if [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
        echo "setup: installing $what into $dir"
        local t0=$SECONDS
        "$dir/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
        "$dir/bin/python" -m pip install --quiet --disable-pip-version-check -r "$requirements"
        echo "$want" > "$stamp"
        echo "setup: $dir installed in $((SECONDS - t0)) s"
    fi
}

# Everything but the build: Debian packages, .venv, and .venv-sim / .venv-lerobot when asked for.
provision() {
    # Debian packages the build or the tests need; installed only when missing.
    # xvfb, mesa-vulkan-drivers, libvulkan1: the real Rerun viewer without a GPU (an X server
    # in memory and Mesa's software Vulkan), for the screenshot check of tests/viewer.rs.
    # slurm-wlm, munge: the one-node SLURM of scripts/slurm/local-cluster.sh (tests/scale.rs).
    apt_packages=(xvfb mesa-vulkan-drivers libvulkan1 slurm-wlm munge)
    if [ "$with_sim" = 1 ]; then
        apt_packages+=(libegl1 libgl1-mesa-dri)
    fi
    missing=()
    for pkg in "${apt_packages[@]}"; do
        dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
    done
    if [ "${#missing[@]}" -gt 0 ]; then
        echo "setup: installing ${missing[*]}"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
    fi

    python="${PYTHON:-python3}"
    make_venv .venv "$python" scripts/requirements.txt "Python packages"
    if [ "$with_sim" = 1 ]; then
        make_venv .venv-sim "$python" scripts/sim/requirements.txt "robosuite and MuJoCo"
    fi

    if [ "$with_lerobot" = 1 ]; then
        lr_python="${LEROBOT_PYTHON:-}"
        if [ -z "$lr_python" ]; then
            for c in "$(pyenv root 2>/dev/null || echo "$HOME/.pyenv")"/versions/3.12*/bin/python3.12 \
                     "$(command -v python3.12 || true)"; do
                if [ -x "$c" ]; then lr_python="$c"; break; fi
            done
        fi
        if [ -z "$lr_python" ]; then
            echo "setup: --lerobot needs Python 3.12 (pyenv install 3.12, or set LEROBOT_PYTHON)" >&2
            exit 1
        fi
        make_venv .venv-lerobot "$lr_python" scripts/requirements-lerobot.txt "lerobot (several GB)"
    fi
}

if [ "${TRACEKIT_SKIP_BUILD:-0}" = 1 ]; then
    provision
else
    # The build needs neither the Debian packages nor .venv (pyo3 builds against the system
    # python3), so they install beside it: the downloads overlap the compilation.
    log="$(mktemp "${TMPDIR:-/tmp}/tracekit-setup.XXXXXX")"
    trap 'rm -f "$log"' EXIT
    provision >"$log" 2>&1 &
    provisioning=$!
    echo "setup: building tracekit (Debian and Python packages install beside the build)"
    if ! cargo build --quiet --bin tracekit; then
        wait "$provisioning" 2>/dev/null || true
        exit 1
    fi
    if ! wait "$provisioning"; then
        cat "$log" >&2
        echo "setup: installing the Debian or Python packages failed (output above)" >&2
        exit 1
    fi
    cat "$log"
fi
echo "setup: done"
