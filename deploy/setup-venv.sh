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
    # uv resolves and installs the same versions as pip, in parallel, from the same registry:
    # the set-up's install takes seconds instead of half a minute. pip stays the fallback.
    # Nothing is byte-compiled here: most of what the test extras bring is never imported, and
    # deploy/test.sh and deploy/demo.sh let Python write the bytecode of what is.
    if "$venv/bin/python" -m pip install --quiet "uv>=0.5,<1" \
        && "$venv/bin/uv" pip install --quiet --python "$venv/bin/python" -e "$root[test]"; then
        :
    else
        echo "setup-venv: uv unavailable, installing with pip" >&2
        "$venv/bin/python" -m pip install --quiet --upgrade pip
        "$venv/bin/python" -m pip install --quiet --no-compile -e "$root[test]"
    fi
    rm -f "$venv"/.installed-*
    touch "$stamp"
fi
