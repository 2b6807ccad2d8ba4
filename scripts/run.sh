#!/usr/bin/env bash
# Quick start, main job: set up .venv and run the whole system in simulation (no hardware).
# Until the distributed stack lands (issue: Zenoh services), this is the in-process closed loop
# of the hard scenario with both methods; metrics go to out/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup-venv.sh
mkdir -p out
for method in hcbf cbf; do
    .venv/bin/hcbf sim --scenario "${SCENARIO:-hard}" --method "$method" --seed "${SEED:-0}" \
        --json "out/sim-${method}.json" "$@"
done
echo "metrics written to out/sim-hcbf.json and out/sim-cbf.json"
