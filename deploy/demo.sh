#!/usr/bin/env bash
# The main job: set up (if needed), then the end-to-end demo on loopback. The simulator flies
# the ZAGI with the paper's pitch-attitude bias; the monitor alerts, writes out/demo.rrd and
# out/demo-report.json. Extra arguments go to `fdi-service demo` (e.g. --scenario paper_actuator).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bash "$root/deploy/setup-venv.sh"
cd "$root"
# the set-up byte-compiles nothing: let each module's first import write its bytecode, even where
# the environment asks Python not to (PYTHONDONTWRITEBYTECODE), or every process compiles again
unset PYTHONDONTWRITEBYTECODE
exec .venv/bin/fdi-service demo "$@"
