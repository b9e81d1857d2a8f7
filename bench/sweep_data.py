#!/usr/bin/env python3
"""Every benchmark model of ../shared/data (bench/run.py's MODELS with a known topology) meshed at a
range of sizes, one run each: is the output's chi, boundary loops and components the surface's?
Issue 13's "no run of quadcloud mesh over ../shared/data exits 0 with a mesh whose chi, loops or
components differ from the surface's".

  bench/sweep_data.py QUADCLOUD OUT.json [--faces 200,500,1000,2500,5000,10000,20000] [--data DIR]

Prints a row per run (right / refused / WRONG) and writes them to OUT.json. bunny-merged (no known
topology) and armadillo-1m (slow) are left out.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from run import MODELS  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("quadcloud")
    ap.add_argument("out")
    ap.add_argument("--faces", default="200,500,1000,2500,5000,10000,20000")
    ap.add_argument("--data", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data"))
    args = ap.parse_args()
    if not os.path.isdir(args.data):
        sys.exit(f"no benchmark data at {args.data}")
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for name, (rel, genus, loops) in MODELS.items():
            if genus is None or name == "armadillo-1m":
                continue
            expected = (2 - 2 * genus - loops, loops, 1)
            for faces in [int(f) for f in args.faces.split(",")]:
                obj, dj = os.path.join(work, "m.obj"), os.path.join(work, "m.json")
                if os.path.exists(dj):
                    os.remove(dj)
                cmd = [args.quadcloud, "mesh", os.path.join(args.data, rel), "-o", obj, "--diagnostics", dj, "-q",
                       "--faces", str(faces)]
                start = time.time()
                p = subprocess.run(cmd, capture_output=True, text=True)
                wall = time.time() - start
                got = None
                if p.returncode == 0:
                    t = json.load(open(dj))["quad_metrics"]["topology"]
                    got = (t["euler"], t["boundary_loops"], t["components"])
                verdict = "refused" if p.returncode else ("right" if got == expected else "WRONG")
                rows.append(dict(model=name, faces=faces, exit=p.returncode, expected=expected, got=got,
                                 verdict=verdict, wall=round(wall, 2), stderr=p.stderr.strip()[-300:]))
                print(f"{name:15s} {faces:6d} exit {p.returncode} expected {expected} got {got} {verdict} {wall:.1f}s",
                      flush=True)
    json.dump(dict(binary=args.quadcloud, rows=rows), open(args.out, "w"), indent=1)
    counts = {v: sum(r["verdict"] == v for r in rows) for v in ("right", "refused", "WRONG")}
    print(f"{len(rows)} runs: {counts['right']} right, {counts['refused']} refused, {counts['WRONG']} WRONG")


if __name__ == "__main__":
    main()
