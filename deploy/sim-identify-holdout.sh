#!/usr/bin/env bash
# The identification pipeline on the simulator (docs/identification.md, "Identification on the simulator"):
# a nominal 6-DOF envelope flight (seed 1, 600 s) -> fdi-service identify -> sim.toml; then 20
# held-out flights of 200 s (seeds 11-30: engine loss, stuck elevator, stuck aileron, aileron at
# 30 % effectiveness, fault-free, onsets 80-150 s) for each excitation (envelope, manoeuvres) and
# fault site (actuator, autopilot), each scored with the identified airframe and the derived
# ZAGI model. Usage: deploy/sim-identify-holdout.sh [OUTDIR]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
out=${1:-sim-holdout}
py=${PYTHON:-$root/.venv/bin/python}
export PYTHONPATH=$root${PYTHONPATH:+:$PYTHONPATH}
sim=("$py" -m sim_bridge.cli run --fast --udp off --quiet --fidelity nonlinear)
mkdir -p "$out"
"${sim[@]}" --excitation envelope --duration 600 --seed 1 --tlog "$out/nominal.tlog"
"$py" -m fdi_service.cli identify "$out/nominal.tlog" --config "$root/sim_bridge/identify.toml" \
    --out "$out/sim.toml"
kinds=("hardover:throttle:0" "stuck:elevator" "stuck:aileron" "loe:aileron:0.3")
names=(engine elevator_stuck aileron_stuck aileron_loe)
for excitation in envelope manoeuvres; do
    for site in actuator autopilot; do
        dir=$out/$excitation-$site
        mkdir -p "$dir"
        for seed in $(seq 11 30); do
            i=$(((seed - 11) % 5))
            onset=$((80 + 10 * (seed % 8)))
            if [ $i -eq 4 ]; then
                fault=()
                name=s${seed}_none
            else
                fault=(--fault "${kinds[$i]}@$onset-")
                name=s${seed}_${names[$i]}
            fi
            "${sim[@]}" --excitation "$excitation" --duration 200 --seed "$seed" \
                --fault-site "$site" "${fault[@]}" --tlog "$dir/$name.tlog" --truth "$dir/$name.jsonl"
            "$py" -m sim_bridge.alfa_truth "$dir/$name.jsonl"
        done
        for airframe in "$out/sim.toml" zagi; do
            echo "== $excitation, fault site $site, airframe $(basename "$airframe")"
            "$py" -m fdi_service.cli score "$dir" --airframe "$airframe" | grep -E "^  recall|^fdi-service"
        done
    done
done
