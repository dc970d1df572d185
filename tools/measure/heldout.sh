#!/usr/bin/env bash
# The held-out simulated trials of issue 12's protocol: seeds, paces and
# segments no tuning used, made with `incline simulate` (the handbook's
# defaults: 100 Hz, noise 0.05 m/s^2, 3 deg misalignment), then scored by
# the filter's `tune` example (every method's RMS inclination error and the
# ratios to the low-pass baselines).
#
#   tools/measure/heldout.sh [DIR]        # DIR defaults to /tmp/incline-heldout
#   PARAMS='[smoother]
#   vertical_stage = false' tools/measure/heldout.sh
#
# Tuning uses ../shared/data/sim (and seeds 1001-1014 of this simulator);
# never choose a parameter on these trials: they are for reporting.
set -euo pipefail
cd "$(dirname "$0")/../.."
dir=${1:-/tmp/incline-heldout}
bin=./target/release/incline
[ -x "$bin" ] || cargo build --release --bin incline
mkdir -p "$dir"
sim() { # name, then incline simulate's flags
    local name=$1; shift
    [ -f "$dir/$name.csv" ] || "$bin" simulate --out "$dir" --name "$name" "$@" >/dev/null
}
seed=701
for seg in trunk pelvis; do
    for pace in 2.5 4.0 6.0; do
        sim "crate_${seg}_p${pace}_s${seed}" --scenario crate --segment "$seg" --pace "$pace" --seed "$seed"
        seed=$((seed + 1))
    done
done
sim crate_trunk_p3.5_off_s913 --scenario crate --segment trunk --pace 3.5 --seed 913 --offset 0.6,0,-0.4
sim adl_trunk_30min_s555 --scenario adl --segment trunk --duration 1800 --seed 555
sim adl_pelvis_30min_s556 --scenario adl --segment pelvis --duration 1800 --seed 556
sim crate_trunk_p3.5_gyro_s917 --scenario crate --segment trunk --pace 3.5 --seed 917 --gyro
sim crate_pelvis_p3.0_gyro_s919 --scenario crate --segment pelvis --pace 3.0 --seed 919 --gyro
DIR="$dir" cargo run -q --release -p incline-filter --example tune
