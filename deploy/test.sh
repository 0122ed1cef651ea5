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
# a worker per core and one more (at most 5: each worker loads the kernels), as some tests wait
# in real time (live streams, floods) while the others compute: on 2 cores 3 workers took
# 4 min 8 s against 2 workers' 4 min 21-33 s. One test module to a worker so that a module's
# fixtures are built once, in the order tests/conftest.py gives (the longest first; not xdist's
# reordering by the number of tests in a module).
workers=$(($(nproc) + 1))
workers=$((workers > 5 ? 5 : workers))
status=0
.venv/bin/python -m pytest -n "$workers" --dist loadscope --no-loadscope-reorder "$@" \
    || status=$?
if [ "$status" -eq 5 ]; then
    echo "pytest collected no tests: failing" >&2
fi
exit "$status"
