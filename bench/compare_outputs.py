#!/usr/bin/env python3
"""Output comparison for refactors: runs `quadcloud mesh` of two builds on the same inputs and says
whether every output is byte-identical.

  bench/compare_outputs.py --before /path/to/old/quadcloud [--after build/client/quadcloud]
                           [--build build] [--data ../shared/data] [--work DIR] [--reuse-before]
                           [--cases spot,torus,...] [--list]

Per case it compares, between the two programs:
  - the quad mesh (.drc) and the triangle mesh (--triangles, .obj) byte for byte;
  - the diagnostics JSON without its timing figures (each timings[].seconds, total_seconds and
    counts.refinement_seconds and counts.graded_seconds are dropped; the stage names and their order are kept and compared);
  - for a run that fails: the exit code and the last line of stderr (the reason).
The cases are the bench models of bench/run.py (default size, and --faces 10000 for two of them),
generated clouds (bench/gen_cloud: a torus, a 3M-point tube streamed and read whole, a noisy sphere, a
dense noisy ellipsoid, a pretzel whose coarse reference bridges its handles, a thin pretzel refused
for the points its mesh leaves uncovered, a torus of heavy noise meshed finer until it follows the
surface, a tube at 100 quads whose rims stay open), spot under
--conformal-scale 1, and the
shapes of tests/engine/topology_guard_test.cpp that take the topology guard's other paths (two sheets
2 spacings apart, split and meshed as two, also with --uniform-size; uniform_size keeping a mismatched edge; runs
repeated at a finer edge, and refused at every edge, of a clean and of a noisy cloud), a cloud of
near-duplicate points, and two runs on one worker (stages 4-6 not on a thread of their own). Models
missing from --data are skipped with a message.

Outputs go to --work (default: a temporary folder, removed at the end): before/ and after/, one
file set per case, and clouds/ for the generated inputs. With --reuse-before and a kept --work, the
before program's outputs of an earlier call are reused (--before-only makes them). Exit code 0
when every compared case is identical, 1 otherwise.
"""
import argparse
import filecmp
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from run import MODELS  # noqa: E402  (the bench models and where they live under --data)

# name -> (input: a model name of MODELS or ("gen", shape, points, gen_cloud flags), extra mesh flags)
CASES = {
    "spot": ("spot", []),
    "kitten": ("kitten", []),
    "fertility": ("fertility", []),
    "camelhead": ("camelhead", []),
    "armadillo-100k": ("armadillo-100k", []),
    "sphere-noisy": ("sphere-noisy", []),
    "fandisk": ("fandisk", []),
    "bunny-merged": ("bunny-merged", []),
    "armadillo-100k-10k": ("armadillo-100k", ["--faces", "10000"]),
    "fertility-10k": ("fertility", ["--faces", "10000"]),
    "torus": (("gen", "torus", 20000, []), []),
    # 3M points at 5000 quads: more than the 1M kept points, so it is streamed (stage "read").
    "tube-3m": (("gen", "tube", 3000000, ["--float32"]), []),
    # The same read whole: both rims are boundaries at this density (the loops' one-sided probe).
    "tube-3m-whole": (("gen", "tube", 3000000, ["--float32"]), ["--stream", "never"]),
    # Noisy and dense: the noise from nested samples, meshed from a sample of 4 points per sigma^2.
    "noisy-ellipsoid-100k": (("gen", "noisy_ellipsoid", 100000, []), []),
    # A coarse reference that bridges the handles: the fine one decides (topology_attempts > 1, graded).
    "pretzel-seed7-300": (("gen", "pretzel", 24000, ["--seed", "7"]), ["--faces", "300"]),
    # The conformal scale (an option, off by default).
    "spot-conformal": ("spot", ["--conformal-scale", "1"]),
    "sphere-gen-noisy": (("gen", "sphere", 20000, ["--noise", "0.003"]), []),
    # Two sheets 2 spacings apart: split point by point and meshed as two (stages/sheets.h), also with uniform_size.
    "sheets": (("gen", "sheets", 12000, []), []),
    "sheets-uniform": (("gen", "sheets", 12000, []), ["--uniform-size"]),
    # The pretzel at 300 quads does not keep its handles: uniform_size keeps the edge and warns; without
    # it the guard meshes finer (topology_attempts > 1).
    "pretzel-300-uniform": (("gen", "pretzel", 24000, []), ["--faces", "300", "--uniform-size"]),
    "pretzel-300": (("gen", "pretzel", 24000, []), ["--faces", "300"]),
    "pretzel-1000": (("gen", "pretzel", 24000, []), ["--faces", "1000"]),
    "holey-plate-1000": (("gen", "holey_plate", 24000, []), ["--faces", "1000"]),
    "noisy-ellipsoid": (("gen", "noisy_ellipsoid", 3000, []), ["--faces", "1000"]),
    # No edge keeps the plate's 16 holes at 100 quads: refused with what was tried.
    "holey-plate-100": (("gen", "holey_plate", 24000, []), ["--faces", "100"]),
    # A sparse noisy torus: refused with the noise and the points it would need until its noise was
    # read right (2026-12-26, branch noise: 0.183 for 0.081 -> 0.083); now meshed finer than asked.
    "torus-sparse-noisy": (("gen", "torus", 3000, ["--noise", "0.02"]), ["--faces", "1000"]),
    # One worker: stages 4-6 run on the main thread, not beside stage 7.
    "torus-1-thread": (("gen", "torus", 20000, []), ["--threads", "1"]),
    "pretzel-300-1-thread": (("gen", "pretzel", 24000, []), ["--faces", "300", "--threads", "1"]),
    # Every point of a sphere three times, 1e-7 apart: the near-duplicates are merged.
    "sphere-near-duplicates": (("gen", "sphere", 10000, ["--triple"]), []),
    # Handles both references read closed: refused, the mesh leaving their points uncovered.
    "pretzel-thin-300": (("gen", "pretzel_thin", 40000, []), ["--faces", "300"]),
    # Noise 30% of the tube radius: meshed finer than 5 sigmas until the mesh follows the surface.
    "torus-noise-03": (("gen", "torus", 100000, ["--noise", "0.03"]), []),
    # Rims 9 edges around: kept open as real boundaries (small holes were filled).
    "tube-100": (("gen", "tube", 100000, []), ["--faces", "100"]),
}

TIMING_COUNTS = {"refinement_seconds", "graded_seconds"}


def without_timings(diag):
    """The diagnostics with every wall-clock figure taken out (stage names kept, in order)."""
    d = dict(diag)
    d["timings"] = [t["stage"] for t in diag.get("timings", [])]
    d.pop("total_seconds", None)
    d["counts"] = {k: v for k, v in diag.get("counts", {}).items() if k not in TIMING_COUNTS}
    return d


def triple_points(path, out):
    """Writes the cloud of gen_cloud's double PLY `path` with every point three times, 1e-7 apart."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header, body = data[:end].decode(), data[end:]
    if "property double x" not in header:
        raise ValueError(f"{path}: not a double PLY")
    n = len(body) // 24
    points = struct.unpack(f"<{3 * n}d", body[:24 * n])
    tripled = []
    for i in range(n):
        x, y, z = points[3 * i:3 * i + 3]
        tripled += [x, y, z, x + 1e-7, y, z, x, y + 1e-7, z]
    with open(out, "wb") as f:
        f.write(header.replace(f"element vertex {n}", f"element vertex {3 * n}").encode())
        f.write(struct.pack(f"<{len(tripled)}d", *tripled))


def generated_cloud(gen, spec, cloud_dir):
    """The cloud of a ("gen", shape, points, flags) case, made once; --triple is ours, not gen_cloud's."""
    _, shape, points, flags = spec
    name = f"{shape}_{points}" + "".join(f.strip("-") for f in flags) + ".ply"
    path = os.path.join(cloud_dir, name)
    if not os.path.exists(path):
        gen_flags = [f for f in flags if f != "--triple"]
        subprocess.run([gen, shape, str(points), path + ".tmp.ply"] + gen_flags, check=True, stdout=subprocess.DEVNULL)
        if "--triple" in flags:
            triple_points(path + ".tmp.ply", path + ".tripled.ply")
            os.replace(path + ".tripled.ply", path + ".tmp.ply")
        os.replace(path + ".tmp.ply", path)
    return path


def run_case(quadcloud, inp, extra, out_dir, case):
    """Runs one case; returns a dict of what to compare (paths of the outputs, exit, reason)."""
    os.makedirs(out_dir, exist_ok=True)
    files = output_files(out_dir, case)
    for f in files.values():
        if os.path.exists(f):
            os.remove(f)
    cmd = [quadcloud, "mesh", inp, "-o", files["quads"], "--triangles", files["triangles"],
           "--diagnostics", files["diagnostics"], "-q"] + extra
    start = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = proc.stderr.decode(errors="replace").strip().splitlines()
    r = {"exit": proc.returncode, "reason": err[-1] if err else "", "seconds": time.perf_counter() - start,
         "files": {k: v for k, v in files.items() if os.path.exists(v)}}
    with open(os.path.join(out_dir, case + ".run.json"), "w") as f:
        json.dump({k: v for k, v in r.items() if k != "files"}, f)
    return r


def output_files(out_dir, case):
    stem = os.path.join(out_dir, case)
    return {"quads": stem + ".drc", "triangles": stem + ".obj", "diagnostics": stem + ".json"}


def load_record(out_dir, case):
    """The outcome of an earlier run_case into out_dir (which may have been moved since), or None."""
    path = os.path.join(out_dir, case + ".run.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        r = json.load(f)
    r["files"] = {k: v for k, v in output_files(out_dir, case).items() if os.path.exists(v)}
    return r


def compare(before, after):
    """Returns a list of differences (empty: identical)."""
    diffs = []
    if before["exit"] != after["exit"]:
        diffs.append(f"exit {before['exit']} -> {after['exit']}")
    if before["exit"] != 0 or after["exit"] != 0:
        if before["reason"] != after["reason"]:
            diffs.append(f"reason '{before['reason']}' -> '{after['reason']}'")
        return diffs
    for kind in ("quads", "triangles"):
        b, a = before["files"].get(kind), after["files"].get(kind)
        if b is None or a is None:
            diffs.append(f"{kind}: missing ({'before' if b is None else 'after'})")
        elif not filecmp.cmp(b, a, shallow=False):
            diffs.append(f"{kind}: bytes differ")
    b, a = before["files"].get("diagnostics"), after["files"].get("diagnostics")
    if b is None or a is None:
        diffs.append("diagnostics: missing")
    else:
        with open(b) as fb, open(a) as fa:
            db, da = without_timings(json.load(fb)), without_timings(json.load(fa))
        if db != da:
            for key in sorted(set(db) | set(da)):
                if db.get(key) == da.get(key):
                    continue
                if isinstance(db.get(key), dict) and isinstance(da.get(key), dict):
                    sub = sorted(k for k in set(db[key]) | set(da[key]) if db[key].get(k) != da[key].get(k))
                    diffs.append(f"diagnostics.{key}: " + ", ".join(
                        f"{k} {db[key].get(k)} -> {da[key].get(k)}" for k in sub[:8]))
                else:
                    diffs.append(f"diagnostics.{key}: {db.get(key)} -> {da.get(key)}")
    return diffs


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", required=True, help="the quadcloud program before the change")
    ap.add_argument("--after", default=None, help="the program after it (default: BUILD/client/quadcloud)")
    ap.add_argument("--build", default=os.path.join(ROOT, "build"), help="build folder (for gen_cloud)")
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--work", default=None, help="keep inputs and outputs here (default: temporary)")
    ap.add_argument("--reuse-before", action="store_true", help="reuse the before outputs kept in --work")
    ap.add_argument("--before-only", action="store_true", help="only run the before program (into --work)")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    args = ap.parse_args()
    if args.list:
        for name, (inp, extra) in CASES.items():
            what = inp if isinstance(inp, str) else f"gen_cloud {inp[1]} {inp[2]} {' '.join(inp[3])}"
            print(f"{name:22s} {what} {' '.join(extra)}")
        return 0
    after_bin = args.after or os.path.join(args.build, "client", "quadcloud")
    gen = os.path.join(args.build, "bench", "gen_cloud")
    work = args.work or tempfile.mkdtemp(prefix="quadcloud-compare-")
    cloud_dir = os.path.join(work, "clouds")
    os.makedirs(cloud_dir, exist_ok=True)
    cases = [c for c in args.cases.split(",") if c]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        print("unknown cases: " + ", ".join(unknown), file=sys.stderr)
        return 2
    identical, different, skipped = [], [], []
    try:
        for case in cases:
            inp, extra = CASES[case]
            if isinstance(inp, str):
                path = os.path.join(args.data, MODELS[inp][0])
                if not os.path.exists(path):
                    print(f"{case:22s} skipped: no {path}")
                    skipped.append(case)
                    continue
            else:
                path = generated_cloud(gen, inp, cloud_dir)
            before = load_record(os.path.join(work, "before"), case) if args.reuse_before else None
            if before is None:
                before = run_case(args.before, path, extra, os.path.join(work, "before"), case)
            if args.before_only:
                print(f"{case:22s} before: exit {before['exit']}, {before['seconds']:.1f} s")
                sys.stdout.flush()
                continue
            after = run_case(after_bin, path, extra, os.path.join(work, "after"), case)
            diffs = compare(before, after)
            what = "exit %d" % before["exit"] if before["exit"] != 0 else "meshed"
            if diffs:
                different.append(case)
                print(f"{case:22s} DIFFERENT ({what}): " + "; ".join(diffs))
            else:
                identical.append(case)
                print(f"{case:22s} identical ({what}; {before['seconds']:.1f} s -> {after['seconds']:.1f} s)")
            sys.stdout.flush()
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    print(f"\n{len(identical)} identical, {len(different)} different, {len(skipped)} skipped")
    return 0 if not different else 1


if __name__ == "__main__":
    sys.exit(main())
