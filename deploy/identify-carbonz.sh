#!/usr/bin/env bash
# Rebuild fdi_service/airframes/carbonz.toml from the shared ALFA flights (docs/identification.md):
# the no-failure flights whole, each failure flight up to its onset (its .truth.json), so the
# model sees only nominal flight. Usage: deploy/identify-carbonz.sh [ALFA_DIR] [OUT]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
alfa=${1:-$root/../shared/data/real/alfa}
out=${2:-$root/fdi_service/airframes/carbonz.toml}
py=${PYTHON:-$root/.venv/bin/python}
mapfile -t logs < <("$py" - "$alfa" <<'PY'
import json, pathlib, sys
for log in sorted(pathlib.Path(sys.argv[1]).glob("*.tlog")):
    onset = json.loads(log.with_name(log.stem + ".truth.json").read_text())["failure_start_s"]
    print(f"{log}:0-{onset}" if onset else log)
PY
)
[ ${#logs[@]} -gt 0 ] || { echo "identify-carbonz: no ALFA logs in $alfa" >&2; exit 2; }
"$py" -m fdi_service.cli identify "${logs[@]}" \
    --servos 2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right \
    --name carbonz --out "$out"
