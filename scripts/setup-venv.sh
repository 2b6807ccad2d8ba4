#!/usr/bin/env bash
# Create (or reuse) the virtual environment at .venv in the repository root and install the
# project with the extras given as arguments (e.g. "test,eval"). Idempotent: a second run only
# re-installs when pyproject.toml changed. Quiet: one line while pip works, its whole output
# in .venv/install.log, printed in full if it fails (HCBF_SETUP_VERBOSE=1: pip's output live).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
extras="${1:-}"
py="${PYTHON:-python3}"
stamp=".venv/.hcbf-installed-${extras//,/-}"
if [ -f "$stamp" ] && [ ! pyproject.toml -nt "$stamp" ]; then
    exit 0
fi
target="hcbf${extras:+[$extras]}"
if [ ! -x .venv/bin/python ]; then
    echo "creating .venv and installing $target (first run: a few minutes)..." >&2
    "$py" -m venv .venv
else
    echo "installing $target into .venv..." >&2
fi
log=".venv/install.log"
install() {
    .venv/bin/python -m pip install --disable-pip-version-check --no-input --upgrade pip
    .venv/bin/python -m pip install --disable-pip-version-check --no-input -e ".${extras:+[$extras]}"
}
if [ -n "${HCBF_SETUP_VERBOSE:-}" ]; then
    install 2>&1 | tee "$log"
elif ! install >"$log" 2>&1; then
    cat "$log" >&2
    echo "scripts/setup-venv.sh: installing $target failed (pip's output above, also in $log)" >&2
    exit 1
fi
# Compile the numba kernels into their cache now, not in the first `hcbf up` (hcbf/precompile.py).
# Not fatal: the services compile them themselves if this fails.
.venv/bin/python -m hcbf.precompile >>"$log" 2>&1 || echo "scripts/setup-venv.sh: kernel precompile failed (see $log); the services will compile on first start" >&2
touch "$stamp"
