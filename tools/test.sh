#!/usr/bin/env bash
# The README's test command: installs what is needed into .venv, then lints, type-checks,
# checks the import directions and runs the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
# tests/deploy checks the unit with systemd-analyze (verify, and the exposure score offline);
# on a Debian CI machine without it, install systemd (a few seconds; no daemon is started).
if ! command -v systemd-analyze >/dev/null && command -v apt-get >/dev/null \
        && [ "$(id -u)" = 0 ]; then
    echo "== installing systemd for systemd-analyze"
    apt-get update -qq && apt-get install -y -qq --no-install-recommends systemd >/dev/null \
        || echo "(systemd not installable: the unit's systemd-analyze tests will skip)"
fi
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[dev]'
# The dashboard's browser tests drive Debian's chromium (never a browser Playwright downloads);
# installed when missing and we may, else those tests skip and say why.
if [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    export DEBIAN_FRONTEND=noninteractive
    { apt-get install -y -qq chromium || { apt-get update -qq && apt-get install -y -qq chromium; }; } \
        >/dev/null 2>&1 || echo "chromium could not be installed: the browser tests will skip"
fi
echo "== ruff"
.venv/bin/ruff check .
.venv/bin/ruff format --check .
echo "== mypy (strict)"
.venv/bin/mypy
echo "== import-linter"
.venv/bin/lint-imports
echo "== pytest"
.venv/bin/python -m pytest "$@"
