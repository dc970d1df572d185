#!/usr/bin/env python3
"""Parameter recovery of `incline calibrate` on simulated days.

For each seed and segment: draw a sensor (gain error +-2 %, offset +-50 mg,
offset drift +-1 mg/degC, gain drift +-2e-4 /degC per axis), simulate daily
life with a daily temperature cycle (`incline simulate --temp`), run
`incline calibrate` on the recording as the station would, and compare every
parameter with the truth in units of its reported sd. Prints one JSON line
per trial and a Markdown summary. Files go to a scratch folder and are
deleted after each trial.

Tuning used seed 1 (trunk) only; report on other seeds (default 101-105).

    python3 tools/calibration/sim_recovery.py --incline target/release/incline \
        --seeds 101 102 103 104 105 --days 1
"""
import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile

G0 = 9.81  # the simulator's gravity
CAL = None  # --calibration settings file


def draw(seed):
    r = random.Random(seed)
    u = lambda a: [r.uniform(-a, a) for _ in range(3)]
    return {
        "gain": u(0.02),
        "offset_mg": u(50.0),
        "temp_mg_per_c": u(1.0),
        "gain_per_c": u(2e-4),
    }


def fmt3(v):
    return ",".join(f"{x:.9g}" for x in v)


def trial(inc, seed, seg, days, rate, scratch):
    s = draw(seed * 10 + ["trunk", "pelvis", "thigh"].index(seg))
    name = f"cal_{seg}_{seed}"
    cmd = [
        inc, "simulate", "--scenario", "adl", "--segment", seg,
        "--duration", str(days * 86400), "--rate", str(rate), "--seed", str(seed),
        "--offset", fmt3([o * G0 / 1000 for o in s["offset_mg"]]),
        "--gain", fmt3(s["gain"]),
        "--offset-per-c", fmt3([c * G0 / 1000 for c in s["temp_mg_per_c"]]),
        "--gain-per-c", fmt3(s["gain_per_c"]),
        "--temp", "--temp-amp", "6", "--out", scratch, "--name", name,
    ]
    subprocess.run(cmd, check=True, stderr=subprocess.DEVNULL)
    os.remove(os.path.join(scratch, name + ".truth.csv"))
    params = os.path.join(scratch, "g.toml")
    with open(params, "w") as f:
        f.write(f"gravity_mps2 = {G0}\n")
    extra = ["--calibration", CAL] if CAL else []
    out = subprocess.run(
        [inc, "calibrate", os.path.join(scratch, name + ".csv"), "--params", params] + extra,
        check=True, capture_output=True, text=True,
    ).stdout
    os.remove(os.path.join(scratch, name + ".csv"))
    c = json.loads(out)
    truth = {
        "offset_mg": s["offset_mg"],
        "gain": [1 + g for g in s["gain"]],
        "temp_coeff_mg_per_c": s["temp_mg_per_c"],
        "gain_temp_per_c": s["gain_per_c"],
    }
    rows = []
    for i, key in enumerate(["offset_mg", "gain", "temp_coeff_mg_per_c", "gain_temp_per_c"]):
        for k in range(3):
            obs = c["observed"][i][k]
            z = (c[key][k] - truth[key][k]) / c[key + "_sd"][k]
            rows.append({"param": f"{key}[{'xyz'[k]}]", "observed": obs, "z": z,
                         "est": c[key][k], "sd": c[key + "_sd"][k], "truth": truth[key][k]})
    return {
        "seed": seed, "segment": seg, "days": days,
        "error_before_mg": c["error_before_mg"], "error_after_mg": c["error_after_mg"],
        "still_windows": c["still_windows"], "sphere_populated": c["sphere_populated"],
        "params": rows,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--incline", default="target/release/incline")
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103, 104, 105])
    ap.add_argument("--segments", nargs="+", default=["trunk", "pelvis", "thigh"])
    ap.add_argument("--days", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--calibration", default=None, help="calibration settings TOML")
    a = ap.parse_args()
    global CAL
    CAL = a.calibration
    scratch = tempfile.mkdtemp(prefix="incline-cal-")
    results = []
    try:
        for seed in a.seeds:
            for seg in a.segments:
                r = trial(a.incline, seed, seg, a.days, a.rate, scratch)
                results.append(r)
                print(json.dumps(r), flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    print()
    print("| seed | segment | before mg | after mg | still windows | observed | within 2 sd | worst abs z | not observed |")
    print("|---|---|---|---|---|---|---|---|---|")
    n_obs = n_in = 0
    for r in results:
        obs = [p for p in r["params"] if p["observed"]]
        inn = [p for p in obs if abs(p["z"]) <= 2]
        n_obs += len(obs)
        n_in += len(inn)
        worst = max((abs(p["z"]) for p in obs), default=float("nan"))
        miss = " ".join(p["param"] for p in r["params"] if not p["observed"]) or "-"
        print(f"| {r['seed']} | {r['segment']} | {r['error_before_mg']:.2f} | {r['error_after_mg']:.2f} "
              f"| {r['still_windows']} | {len(obs)}/12 | {len(inn)}/{len(obs)} | {worst:.2f} | {miss} |")
    print(f"\nobserved parameters within 2 sd: {n_in}/{n_obs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
