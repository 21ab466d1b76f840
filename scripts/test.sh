#!/usr/bin/env bash
# Set up everything the tests need on a fresh Debian machine, then run them.
# Installs Debian's mosquitto (the real broker the bus tests start) when missing,
# creates .venv with the project and its test extras, and runs pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto
  else
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto
  fi
fi
# the Debian package starts a system broker on 1883; the tests start their own on free ports
[ -d .venv ] || python3 -m venv .venv
.venv/bin/pip install -q --upgrade pip >/dev/null
.venv/bin/pip install -q -e '.[test]'
# compile the planner's and the escape guard's numba kernels into their cache once, before the test processes start
.venv/bin/python -c 'from companion.planner.params import PlannerParams; from companion.planner.planner import Planner; from companion.planner import kernels_distance; Planner(PlannerParams(n_uavs=1)); kernels_distance.kernel("min_distance")'
# with arguments: plain pytest on them
if [ "$#" -gt 0 ]; then exec .venv/bin/pytest "$@"; fi
# without: the whole suite in two phases. The headless tests (CPU-bound, no sockets, no
# wall clock) run on every core (pytest-xdist); the integration tests (live processes on
# loopback, paced by the wall clock, whose event loops must not be starved) run alone after.
status=0
.venv/bin/pytest -m "not integration" -n "${TEST_WORKERS:-auto}" || status=$?
.venv/bin/pytest -m integration || status=$?
exit "$status"
