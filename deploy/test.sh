#!/usr/bin/env bash
# The test command: set up (if needed), lint, then run the whole suite.
# pytest exits 5 when it collected no test; that is a failure here like any non-zero code.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/deploy/setup-venv.sh"
cd "$root"
# the set-up byte-compiles nothing: let each module's first import write its bytecode, even where
# the environment asks Python not to (PYTHONDONTWRITEBYTECODE), or every process compiles again
unset PYTHONDONTWRITEBYTECODE
# the suite runs the compiled kernels (tests/conftest.py): compile them into the user's cache
# (with the cache valid this only loads them, about 2 s) beside the tests' start. The compile
# holds the cache's lock from before its first line; a test waits for it there unless its module
# loads no kernel (marked no_kernels: the longest, the leave-one-out, runs beside the compile).
# The daemon and the demo need none of this: they run the numpy supervisor ([kernels] live).
warm_log=$(mktemp)
trap 'rm -f "$warm_log"' EXIT
.venv/bin/python -m fdi_service.commands.warm >"$warm_log" 2>&1 &
warm=$!
while [ ! -s "$warm_log" ] && kill -0 "$warm" 2>/dev/null; do sleep 0.1; done
tail -n +1 -f --pid="$warm" "$warm_log" &  # its progress lines, as they come
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# on every core (at most 4: each worker loads the kernels), one test module to a worker so that a
# module's fixtures are built once, in the order tests/conftest.py gives (the longest first; not
# xdist's reordering by the number of tests in a module).
status=0
.venv/bin/python -m pytest -n auto --maxprocesses 4 --dist loadscope --no-loadscope-reorder "$@" \
    || status=$?
if [ "$status" -eq 5 ]; then
    echo "pytest collected no tests: failing" >&2
fi
warm_status=0
wait "$warm" || warm_status=$?
if [ "$warm_status" -ne 0 ]; then
    echo "compiling the kernels failed (exit $warm_status): failing" >&2
    [ "$status" -ne 0 ] || status=$warm_status
fi
exit "$status"
