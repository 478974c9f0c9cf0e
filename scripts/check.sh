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
# two worker processes: half the suite waits on DDS peers, subprocesses and real-time loops
# (one process: 27-29 min on this 2-core machine; two: 19-20 min, the same tests passing);
# the DDS tests claim their domains by lock file and the rclpy venv is built under a lock, so
# workers do not collide. Tests marked `alone` check the load they make (a flood of junk
# samples): they run after the others, in one process. `-n 0` runs everything in one process.
.venv/bin/pytest -q -m "(slow or not slow) and not alone" -n 2 "$@"
.venv/bin/pytest -q -m alone "$@" || [ $? -eq 5 ]  # 5: none selected
