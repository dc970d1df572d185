#!/usr/bin/env bash
# The tuning set of issue 12's protocol: the four tuning trials of
# ../shared/data/sim plus `incline simulate` seeds 1001-1014 (crate lifting,
# trunk and pelvis, paces 2.0-7.0, four with a constant offset: seeds
# 1011/1012 once with an offset and once with its opposite; four
# 30 min ADL trials, two with an offset: seeds 1013/1014 once without and
# once with), scored by the filter's `tune` example. Parameters are chosen on
# these; tools/measure/heldout.sh is for reporting only.
#
#   tools/measure/tuneset.sh [DIR]        # DIR defaults to /tmp/incline-tuneset
#   PARAMS='[offset]
#   dynamic_sd_per_var_acc_only = 0.05' tools/measure/tuneset.sh
#
# The search example takes these trials by path, e.g. (a half to search, the
# other half scored beside it, the ADL trials and the BROAD tuning half as
# constraints):
#   D=/tmp/incline-tuneset
#   BROAD=../shared/data/broad CONSTRAIN="$D/adl_trunk_30min_s1013 ..." \
#   VAL="$D/crate_trunk_p3.2_s1002 ..." FIX=freq,damping,act_tau,noise \
#   ./target/release/examples/search kalman 1000 $D/crate_pelvis_p3.5 ...
set -euo pipefail
cd "$(dirname "$0")/../.."
dir=${1:-/tmp/incline-tuneset}
bin=./target/release/incline
[ -x "$bin" ] || cargo build --release --bin incline
mkdir -p "$dir"
for n in crate_pelvis_p3.5 crate_pelvis_p7.0 crate_trunk_p3.0 crate_trunk_p5.0; do
    for f in "$n.csv" "$n.truth.csv"; do
        [ -f "$dir/$f" ] || cp "../shared/data/sim/$f" "$dir/"
    done
done
sim() { # name, then incline simulate's flags
    local name=$1; shift
    [ -f "$dir/$name.csv" ] || "$bin" simulate --out "$dir" --name "$name" "$@" >/dev/null
}
sim crate_trunk_p2.0_s1001 --scenario crate --segment trunk --pace 2.0 --seed 1001
sim crate_trunk_p3.2_s1002 --scenario crate --segment trunk --pace 3.2 --seed 1002
sim crate_trunk_p4.5_s1003 --scenario crate --segment trunk --pace 4.5 --seed 1003
sim crate_trunk_p5.5_s1004 --scenario crate --segment trunk --pace 5.5 --seed 1004
sim crate_trunk_p7.0_s1005 --scenario crate --segment trunk --pace 7.0 --seed 1005
sim crate_pelvis_p2.0_s1006 --scenario crate --segment pelvis --pace 2.0 --seed 1006
sim crate_pelvis_p3.2_s1007 --scenario crate --segment pelvis --pace 3.2 --seed 1007
sim crate_pelvis_p4.5_s1008 --scenario crate --segment pelvis --pace 4.5 --seed 1008
sim crate_pelvis_p5.5_s1009 --scenario crate --segment pelvis --pace 5.5 --seed 1009
sim crate_pelvis_p2.8_s1010 --scenario crate --segment pelvis --pace 2.8 --seed 1010
sim crate_trunk_p3.8_off_s1011 --scenario crate --segment trunk --pace 3.8 --seed 1011 --offset 0.5,-0.3,0.2
sim crate_pelvis_p4.0_off_s1012 --scenario crate --segment pelvis --pace 4.0 --seed 1012 --offset -0.4,0.3,0.5
sim crate_trunk_p3.8_negoff_s1011 --scenario crate --segment trunk --pace 3.8 --seed 1011 --offset=-0.5,0.3,-0.2
sim crate_pelvis_p4.0_negoff_s1012 --scenario crate --segment pelvis --pace 4.0 --seed 1012 --offset 0.4,-0.3,-0.5
sim adl_trunk_30min_s1013 --scenario adl --segment trunk --duration 1800 --seed 1013
sim adl_pelvis_30min_s1014 --scenario adl --segment pelvis --duration 1800 --seed 1014
sim adl_trunk_30min_off_s1013 --scenario adl --segment trunk --duration 1800 --seed 1013 --offset 0.4,-0.3,0.5
sim adl_pelvis_30min_off_s1014 --scenario adl --segment pelvis --duration 1800 --seed 1014 --offset -0.5,0.3,-0.3
DIR="$dir" cargo run -q --release -p incline-filter --example tune
