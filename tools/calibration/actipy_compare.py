#!/usr/bin/env python3
"""Calibration error before and after: `incline calibrate` beside actipy.

For every recording given: `incline calibrate FILE` (the online estimate at
the end of the file) and actipy's offline `calibrate_gravity` on the same
samples (.cwa through `actipy.read_device`; CSV `t,ax,ay,az[,temp_c]` in
m/s^2, as `incline simulate` writes it, converted to g with --g0 and given
to `actipy.processing.calibrate_gravity`). Prints one JSON line per file
and a Markdown table.

Needs actipy (`pip install actipy`) and, for .cwa, a Java runtime (Debian:
default-jre-headless).

    python3 tools/calibration/actipy_compare.py --incline target/release/incline \
        ../shared/data/cwa/*.cwa
"""
import argparse
import json
import math
import subprocess
import sys
import tempfile
import warnings


def ours(inc, path, g0):
    cmd = [inc, "calibrate", path]
    if g0 is not None:
        with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
            f.write(f"gravity_mps2 = {g0}\n")
        cmd += ["--params", f.name]
    return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)


def theirs(path, g0):
    import actipy
    import actipy.processing as P
    import pandas as pd

    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        if path.lower().endswith(".cwa"):
            _, info = actipy.read_device(
                path, lowpass_hz=None, calibrate_gravity=True,
                detect_nonwear=False, resample_hz=None, verbose=False,
            )
        else:
            d = pd.read_csv(path)
            g = g0 or 9.80665
            df = pd.DataFrame(
                {"x": d["ax"] / g, "y": d["ay"] / g, "z": d["az"] / g},
            )
            if "temp_c" in d:
                df["temperature"] = d["temp_c"]
            df.index = pd.Timestamp("2026-01-01") + pd.to_timedelta(d["t"], unit="s")
            _, info = P.calibrate_gravity(df)
        msgs = [str(x.message) for x in w if "alibrat" in str(x.message)]
    keep = {k: v for k, v in info.items() if k.startswith("Calib")}
    keep["warnings"] = msgs
    return keep


def num(v):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.2f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--incline", default="target/release/incline")
    ap.add_argument("--g0", type=float, default=None,
                    help="1 g in m/s^2 (9.81 for incline simulate's files; default the filter's)")
    ap.add_argument("files", nargs="+")
    a = ap.parse_args()
    rows = []
    for p in a.files:
        o = ours(a.incline, p, a.g0)
        try:
            t = theirs(p, a.g0)
        except Exception as e:  # actipy or Java missing: say so, keep ours
            t = {"error": f"{type(e).__name__}: {e}"}
        r = {"file": p, "incline": {k: o[k] for k in (
            "error_before_mg", "error_after_mg", "still_windows", "health_windows",
            "sphere_populated", "temperature")}, "actipy": t}
        rows.append(r)
        print(json.dumps(r), flush=True)
    print()
    print("| file | incline before mg | incline after mg | incline still windows | actipy before mg | actipy after mg | actipy points | actipy OK |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        i, t = r["incline"], r["actipy"]
        print(f"| {r['file'].split('/')[-1]} | {num(i['error_before_mg'])} | {num(i['error_after_mg'])} "
              f"| {i['still_windows']} | {num(t.get('CalibErrorBefore(mg)'))} | {num(t.get('CalibErrorAfter(mg)'))} "
              f"| {t.get('CalibNumSamples', '-')} | {t.get('CalibOK', t.get('error', '-'))} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
