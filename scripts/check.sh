#!/usr/bin/env bash
# The project's test command: install everything the tests need, then lint, type-check and run
# the whole test suite (slow cases included). `.ci/run` calls exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[all,test]"
if [ -f scripts/system-deps.sh ]; then bash scripts/system-deps.sh; fi
.venv/bin/ruff check .
.venv/bin/mypy
.venv/bin/pytest -q -m "slow or not slow" "$@"
