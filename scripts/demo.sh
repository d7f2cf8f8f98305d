#!/usr/bin/env bash
# Set up, then plan the parallel-parking example and write the plan and its plots to out/.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
# shellcheck source=scripts/env.sh
source "$ROOT/scripts/env.sh"
cd "$ROOT"

mkdir -p out/plots
aghf-plan --example parallel_parking -o out/plan.json --plot out/plots "$@"
echo '[demo] wrote out/plan.json and out/plots/'
