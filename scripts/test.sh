#!/usr/bin/env bash
# Set up (scripts/setup.sh), then lint and run the tests from the venv.
# Usage: scripts/test.sh [PYTEST ARGS...]   e.g. scripts/test.sh test/test_interfaces.py -x
# With no path among the arguments, pytest runs test/. Exits with pytest's code; pytest's 5
# (no tests collected) is a failure too.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
# shellcheck source=scripts/env.sh
source "$ROOT/scripts/env.sh"
cd "$ROOT"

# Lint (ruff.toml: ament's style, complexity) fails the run, before any test.
# (Folders that git does not have yet, being empty, are left out.)
lint=()
for d in aghf_planner msg_adapters test bench; do
  if [ -d "$d" ]; then lint+=("$d"); fi
done
echo "[test] ruff check ${lint[*]}"
if ! ruff check "${lint[@]}"; then
  echo '[test] FAILED: ruff reported findings' >&2
  exit 1
fi

# testpaths applies only when no path is given, so extra arguments pass through unchanged.
echo "[test] python -m pytest -q $*"
rc=0
python -m pytest -q -o testpaths=test "$@" || rc=$?
if [ "$rc" -eq 5 ]; then
  echo '[test] FAILED: pytest collected no tests' >&2
fi
exit "$rc"
