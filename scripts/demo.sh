#!/usr/bin/env bash
# Set up the project in .venv on a fresh machine, then run the demo with its embedded defaults.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -d .venv ] || python3 -m venv .venv
.venv/bin/pip install -q --upgrade pip >/dev/null
.venv/bin/pip install -q -e .
exec .venv/bin/companion demo "$@"
