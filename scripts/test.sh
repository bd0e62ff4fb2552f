#!/usr/bin/env bash
# Set up everything (scripts/setup.sh, idempotent) and run the test suite.
# Extra arguments go to pytest, e.g. `scripts/test.sh -k tree -x`.
# Needs only bash, Python 3.11, gcc and cmake: no make, no ROS install.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# shellcheck disable=SC1091
. scripts/env.sh
rc=0
python -m pytest test -q "$@" || rc=$?
# pytest exits 5 when it collected no tests: that is a failure here, not a pass.
if [ "$rc" -eq 5 ]; then
    echo "scripts/test.sh: ERROR: pytest collected no tests (exit 5); expected tests under test/" >&2
    exit 1
fi
exit "$rc"
