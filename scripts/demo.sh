#!/usr/bin/env bash
# Set up everything (scripts/setup.sh, idempotent) and run modrobot_demo: the suite
# on the simulated module bus discovers and controls the paper's arm and a tree.
# Extra arguments go to modrobot_demo, e.g. `scripts/demo.sh --out DIR`.
# Needs only bash, Python 3.11, gcc and cmake: no make, no ROS install.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# shellcheck disable=SC1091
. scripts/env.sh
exec modrobot_demo "$@"
