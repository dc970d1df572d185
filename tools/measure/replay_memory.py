#!/usr/bin/env python3
"""Run `incline replay` and watch every process of it.

Samples /proc every 0.2 s: anonymous memory (RssAnon; the shared-memory
pools are file-backed and not in it) and RSS per process of the replay
(the supervisor and its children), and when the first child appeared
(the supervisor up). At the end: the peak per role, the wall time, the
rows in each recording. One JSON object on stdout.

    tools/measure/replay_memory.py --incline target/release/incline \
        --out /tmp/rec day.csv day.csv ... --segment a,b,...
"""
import argparse
import json
import os
import subprocess
import sys
import time


def children(pid):
    out = []
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            with open(f"/proc/{p}/stat") as f:
                st = f.read()
        except OSError:
            continue
        ppid = int(st[st.rindex(")") + 2:].split()[1])
        if ppid == pid:
            out.append(int(p))
    return out


def status(pid):
    d = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                k, _, v = line.partition(":")
                if k in ("RssAnon", "VmRSS"):
                    d[k] = int(v.split()[0]) / 1024.0
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
        with open(f"/proc/{pid}/environ", "rb") as f:
            env = dict(
                kv.split(b"=", 1) for kv in f.read().split(b"\0") if b"=" in kv
            )
    except OSError:
        return None
    d["role"] = env.get(b"INCLINE_PROCESS", b"").decode() or (
        argv[1].decode() if len(argv) > 1 else "?"
    )
    return d


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--incline", default="target/release/incline")
    ap.add_argument("--out", required=True)
    ap.add_argument("--segment", required=True)
    ap.add_argument("--speed", default="max")
    ap.add_argument("files", nargs="+")
    a = ap.parse_args()
    cmd = [a.incline, "replay", *a.files, "--segment", a.segment, "--speed", a.speed, "--out", a.out]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    peak = {}
    first_child = None
    import threading

    err = []
    threading.Thread(target=lambda: err.extend(p.stderr), daemon=True).start()
    while p.poll() is None:
        procs = {p.pid: status(p.pid)}
        for c in children(p.pid):
            procs[c] = status(c)
            if first_child is None:
                first_child = time.monotonic() - t0
        for pid, s in procs.items():
            if not s:
                continue
            role = "supervisor" if pid == p.pid else s["role"]
            cur = peak.setdefault(role, {"anon_mb": 0.0, "rss_mb": 0.0})
            cur["anon_mb"] = max(cur["anon_mb"], s.get("RssAnon", 0.0))
            cur["rss_mb"] = max(cur["rss_mb"], s.get("VmRSS", 0.0))
        time.sleep(0.2)
    wall = time.monotonic() - t0
    rows = {}
    for seg in a.segment.split(","):
        path = os.path.join(a.out, f"{seg}.csv")
        try:
            with open(path, "rb") as f:
                rows[seg] = sum(1 for _ in f) - 1
        except OSError:
            rows[seg] = None
    print(
        json.dumps(
            {
                "exit": p.returncode,
                "wall_s": round(wall, 2),
                "first_child_s": first_child and round(first_child, 3),
                "rows": rows,
                "peak": peak,
                "stderr_tail": [l.decode(errors="replace").rstrip() for l in err[-5:]],
            }
        )
    )
    return 0 if p.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
