#!/usr/bin/env bash
# Quick start, main job: set up .venv and run the whole stack in simulation on this machine:
# a Zenoh router (embedded, Python) and the four services (perception with a simulated person,
# controller, safety, robot_bridge with the simulated FR3) as separate processes, with a live
# status line. The run summary goes to out/up.json. Extra arguments go to `hcbf up`, e.g.
#   bash scripts/run.sh --scenario medium --seed 3 --duration 60
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup-venv.sh
mkdir -p out
exec .venv/bin/hcbf up --scenario hcbf/scenarios/demo.yaml --duration 20 --json out/up.json "$@"
