#!/usr/bin/env python3
"""Benchmark harness: runs `quadcloud mesh` over the benchmark set and generated clouds.

Each (model, run) is a separate process, so wall time is end to end (read, engine, write) and the peak
resident memory is that process's own (wait4). Per-stage times and quality metrics come from the
diagnostics JSON the command writes. Prints a table (medians over the runs, with min and max of the
wall time) and writes everything to a JSON file.

  bench/run.py [--build build] [--runs 3] [--models spot,kitten,...] [--sizes 10000,100000,1000000]
               [--out bench/results/latest.json] [--data ../shared/data] [-- extra quadcloud mesh flags]
               [--tubes 1000000,10000000,100000000 --cloud-dir DIR]

--tubes adds open cylinders (r 1, h 2; genus 0, 2 boundary loops) of those sizes, written by gen_cloud as
float32 binary PLY (12 bytes a point: 120 MB at 10M, 1.2 GB at 100M) into --cloud-dir, where they are
kept and reused by later runs (default: the temporary folder, removed at the end).
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

# name -> (path under the data folder, expected genus or None, expected boundary loops or None)
MODELS = {
    "spot": ("spot/derived/spot_20k.ply", 0, 0),
    "fandisk": ("fandisk/derived/fandisk_30k.ply", 0, 0),
    "rocker-arm": ("rocker-arm/derived/rocker-arm_30k.ply", 1, 0),
    "kitten": ("kitten/derived/kitten.ply", 1, 0),
    "fertility": ("fertility/derived/fertility_50k.ply", 4, 0),
    "anchor": ("anchor/derived/anchor_30k.ply", 4, 0),
    "camelhead": ("camelhead/derived/camelhead_30k.ply", 0, 1),
    "sphere-noisy": ("sphere-20k-noisy/derived/sphere_20k.ply", 0, 0),
    "armadillo-100k": ("armadillo/derived/armadillo_100k.ply", 0, 0),
    "armadillo-1m": ("armadillo/derived/armadillo_1m.ply", 0, 0),
    "bunny-merged": ("bunny-scans/derived/bunny_merged.ply", None, None),
}
# generated shape -> (expected genus, boundary loops, components); gen_cloud makes them (--shapes)
GENERATED = {"sphere": (0, 0, 1), "torus": (1, 0, 1), "tube": (0, 2, 1), "saddle": (0, 1, 1),
             "holey_plate": (16, 0, 1), "pretzel": (3, 0, 1), "sheets": (0, 2, 2), "folded_sheet": (0, 1, 1),
             "noisy_ellipsoid": (0, 0, 1)}
TUBE = (0, 2)  # gen_cloud cylinder: open at both ends


def run_once(cmd):
    """Runs cmd, returns (wall seconds, peak RSS bytes, exit code, stderr tail)."""
    # stderr goes to a file, not a pipe: a pipe nobody reads until the end blocks a chatty child.
    with tempfile.TemporaryFile() as err_file:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        err_file.seek(0)
        err = err_file.read().decode(errors="replace")[-500:]
    proc.returncode = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_maxrss * 1024, proc.returncode, err


def bench_model(quadcloud, name, path, genus, loops, runs, extra, workdir, components=1):
    out_mesh = os.path.join(workdir, name + ".drc")
    diag_path = os.path.join(workdir, name + ".json")
    walls, rss, stage_times, diag, failure, engine = [], [], {}, None, None, []
    for _ in range(runs):
        cmd = [quadcloud, "mesh", path, "-o", out_mesh, "--diagnostics", diag_path] + extra
        wall, peak, code, err = run_once(cmd)
        if code != 0:
            failure = err.strip().splitlines()[-1] if err.strip() else f"exit {code}"
            break
        walls.append(wall)
        rss.append(peak)
        with open(diag_path) as f:
            diag = json.load(f)
        for t in diag.get("timings", []):
            stage_times.setdefault(t["stage"], []).append(t["seconds"])
        engine.append(diag.get("total_seconds", 0))
    row = {"model": name, "path": path, "runs": len(walls), "expected_genus": genus,
           "expected_loops": loops, "expected_components": components}
    if failure:
        row["failure"] = failure
        return row
    q = diag["quad_metrics"]
    topo = q["topology"]
    counts = diag.get("counts", {})
    target = counts.get("target_edge_length")
    row.update({
        # A streamed cloud: the points read (the engine saw the voxel-thinned ones, counts.stream_points_kept).
        "points": int(diag.get("counts", {}).get("stream_points_read", diag["cleaning"]["points_out"])),
        "wall_median": statistics.median(walls), "wall_min": min(walls), "wall_max": max(walls),
        "peak_rss_mib_median": statistics.median(rss) / 2**20,
        # The engine's own time, and the rest of the wall time: reading (streamed: and thinning), writing.
        "engine_seconds_median": statistics.median(engine),
        "outside_engine_seconds_median": statistics.median(w - e for w, e in zip(walls, engine)),
        "stage_median": {k: statistics.median(v) for k, v in stage_times.items()},
        "output_bytes": os.path.getsize(out_mesh),
        "faces": topo["faces"], "quad_fraction": q["quad_fraction"],
        "euler": topo["euler"], "genus": topo["genus"], "boundary_loops": topo["boundary_loops"],
        "components": topo["components"], "boundary_edges": topo["boundary_edges"],
        "nonmanifold_edges": topo["nonmanifold_edges"], "nonmanifold_vertices": topo["nonmanifold_vertices"],
        "irregular_fraction": q["irregular_vertices"] / max(1, topo["vertices"]),
        "irregular_vertices": q["irregular_vertices"], "vertices": topo["vertices"],
        "angle_rms_deg": q["angle_rms_deviation_deg"], "sj_mean": q["scaled_jacobian_mean"],
        "dist_rms": q["points_to_mesh_rms"], "edge_mean": q["edge_length_mean"], "edge_cv": q["edge_length_cv"],
        "edge_error": (q["edge_length_mean"] / target - 1) if target else None,
        "warnings": diag.get("warnings", []),
        "counts": diag.get("counts", {}),
    })
    row["topology_ok"] = ((genus is None or abs(topo["genus"] - genus) < 1e-9)
                          and (loops is None or topo["boundary_loops"] == loops)
                          and topo["nonmanifold_edges"] == 0 and topo["nonmanifold_vertices"] == 0
                          and topo["components"] == components)
    return row


def bench_info(quadcloud, parse_ply, path, runs):
    """`quadcloud info` (read and clean, as the issue's goal puts it) against `cat file > /dev/null`
    and a parse alone (bench/parse_ply), interleaved, each `runs` times (the file is in the page cache
    after the mesh runs). The goal: info within 3x of cat + parse."""
    cat, info, parse = [], [], []
    for _ in range(runs):
        with open(os.devnull, "wb") as null:
            start = time.perf_counter()
            subprocess.run(["cat", path], stdout=null, check=True)
            cat.append(time.perf_counter() - start)
            start = time.perf_counter()
            subprocess.run([quadcloud, "info", path], stdout=null, check=True)
            info.append(time.perf_counter() - start)
            if os.path.exists(parse_ply):
                out = subprocess.run([parse_ply, path, "1"], capture_output=True, text=True, check=True).stdout
                parse.append(float(out.split()[2]))
    row = {"info_seconds_median": statistics.median(info), "cat_seconds_median": statistics.median(cat)}
    if parse:
        row["parse_seconds_median"] = statistics.median(parse)
    return row


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def print_table(rows):
    head = (f"{'model':<15}{'points':>9}{'wall s':>8}{'min':>7}{'max':>7}{'MiB':>7}{'faces':>8}"
            f"{'quad%':>7}{'chi':>5}{'g':>5}{'loops':>6}{'irr%':>6}{'ang':>6}{'SJ':>6}{'dist%':>7}{'edge%':>7}{'comp':>5}{'att':>4}  ok")
    print(head)
    print("-" * len(head))
    for r in rows:
        if "failure" in r:
            print(f"{r['model']:<15} FAILED: {r['failure']}")
            continue
        print(f"{r['model']:<15}{r['points']:>9}{r['wall_median']:>8.2f}{r['wall_min']:>7.2f}{r['wall_max']:>7.2f}"
              f"{r['peak_rss_mib_median']:>7.0f}{r['faces']:>8}{100 * r['quad_fraction']:>7.1f}{r['euler']:>5}"
              f"{r['genus']:>5.1f}{r['boundary_loops']:>6}{100 * r['irregular_fraction']:>6.1f}"
              f"{r['angle_rms_deg']:>6.1f}{r['sj_mean']:>6.2f}{fmt(r['dist_rms'] and 100 * r['dist_rms'], '>7.3f')}"
              f"{fmt(r['edge_error'] and 100 * r['edge_error'], '>7.1f')}{r['components']:>5}"
              f"{int(r['counts'].get('topology_attempts', 1)):>4}  {'yes' if r['topology_ok'] else 'NO'}")
    print()
    stages = []
    for r in rows:
        for s in r.get("stage_median", {}):
            if s not in stages:
                stages.append(s)
    for r in rows:
        if "engine_seconds_median" in r:
            line = (f"  {r['model']:<15}engine {r['engine_seconds_median']:.2f} s, read/thin/write "
                    f"{r['outside_engine_seconds_median']:.2f} s")
            if "info_seconds_median" in r:
                line += f"; info {r['info_seconds_median']:.2f} s, cat {r['cat_seconds_median']:.3f} s"
                if "parse_seconds_median" in r:
                    line += f", parse {r['parse_seconds_median']:.3f} s"
            print(line)
    print()
    if stages:
        print("per-stage medians (s): " + ", ".join(stages))
        for r in rows:
            if "stage_median" in r:
                print(f"  {r['model']:<15}" + " ".join(f"{r['stage_median'].get(s, 0):.3f}" for s in stages))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--build", default=os.path.join(ROOT, "build"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--sizes", default="10000,100000,1000000", help="generated sphere/torus sizes")
    ap.add_argument("--shapes", default="sphere,torus", help="generated shapes: " + ",".join(GENERATED))
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--tubes", default="", help="generated float32 cylinder sizes (e.g. 1000000,10000000)")
    ap.add_argument("--cloud-dir", default=None, help="where generated tubes are kept between runs")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "latest.json"))
    ap.add_argument("extra", nargs="*", help="extra flags for quadcloud mesh (after --)")
    args = ap.parse_args()

    quadcloud = os.path.join(args.build, "client", "quadcloud")
    gen = os.path.join(args.build, "bench", "gen_cloud")
    rows = []
    with tempfile.TemporaryDirectory(prefix="quadcloud-bench-") as work:
        for name in [m for m in args.models.split(",") if m]:
            if name not in MODELS:
                sys.exit(f"unknown model {name}; known: {', '.join(MODELS)}")
            rel, genus, loops = MODELS[name]
            path = os.path.join(args.data, rel)
            if not os.path.exists(path):
                print(f"skip {name}: {path} not found", file=sys.stderr)
                continue
            rows.append(bench_model(quadcloud, name, path, genus, loops, args.runs, args.extra, work))
            print_progress(rows[-1])
        for size in [int(s) for s in args.sizes.split(",") if s]:
            for shape in [s for s in args.shapes.split(",") if s]:
                if shape not in GENERATED:
                    sys.exit(f"unknown shape {shape}; known: {', '.join(GENERATED)}")
                genus, loops, components = GENERATED[shape]
                path = os.path.join(work, f"{shape}_{size}.ply")
                subprocess.run([gen, shape, str(size), path], check=True)
                rows.append(bench_model(quadcloud, f"{shape}-{size // 1000}k", path, genus, loops,
                                        args.runs, args.extra, work, components))
                print_progress(rows[-1])
        for size in [int(s) for s in args.tubes.split(",") if s]:
            folder = args.cloud_dir or work
            os.makedirs(folder, exist_ok=True)
            path = os.path.join(folder, f"tube_{size}.ply")
            if not os.path.exists(path):
                subprocess.run([gen, "cylinder", str(size), path + ".part", "--float32"], check=True)
                os.rename(path + ".part", path)
            name = f"tube-{size // 1000000}m" if size >= 1000000 else f"tube-{size // 1000}k"
            rows.append(bench_model(quadcloud, name, path, TUBE[0], TUBE[1], args.runs, args.extra, work))
            rows[-1].update(bench_info(quadcloud, os.path.join(args.build, "bench", "parse_ply"), path, args.runs))
            print_progress(rows[-1])
    print()
    print_table(rows)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"machine": machine(), "runs": args.runs, "extra_flags": args.extra, "rows": rows}, f, indent=1)
    print(f"\nwrote {args.out}")
    return 0 if all("failure" not in r for r in rows) else 1


def print_progress(row):
    if "failure" in row:
        print(f"  {row['model']}: FAILED {row['failure']}", file=sys.stderr)
    else:
        print(f"  {row['model']}: {row['wall_median']:.2f} s, {row['faces']} faces", file=sys.stderr)


def machine():
    info = {"cores": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info


if __name__ == "__main__":
    sys.exit(main())
