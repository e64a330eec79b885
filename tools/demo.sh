#!/usr/bin/env bash
# The README's main command: installs what is needed into .venv, then runs a simulated
# autonomous navigation on the default scene, headless, printing the result and writing the
# report and the plots under out/.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[sim]'
mkdir -p out
.venv/bin/snake-sim run "$@" --report out/report.json --plot out/run
