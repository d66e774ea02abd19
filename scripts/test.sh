#!/usr/bin/env bash
# The test command of README.md: formatting, lints, and every test of the workspace.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# The Debian and Python packages are needed only when the tests run, so they install while
# formatting is checked and the tests build.
log="$(mktemp "${TMPDIR:-/tmp}/tracekit-test-setup.XXXXXX")"
# --sim: the robosuite venv for tests/sim.rs (about 2 minutes of pip, hidden behind the build).
TRACEKIT_SKIP_BUILD=1 bash scripts/setup.sh --sim >"$log" 2>&1 &
provisioning=$!
finish() {
    wait "$provisioning" 2>/dev/null || true
    rm -f "$log"
}
trap finish EXIT

echo "test: cargo fmt --check"
cargo fmt --all -- --check

# Clippy's lints run inside the build of the tests: `cargo clippy` is `cargo check` with
# clippy-driver wrapping rustc for the workspace's own crates, and the same wrapper around the
# test build lints every target (lib, bins, tests, benches, examples) while it compiles them.
# A separate `cargo clippy` would first type-check all ~700 dependencies again (about 10 CPU
# minutes, most of a CI run's slack). The lints and their level are those of `cargo clippy
# --workspace --all-targets -- -D warnings`, which gives the same verdict.
clippy_driver="$(dirname "$(rustup which cargo 2>/dev/null || command -v cargo)")/clippy-driver"
if [ ! -x "$clippy_driver" ]; then
    echo "test: clippy-driver not found next to cargo (rustup component add clippy)" >&2
    exit 1
fi
export RUSTC_WORKSPACE_WRAPPER="$clippy_driver"
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
echo "test: clippy and the test build (cargo test --workspace --all-targets --no-run)"
cargo test --workspace --all-targets --no-run --quiet

if ! wait "$provisioning"; then
    cat "$log" >&2
    echo "test: setting up the Debian or Python packages failed (output above)" >&2
    exit 1
fi
cat "$log"
echo "test: cargo test"
cargo test --workspace --quiet
