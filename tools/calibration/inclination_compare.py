#!/usr/bin/env python3
"""Inclination accuracy with and without the online calibration.

`incline estimate` (kalman) and `incline estimate --calibrate` on every
trial in ../shared/data/sim, and on simulated trials with gain errors
(+-2 %, offsets +-50 mg, held-out seeds), each scored with `incline
evaluate` (rms inclination error, degrees). Prints a Markdown table.

    python3 tools/calibration/inclination_compare.py --incline target/release/incline
"""
import argparse
import glob
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile


def rms(inc, rec, truth, scratch, calibrate):
    out = os.path.join(scratch, "est.csv")
    cmd = [inc, "estimate", rec, "-o", out] + (["--calibrate"] if calibrate else [])
    subprocess.run(cmd, check=True, stderr=subprocess.DEVNULL)
    ev = subprocess.run([inc, "evaluate", out, truth], check=True, capture_output=True, text=True)
    os.remove(out)
    return json.loads(ev.stdout.splitlines()[0])["rms_incl_deg"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--incline", default="target/release/incline")
    ap.add_argument("--data", default=os.path.join(os.path.dirname(__file__), "../../../shared/data/sim"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[201, 202, 203])
    ap.add_argument("--adl-minutes", type=float, default=120.0)
    a = ap.parse_args()
    scratch = tempfile.mkdtemp(prefix="incline-incl-")
    rows = []
    try:
        for truth in sorted(glob.glob(os.path.join(a.data, "*.truth.csv"))):
            name = os.path.basename(truth)[: -len(".truth.csv")]
            rec = os.path.join(a.data, name + ".csv")
            rows.append(("existing", name, rms(a.incline, rec, truth, scratch, False),
                         rms(a.incline, rec, truth, scratch, True)))
            print(rows[-1], flush=True)
        for seed in a.seeds:
            r = random.Random(seed)
            gain = ",".join(f"{r.uniform(-0.02, 0.02):.5f}" for _ in range(3))
            off = ",".join(f"{r.uniform(-0.05, 0.05) * 9.81:.5f}" for _ in range(3))
            for scen, seg, dur in [("adl", "trunk", a.adl_minutes * 60), ("adl", "pelvis", a.adl_minutes * 60),
                                   ("crate", "trunk", 120.0)]:
                name = f"gain_{scen}_{seg}_{seed}"
                subprocess.run([a.incline, "simulate", "--scenario", scen, "--segment", seg,
                                "--duration", str(dur), "--seed", str(seed), "--gain", gain,
                                "--offset", off, "--out", scratch, "--name", name],
                               check=True, stderr=subprocess.DEVNULL)
                rec = os.path.join(scratch, name + ".csv")
                truth = os.path.join(scratch, name + ".truth.csv")
                rows.append(("gain error", name, rms(a.incline, rec, truth, scratch, False),
                             rms(a.incline, rec, truth, scratch, True)))
                print(rows[-1], flush=True)
                os.remove(rec)
                os.remove(truth)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    print()
    print("| set | trial | kalman rms deg | kalman --calibrate rms deg | change |")
    print("|---|---|---|---|---|")
    for s, n, x, y in rows:
        print(f"| {s} | {n} | {x:.4f} | {y:.4f} | {y - x:+.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
