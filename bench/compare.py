#!/usr/bin/env python3
"""Two builds of `quadcloud` on the same clouds, runs interleaved (A B A B ...), for before/after
figures on a machine that others load: the ratios of neighbouring runs mean more than the times.

  bench/compare.py --before OLD_QUADCLOUD --after NEW_QUADCLOUD --runs 3 --out results/X.json \\
      CLOUD.ply [CLOUD.ply ...] [-- extra quadcloud mesh flags]

Per run: wall time, peak resident memory (wait4), the engine's total and per-stage seconds (the rest
of the wall time is reading, streamed thinning and writing), the load average; per cloud whether
the two builds wrote byte-identical meshes, and `quadcloud info` against `cat file > /dev/null`
(both interleaved too, --runs times each). Prints medians and writes everything as JSON.
"""
import argparse
import filecmp
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time


def timed(cmd):
    with open(os.devnull, "wb") as null:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=null, stderr=null)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"failed: {' '.join(cmd)}")
    return wall, usage.ru_maxrss * 1024


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", required=True)
    ap.add_argument("--after", required=True)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", required=True)
    ap.add_argument("clouds", nargs="+")
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    args = ap.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    builds = {"before": args.before, "after": args.after}
    result = {"extra_flags": extra, "clouds": []}
    with tempfile.TemporaryDirectory(prefix="quadcloud-compare-") as work:
        for cloud in args.clouds:
            runs = {"before": [], "after": []}
            for _ in range(args.runs):
                for name, binary in builds.items():
                    mesh = os.path.join(work, name + ".drc")
                    diag_path = os.path.join(work, name + ".json")
                    load = os.getloadavg()[0]
                    wall, peak = timed([binary, "mesh", cloud, "-o", mesh, "--diagnostics", diag_path] + extra)
                    with open(diag_path) as f:
                        diag = json.load(f)
                    runs[name].append({"wall": wall, "peak_mib": peak / 2**20, "load": load,
                                       "engine": diag["total_seconds"],
                                       "stages": {t["stage"]: t["seconds"] for t in diag["timings"]},
                                       "faces": diag["quad_metrics"]["topology"]["faces"]})
            identical = filecmp.cmp(os.path.join(work, "before.drc"), os.path.join(work, "after.drc"), shallow=False)
            info = {"before": [], "after": [], "cat": []}
            for _ in range(args.runs):
                info["cat"].append(timed(["cat", cloud])[0])
                for name, binary in builds.items():
                    info[name].append(timed([binary, "info", cloud]))
            entry = {"cloud": cloud, "identical_mesh": identical, "runs": runs,
                     "info_seconds": {k: [v if k == "cat" else v[0] for v in vals] for k, vals in info.items()},
                     "info_peak_mib": {k: [v[1] / 2**20 for v in info[k]] for k in builds}}
            result["clouds"].append(entry)
            print(f"{os.path.basename(cloud)}: identical mesh: {identical}")
            for name in builds:
                r = runs[name]
                med = lambda key: statistics.median(x[key] for x in r)
                print(f"  {name:<7} wall {med('wall'):7.2f}  engine {med('engine'):6.2f}  outside {statistics.median(x['wall'] - x['engine'] for x in r):5.2f}"
                      f"  peak {med('peak_mib'):6.0f} MiB  load {med('load'):4.1f}  info {statistics.median(entry['info_seconds'][name]):5.2f} s")
            print(f"  cat     {statistics.median(info['cat']):.3f} s")
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
