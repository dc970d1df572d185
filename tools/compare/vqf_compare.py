#!/usr/bin/env python3
"""incline against VQF on the BROAD trials: tilt RMS per trial, and speed.

    pip install vqf numpy          # for this comparison only; never a runtime dependency
    cargo build --release --bin incline && cargo build --release -p incline-filter --example speed
    python3 tools/compare/vqf_compare.py [--data ../shared/data/broad] [--speed-repeats 5]

Per trial (every file of the directory, default parameters everywhere):
  ours (gyro): `incline estimate --method kalman` (causal) and `--method smoother` (offline)
  VQF 6D:      `vqf.VQF(Ts).updateBatch` (causal, the same real-time setting as ours)
               and `vqf.offlineVQF(...)['quat6D']` (acausal: uses future samples)
  acc only:    the same files without the gyro columns: `kalman`, `lowpass-causal`,
               `lowpass` (4 Hz) and `smoother`
All scored by `incline evaluate` (rms_tilt_deg over the rows of NAME.truth.csv);
VQF's up vector is written to an estimate CSV and scored by the same command.
Trials 24, 27, 31, 33, 35 are the half parameters were tuned on ("tune");
the others were never used to choose a parameter ("test").

Speed: VQF's C++ offline batch function and its causal batch update on one
trial, timed here, and our gyro-aided kalman on the same file (the speed
example, one core), in the same run; the ratio is printed.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import vqf

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TUNE = ("24_", "27_", "31_", "33_", "35_")


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()}")
    return r.stdout


def evaluate(incline, est, truth):
    return json.loads(run([incline, "evaluate", est, truth]))["rms_tilt_deg"]


def write_est(path, t, up):
    """A minimal estimate CSV (the columns `incline evaluate` reads)."""
    incl = np.degrees(np.arccos(np.clip(up[:, 0], -1, 1)))
    z = np.zeros(len(t))
    cols = [t, incl, up[:, 0], up[:, 1], up[:, 2], z, z, z, z, z, z]
    np.savetxt(path, np.column_stack(cols), delimiter=",", fmt="%.9g",
               header="t,incl_deg,upx,upy,upz,bx,by,bz,sbx,sby,sbz", comments="")


def up_from_quat(q):
    """Up (-g/|g|) in the sensor frame from VQF's sensor-to-earth quaternion [w x y z]."""
    w, x, y, z = q.T
    return np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data", "broad"))
    ap.add_argument("--incline", default=os.path.join(ROOT, "target", "release", "incline"))
    ap.add_argument("--speed", default=os.path.join(ROOT, "target", "release", "examples", "speed"))
    ap.add_argument("--speed-repeats", type=int, default=5)
    ap.add_argument("--json", help="also write the table as JSON here")
    ap.add_argument("--speed-only", action="store_true", help="skip the accuracy table: only the side-by-side speed")
    a = ap.parse_args()
    if not os.path.isdir(a.data):
        sys.exit(f"no BROAD data at {a.data} (see ../shared/data/broad/README.md)")
    for b in (a.incline, a.speed):
        if not os.path.exists(b):
            sys.exit(f"{b} missing: cargo build --release --bin incline && cargo build --release -p incline-filter --example speed")
    names = sorted(f[:-4] for f in os.listdir(a.data) if f.endswith(".csv") and not f.endswith(".truth.csv"))
    if a.speed_only:
        speed(a, names)
        return
    cols = ["kalman", "smoother", "vqf", "vqf_offline", "acc_kalman", "acc_lp_causal", "acc_lowpass", "acc_smoother"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in names:
            rec = os.path.join(a.data, n + ".csv")
            truth = os.path.join(a.data, n + ".truth.csv")
            r = np.loadtxt(rec, delimiter=",", skiprows=1)
            t, acc, gyr = r[:, 0], np.ascontiguousarray(r[:, 1:4]), np.ascontiguousarray(r[:, 4:7])
            ts = float(np.median(np.diff(t)))
            res = {"trial": n, "split": "tune" if n.startswith(TUNE) else "test"}
            est = os.path.join(tmp, "est.csv")
            for m in ("kalman", "smoother"):
                run([a.incline, "estimate", rec, "-o", est, "--method", m])
                res[m] = evaluate(a.incline, est, truth)
            write_est(est, t, up_from_quat(vqf.VQF(ts).updateBatch(gyr, acc)["quat6D"]))
            res["vqf"] = evaluate(a.incline, est, truth)
            write_est(est, t, up_from_quat(vqf.offlineVQF(gyr, acc, None, ts)["quat6D"]))
            res["vqf_offline"] = evaluate(a.incline, est, truth)
            acc_only = os.path.join(tmp, "acc.csv")
            np.savetxt(acc_only, r[:, :4], delimiter=",", fmt="%.6f", header="t,ax,ay,az", comments="")
            for m, key in (("kalman", "acc_kalman"), ("lowpass-causal", "acc_lp_causal"),
                           ("lowpass", "acc_lowpass"), ("smoother", "acc_smoother")):
                run([a.incline, "estimate", acc_only, "-o", est, "--method", m])
                res[key] = evaluate(a.incline, est, truth)
            rows.append(res)
            print(f"{n:34} {res['split']:5} " + " ".join(f"{res[c]:7.3f}" for c in cols), flush=True)
    print()
    hdr = "| trial | split | " + " | ".join(cols) + " | kalman / vqf | smoother / vqf_offline | acc kalman / lp-causal | acc smoother / lowpass |"
    print(hdr)
    print("|" + "---|" * (len(cols) + 6))

    def line(label, split, v):
        extra = [v["kalman"] / v["vqf"], v["smoother"] / v["vqf_offline"],
                 v["acc_kalman"] / v["acc_lp_causal"], v["acc_smoother"] / v["acc_lowpass"]]
        print(f"| {label} | {split} | " + " | ".join(f"{v[c]:.3f}" for c in cols) + " | "
              + " | ".join(f"{x:.3f}" for x in extra) + " |")

    for res in rows:
        line(res["trial"], res["split"], res)
    for split in ("tune", "test", "all"):
        sel = [x for x in rows if split == "all" or x["split"] == split]
        if sel:
            line(f"mean ({len(sel)})", split, {c: float(np.mean([x[c] for x in sel])) for c in cols})
    worst = max(x["kalman"] / x["vqf"] for x in rows)
    worst_off = max(x["kalman"] / x["vqf_offline"] for x in rows)
    print(f"\nworst trial kalman / vqf (causal): {worst:.3f}; kalman / vqf_offline (acausal): {worst_off:.3f}")
    speed(a, names, rows)


def speed(a, names, rows=None):
    """Speed, side by side on one file, in this run."""
    f = os.path.join(a.data, names[0] + ".csv")
    r = np.loadtxt(f, delimiter=",", skiprows=1)
    acc, gyr = np.ascontiguousarray(r[:, 1:4]), np.ascontiguousarray(r[:, 4:7])
    ts = float(np.median(np.diff(r[:, 0])))
    best_off = best_on = 0.0
    for _ in range(a.speed_repeats):
        t0 = time.perf_counter()
        vqf.offlineVQF(gyr, acc, None, ts)
        best_off = max(best_off, len(r) / (time.perf_counter() - t0))
        v = vqf.VQF(ts)
        t0 = time.perf_counter()
        v.updateBatch(gyr, acc)
        best_on = max(best_on, len(r) / (time.perf_counter() - t0))
    ours = {}
    for l in run([a.speed, f, str(a.speed_repeats)]).splitlines():
        j = json.loads(l)
        ours[j["mode"]] = j["samples_per_s"]
    g = ours["kalman-gyro"]
    print(f"\nspeed on {names[0]} ({len(r)} samples, best of {a.speed_repeats}, one core):")
    print(f"  VQF offlineVQF (C++ batch):   {best_off / 1e6:.3f} M samples/s")
    print(f"  VQF updateBatch (C++ causal): {best_on / 1e6:.3f} M samples/s")
    print(f"  incline kalman, gyro:         {g / 1e6:.3f} M samples/s  ({g / best_off:.2f}x offlineVQF, {g / best_on:.2f}x updateBatch)")
    print(f"  incline kalman, acc only:     {ours['kalman-acc'] / 1e6:.3f} M samples/s")
    print(f"  load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"trials": rows or [], "speed": {"vqf_offline": best_off, "vqf_online": best_on, **ours}}, fh, indent=1)


if __name__ == "__main__":
    main()
