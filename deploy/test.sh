#!/usr/bin/env bash
# The test command: set up (if needed), lint, then run the whole suite.
# pytest exits 5 when it collected no test; that is a failure here like any non-zero code.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/deploy/setup-venv.sh"
cd "$root"
# the suite runs the compiled kernels (tests/conftest.py): compile them now, with progress, into
# the user's cache; with the cache valid this only loads them (about 2 s). The daemon and the demo
# need none of this: they run the numpy supervisor ([kernels] live).
.venv/bin/python -m fdi_service.commands.warm
.venv/bin/ruff check .
.venv/bin/ruff format --check .
status=0
.venv/bin/python -m pytest "$@" || status=$?
if [ "$status" -eq 5 ]; then
    echo "pytest collected no tests: failing" >&2
fi
exit "$status"
