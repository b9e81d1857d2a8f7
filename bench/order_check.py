#!/usr/bin/env python3
"""Does a mesh depend on the point set only, or on the order of the points too?

    bench/order_check.py QUADCLOUD WORK NAME [--orders K] [--flags "--faces 1000"] FILE.ply [FILE.ply ...]

The PLY files (one cloud, or the scans of one cloud, each with the same vertex record and no other
element) are merged into one file in the order given (order 0), then written K - 1 more times with
the same vertex records in seeded random orders (orders 1..K-1; the bytes of every record kept, so
each file holds exactly the same points). Each is meshed by `QUADCLOUD mesh FILE -o NAME_k.drc
--triangles NAME_k.obj --diagnostics NAME_k.json -q FLAGS`. One line per order (exit, faces, chi /
boundary loops / components, the hash of the quad mesh) and a verdict: "identical" when every order
gives the same bytes (quads and triangles), else how many distinct meshes and topologies. With
--json OUT.json the rows are appended to OUT (a list). Used for bench/README.md, "input order".
"""
import argparse
import hashlib
import json
import os
import shlex
import subprocess
import sys
import time

import numpy as np

SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
         "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def read_vertices(path):
    """(header lines after the vertex count, the vertex records as an n x record uint8 array)."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise SystemExit(f"{path}: not a PLY file")
    end += len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    fmt, n, record, props, element = None, 0, 0, [], None
    for line in lines:
        w = line.split()
        if not w:
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            element = w[1]
            if element == "vertex":
                n = int(w[2])
            elif int(w[2]) != 0:
                raise SystemExit(f"{path}: element '{element}' besides the vertices (point clouds only)")
        elif w[0] == "property" and element == "vertex":
            if w[1] == "list":
                raise SystemExit(f"{path}: a list property in the vertices")
            record += SIZES[w[1]]
            props.append(line)
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        raise SystemExit(f"{path}: {fmt} (binary PLY only)")
    rows = np.frombuffer(data, dtype=np.uint8, count=n * record, offset=end).reshape(n, record)
    return (fmt, tuple(props)), rows


def write_vertices(path, layout, rows):
    fmt, props = layout
    with open(path, "wb") as f:
        f.write((f"ply\nformat {fmt} 1.0\nelement vertex {len(rows)}\n" + "\n".join(props) + "\nend_header\n").encode())
        f.write(np.ascontiguousarray(rows).tobytes())


def digest(path):
    if not os.path.exists(path):
        return None
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()[:12]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("quadcloud")
    ap.add_argument("work")
    ap.add_argument("name")
    ap.add_argument("files", nargs="+")
    ap.add_argument("--orders", type=int, default=4)
    ap.add_argument("--flags", default="")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    os.makedirs(args.work, exist_ok=True)
    layout, parts = None, []
    for path in args.files:
        lay, rows = read_vertices(path)
        if layout is not None and lay != layout:
            raise SystemExit(f"{path}: another vertex layout than {args.files[0]}")
        layout = lay
        parts.append(rows)
    rows = np.concatenate(parts)
    results = []
    for k in range(args.orders):
        order = np.arange(len(rows)) if k == 0 else np.random.default_rng(k).permutation(len(rows))
        cloud = os.path.join(args.work, f"{args.name}_order{k}.ply")
        write_vertices(cloud, layout, rows[order])
        stem = os.path.join(args.work, f"{args.name}_{k}")
        out = {"quads": stem + ".drc", "triangles": stem + ".obj", "diagnostics": stem + ".json"}
        for f in out.values():
            if os.path.exists(f):
                os.remove(f)
        cmd = [args.quadcloud, "mesh", cloud, "-o", out["quads"], "--triangles", out["triangles"],
               "--diagnostics", out["diagnostics"], "-q"] + shlex.split(args.flags)
        start = time.perf_counter()
        proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - start
        r = {"order": k, "exit": proc.returncode, "wall": round(wall, 2), "faces": None, "topology": None,
             "quads": digest(out["quads"]), "triangles": digest(out["triangles"]),
             "reason": proc.stderr.strip().splitlines()[-1][:200] if proc.returncode and proc.stderr.strip() else ""}
        if proc.returncode == 0 and os.path.exists(out["diagnostics"]):
            with open(out["diagnostics"]) as f:
                t = json.load(f)["quad_metrics"]["topology"]
            r["faces"] = t["faces"]
            r["topology"] = [t["euler"], t["boundary_loops"], t["components"]]
        os.remove(cloud)
        results.append(r)
        what = (f"faces {r['faces']} chi/loops/pieces {r['topology']} quads {r['quads']}" if r["exit"] == 0
                else f"exit {r['exit']}: {r['reason'][:120]}")
        print(f"  {args.name} order {k}: {what} ({wall:.1f} s)", flush=True)
    meshes = {(r["exit"], r["quads"], r["triangles"], r["reason"]) for r in results}
    topologies = {(r["exit"], tuple(r["topology"]) if r["topology"] else None) for r in results}
    faces = {r["faces"] for r in results}
    verdict = ("identical" if len(meshes) == 1 else
               f"{len(meshes)} distinct outputs, {len(topologies)} verdicts/topologies, faces {sorted(faces, key=str)}")
    print(f"{args.name}: {len(rows)} points, {args.orders} orders: {verdict}", flush=True)
    if args.json:
        old = []
        if os.path.exists(args.json):
            with open(args.json) as f:
                old = json.load(f)
        old.append({"name": args.name, "flags": args.flags, "points": len(rows), "verdict": verdict, "runs": results})
        with open(args.json, "w") as f:
            json.dump(old, f, indent=1)
    return 0 if len(meshes) == 1 else 1


if __name__ == "__main__":
    sys.exit(main())
