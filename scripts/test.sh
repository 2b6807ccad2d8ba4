#!/usr/bin/env bash
# Quick start, tests: set up .venv with the test, eval and pose extras and run the whole suite (slow and
# integration tests included; each test has a timeout, see pyproject.toml).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# The pose extra (MediaPipe, ~15 s and ~700 MB, docs/perception.md) so that the pose-model tests
# and the perception benchmark run here and in CI instead of being skipped.
bash scripts/setup-venv.sh test,eval,pose
# Optional: Debian's docker-compose validates docker-compose.yml offline (no Docker engine);
# without it tests/unit/test_compose.py skips those checks and says why. Installed when
# missing, only as root with apt-get, tried once per .venv; never fails the test run.
stamp=".venv/.docker-compose-install-tried"
if ! command -v docker-compose >/dev/null 2>&1 && [ ! -e "$stamp" ] \
    && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    touch "$stamp"
    echo "scripts/test.sh: installing Debian's docker-compose for the compose file checks" >&2
    if ! { timeout 300 apt-get update -qq \
        && DEBIAN_FRONTEND=noninteractive timeout 600 apt-get install -y -qq --no-install-recommends docker-compose; \
        } >/dev/null 2>&1; then
        echo "scripts/test.sh: could not install docker-compose; compose config checks will be skipped" >&2
    fi
fi
exec .venv/bin/python -m pytest "$@"
