#!/usr/bin/env bash
# The companion computer's environment: the project and its runtime dependencies only (no test
# tools, no MAVProxy, no plotting), installed as a copy (not editable) into VENV_DIR.
#
#   bash deploy/install-onboard.sh VENV_DIR [--keep-viewer] [--extra NAME]...
#
# By default the Rerun viewer binary (the rerun_cli folder of rerun-sdk, about 280 MB) is
# removed after the install: the daemon never runs a viewer, it only writes .rrd files
# (--rerun save:...) or serves them (--rerun serve); open those on the ground station. Without it
# `rerun` and `--rerun spawn` do not work on this computer; --keep-viewer keeps it.
# --extra fleet adds the Dask client for `fdi-service fleet --dask` (not needed onboard).
# --numba-cache DIR compiles the numba kernels into DIR, so the daemon's first start loads them
# instead of compiling them (about a minute on a loaded Pi-class computer); the systemd unit uses
# /var/cache/fdi-service/numba (its CacheDirectory; systemd hands it to the service user).
# Without it they are compiled into the installing user's cache ($NUMBA_CACHE_DIR or
# ~/.cache/fdi-service/numba), which suits a daemon run as that user.
# Prints the installed size and the largest packages at the end.
set -euo pipefail
usage="usage: bash deploy/install-onboard.sh VENV_DIR [--keep-viewer] [--extra NAME]... [--numba-cache DIR]"
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
[ $# -ge 1 ] || { echo "$usage" >&2; exit 2; }
venv=$1
shift
keep_viewer=0
numba_cache=${NUMBA_CACHE_DIR:-}
extras=()
while [ $# -gt 0 ]; do
    case $1 in
        --keep-viewer) keep_viewer=1 ;;
        --extra) [ $# -ge 2 ] || { echo "$usage" >&2; exit 2; }; extras+=("$2"); shift ;;
        --numba-cache) [ $# -ge 2 ] || { echo "$usage" >&2; exit 2; }; numba_cache=$2; shift ;;
        *) echo "install-onboard.sh: unknown option $1; $usage" >&2; exit 2 ;;
    esac
    shift
done
python=${PYTHON:-python3}
"$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
    echo "install-onboard.sh: $python is older than Python 3.11" >&2; exit 2; }
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
# build from a copy of the sources, so the checkout gets no build/ or *.egg-info folders
src=$(mktemp -d)
trap 'rm -rf "$src"' EXIT
cp -r "$root/pyproject.toml" "$root/README.md" "$root/fdi_service" "$root/sim_bridge" "$src/"
spec=$src
if [ ${#extras[@]} -gt 0 ]; then
    spec="$src[$(IFS=,; echo "${extras[*]}")]"
fi
"$venv/bin/python" -m pip install --quiet --no-cache-dir --upgrade pip
"$venv/bin/python" -m pip install --quiet --no-cache-dir "$spec"
site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
if [ "$keep_viewer" -eq 0 ] && [ -d "$site/rerun_cli" ]; then
    rm -rf "$site/rerun_cli"
    echo "install-onboard.sh: removed the Rerun viewer ($site/rerun_cli); --keep-viewer keeps it"
fi
# the daemon must import and load its configuration with what is installed here
"$venv/bin/fdi-service" --help >/dev/null
"$venv/bin/python" -c 'import fdi_service.monitor, fdi_service.service'
if [ -n "$numba_cache" ]; then
    NUMBA_CACHE_DIR=$numba_cache "$venv/bin/python" -m fdi_service.commands.warm
else
    env -u NUMBA_CACHE_DIR "$venv/bin/python" -m fdi_service.commands.warm
fi
echo "install-onboard.sh: $(du -sm "$venv" | cut -f1) MB in $venv; largest:"
du -sm "$site"/* | sort -rn | head -8 | sed "s|$site/|    |"
