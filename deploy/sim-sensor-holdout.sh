#!/usr/bin/env bash
# Sensor faults on the simulator against an airframe identified from a nominal 6-DOF flight
# (docs/identification.md, "Identification on the simulator"): a nominal envelope flight (seed
# 1, 600 s, Dryden turbulence) -> fdi-service identify -> sim.toml; then held-out envelope
# flights of 200 s, seeds 11-14, each with one fault from 100 s to the end: a 0.05 rad/s q bias
# (IMU 1), theta noise of std 0.05 rad (the attitude estimate ATTITUDE: 10 x its 0.005 rad), a
# 10 % loss of elevator effect, a 3 m baro altitude bias, and fault-free; each replayed with
# sim.toml and scored by python -m fdi_service.evaluation.sim_sensor_holdout (found within 5 s,
# delay, named right, false alarms). Then how much the elevator-loss flights tell of a 10 % loss at
# all (python -m fdi_service.evaluation.effect_information): about the simulator's trim, which is
# what its loe scales about, and about the centre (a loss of the whole deflection).
# With the redundant units an ArduPlane streams (sim-bridge run --redundant-units) by default;
# REDUNDANT=0 flies today's single units (one IMU, one attitude, one altitude).
# Usage: deploy/sim-sensor-holdout.sh [OUTDIR]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
out=${1:-sim-sensor-holdout}
py=${PYTHON:-$root/.venv/bin/python}
export PYTHONPATH=$root${PYTHONPATH:+:$PYTHONPATH}
sim=("$py" -m sim_bridge.cli run --fast --udp off --quiet --fidelity nonlinear --excitation envelope)
if [ "${REDUNDANT:-1}" != 0 ]; then
    sim+=(--redundant-units)
fi
mkdir -p "$out/flights"
"${sim[@]}" --duration 600 --seed 1 --tlog "$out/nominal.tlog"
"$py" -m fdi_service.cli identify "$out/nominal.tlog" --config "$root/sim_bridge/identify.toml" \
    --out "$out/sim.toml" > "$out/identify.txt"
faults=("bias:q:0.05" "noise:theta:10" "loe:elevator:0.9" "bias:h:3" "")
names=(q_bias theta_noise elevator_loe baro_bias none)
for i in "${!names[@]}"; do
    for seed in 11 12 13 14; do
        name=$out/flights/s${seed}_${names[$i]}
        fault=()
        if [ -n "${faults[$i]}" ]; then
            fault=(--fault "${faults[$i]}@100-")
        fi
        "${sim[@]}" --duration 200 --seed "$seed" "${fault[@]}" --tlog "$name.tlog" \
            --truth "$name.full.jsonl"
        head -1 "$name.full.jsonl" > "$name.jsonl" && rm "$name.full.jsonl"  # the header: its faults
        "$py" -m fdi_service.cli replay "$name.tlog" --airframe "$out/sim.toml" \
            --report "$name.json" --no-progress > /dev/null
    done
done
echo "== sensor faults from 100 s, airframe identified on the nominal flight" \
    "(redundant units: ${REDUNDANT:-1})"
"$py" -m fdi_service.evaluation.sim_sensor_holdout "$out/flights"
trim_us=$("$py" -c "from sim_bridge.build import build_simulator
from sim_bridge.simulator import SimConfig
sim = build_simulator(SimConfig(duration=1, fidelity='nonlinear'), 'zagi')
print(round(sim.mapping.pwm_center_us + sim.mapping.pwm_per_rad * sim.trim.inputs()[0], 1))")
for about in "$trim_us" 1500; do
    echo "== the information about the elevator's effect after the onset (about $about us)"
    "$py" -m fdi_service.evaluation.effect_information "$out/sim.toml" \
        "$out"/flights/s*_elevator_loe.tlog --part elevator --loss 0.1 --about-pwm "$about" --from 100
done
