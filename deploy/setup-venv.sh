#!/usr/bin/env bash
# Idempotent set-up: creates .venv at the repository root and installs the project with its
# test extras. Everything the project needs comes from here; nothing is installed by hand.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv="$root/.venv"
stamp="$venv/.installed-$(sha1sum "$root/pyproject.toml" | cut -c1-12)"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
if [ ! -f "$stamp" ]; then
    "$venv/bin/python" -m pip install --quiet --upgrade pip
    # pip byte-compiles what it installs one file at a time: compile it here on every core
    # instead (24 + 14 s against 53 s on 2 cores), before anything imports it
    "$venv/bin/python" -m pip install --quiet --no-compile -e "$root[test]"
    "$venv/bin/python" -m compileall -q -j 0 \
        "$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_path("purelib"))')" >/dev/null
    rm -f "$venv"/.installed-*
    touch "$stamp"
fi
