#!/usr/bin/env python3
"""Sweep of inputs the other sweeps do not cover (bench/README.md, "2026-12-24, sweep of unseen
inputs"): generated clouds (numpy; written as binary float32 PLY) at other scales and placements,
uneven densities, scan lines, outliers, duplicates, grids, sharp and thin-walled boxes, a Moebius
strip, touching spheres, small holes. Per case: `quadcloud mesh --faces N --diagnostics`, the exit
code, the mesh's chi / boundary loops / components against the surface's, faces, wall time.

  bench/sweep_unseen.py QUADCLOUD OUT.json [CASE ...]

With CASE names only those run (their rows replace those in an existing OUT.json). Clouds and
outputs go to $SWEEP_WORK (default /tmp/sweep_unseen); the double torus comes from
build/bench/gen_cloud. Verdicts: right, WRONG (exit 0, another topology), refused (exit != 0 with a
reason), CRASH/HANG (signal or over 60 s); "refusal" cases (a non-orientable strip: the engine's
oriented quad mesh cannot describe it) are right when refused and WRONG when meshed; "any mesh"
cases (that strip under --uniform-size) and uniform_size runs (the asked edge whatever the guard
reads) are reported as such, not as WRONG.
"""
import json, os, subprocess, sys, time
import numpy as np

BIN = sys.argv[1]
OUT = sys.argv[2]
ONLY = sys.argv[3:]  # optional case-name filter
WORK = os.environ.get('SWEEP_WORK', '/tmp/sweep_unseen')
GEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'build', 'bench', 'gen_cloud')
os.makedirs(WORK, exist_ok=True)

def write_ply(path, P):
    P = np.ascontiguousarray(np.asarray(P, dtype='<f4'))
    with open(path, 'wb') as f:
        f.write(b"ply\nformat binary_little_endian 1.0\nelement vertex %d\n"
                b"property float x\nproperty float y\nproperty float z\nend_header\n" % len(P))
        f.write(P.tobytes())

def read_ply(path):
    with open(path, 'rb') as f:
        data = f.read()
    end = data.index(b'end_header\n') + len(b'end_header\n')
    hdr = data[:end].decode()
    n = int([l for l in hdr.split('\n') if l.startswith('element vertex')][0].split()[2])
    dt = '<f4' if 'property float x' in hdr else '<f8'
    return np.frombuffer(data[end:], dtype=dt, count=3 * n).reshape(n, 3).astype(np.float64)

def gen_cloud(shape, n, seed=1):
    p = f'{WORK}/gen_{shape}_{n}_{seed}.ply'
    if not os.path.exists(p):
        subprocess.run([GEN, shape, str(n), p, '--seed', str(seed)], check=True, capture_output=True)
    return read_ply(p)

def rng(seed=0):
    return np.random.default_rng(seed)

def sphere(n, r=1.0, seed=0):
    x = rng(seed).normal(size=(n, 3))
    return r * x / np.linalg.norm(x, axis=1, keepdims=True)

def torus_uv(n, R=1.0, a=0.4, seed=0):
    g = rng(seed); u, v = [], []
    while sum(len(x) for x in u) < n:
        uu = g.uniform(0, 2 * np.pi, 2 * n); vv = g.uniform(0, 2 * np.pi, 2 * n)
        k = g.uniform(0, 1, 2 * n) < (R + a * np.cos(vv)) / (R + a)
        u.append(uu[k]); v.append(vv[k])
    return np.concatenate(u)[:n], np.concatenate(v)[:n]

def torus(n, R=1.0, a=0.4, seed=0):
    u, v = torus_uv(n, R, a, seed)
    return np.c_[(R + a * np.cos(v)) * np.cos(u), (R + a * np.cos(v)) * np.sin(u), a * np.sin(v)]

def tube(n, r=0.5, h=4.0, seed=0):
    g = rng(seed); t = g.uniform(0, 2 * np.pi, n); z = g.uniform(-h / 2, h / 2, n)
    return np.c_[r * np.cos(t), r * np.sin(t), z]

def box_surface(n, half, seed=0):
    """random points on the surface of an axis box of half-extents half (3,)"""
    g = rng(seed); hx, hy, hz = half
    areas = np.array([hy * hz, hy * hz, hx * hz, hx * hz, hx * hy, hx * hy])
    face = g.choice(6, size=n, p=areas / areas.sum())
    P = g.uniform(-1, 1, (n, 3)) * np.array(half)
    ax = face // 2; sign = np.where(face % 2 == 0, -1.0, 1.0)
    P[np.arange(n), ax] = sign * np.array(half)[ax]
    return P

def cube_grid(m):
    """a cube's faces as regular m x m grids (edge points shared, so duplicated)"""
    s = np.linspace(-1, 1, m); A, B = np.meshgrid(s, s); A = A.ravel(); B = B.ravel(); one = np.ones_like(A)
    faces = []
    for sgn in (-1, 1):
        faces += [np.c_[sgn * one, A, B], np.c_[A, sgn * one, B], np.c_[A, B, sgn * one]]
    return np.concatenate(faces)

def moebius(n, R=1.0, w=0.4, seed=0):
    g = rng(seed); pts = []
    while sum(len(p) for p in pts) < n:
        u = g.uniform(0, 2 * np.pi, 2 * n); t = g.uniform(-w, w, 2 * n)
        # area element approx |R + t cos(u/2)| -> rejection
        k = g.uniform(0, 1, 2 * n) < (R + t * np.cos(u / 2)) / (R + w)
        u, t = u[k], t[k]
        pts.append(np.c_[(R + t * np.cos(u / 2)) * np.cos(u), (R + t * np.cos(u / 2)) * np.sin(u), t * np.sin(u / 2)])
    return np.concatenate(pts)[:n]

def sphere_density(n, ratio, seed=0):
    g = rng(seed); out = []
    while sum(len(p) for p in out) < n:
        P = sphere(4 * n, seed=seed + len(out) + 1)
        # density ratio^((z+1)/2): 1 at the south pole, ratio at the north pole
        f = ratio ** ((P[:, 2] + 1) / 2) / ratio
        out.append(P[g.uniform(0, 1, len(P)) < f])
    return np.concatenate(out)[:n]

def torus_scanlines(n_dense, gap, width, seed=0):
    P = torus(n_dense, seed=seed)
    y = P[:, 1]; d = np.abs(y - np.round(y / gap) * gap)
    return P[d < width / 2]

def add_outliers(P, frac, seed=0):
    g = rng(seed); lo, hi = P.min(0), P.max(0)
    return np.concatenate([P, g.uniform(lo, hi, (int(frac * len(P)), 3))])

def add_far(P, k=5, dist=1e3, seed=0):
    g = rng(seed); d = g.normal(size=(k, 3)); d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.concatenate([P, P.mean(0) + dist * d])

def sphere_hole(n, hole_r, seed=0):
    P = sphere(n, seed=seed)
    # remove a spherical cap of chord radius hole_r around +z
    return P[P[:, 2] < np.sqrt(1 - hole_r ** 2)]

def two_spheres(n, gap, seed=0):
    a = sphere(n // 2, seed=seed); b = sphere(n // 2, seed=seed + 1)
    a[:, 0] -= 1 + gap / 2; b[:, 0] += 1 + gap / 2
    return np.concatenate([a, b])

def overlapping_spheres(n, overlap, seed=0):
    c = 1 - overlap / 2
    a = sphere(n, seed=seed); b = sphere(n, seed=seed + 1)
    a[:, 0] -= c; b[:, 0] += c
    a = a[a[:, 0] < 0]; b = b[b[:, 0] > 0]
    return np.concatenate([a, b])

def thin_box(n, wall, seed=0):
    outer = np.array([1.0, 1.0, 1.0]); inner = outer - wall
    ao = 8 * (outer[0] * outer[1] + outer[1] * outer[2] + outer[0] * outer[2])
    ai = 8 * (inner[0] * inner[1] + inner[1] * inner[2] + inner[0] * inner[2])
    no = int(n * ao / (ao + ai))
    return np.concatenate([box_surface(no, outer, seed), box_surface(n - no, inner, seed + 1)])

N = 20000
cases = []  # (name, points fn, expected (chi, loops, comps) or list of acceptable, faces, extra args, note)
def case(name, fn, exp, faces=1000, args=(), note='', any_mesh=False, refusal=False):
    cases.append(dict(name=name, fn=fn, exp=exp, faces=faces, args=list(args), note=note, any_mesh=any_mesh, refusal=refusal))

SPH, TOR, TUB = (2, 0, 1), (0, 0, 1), (0, 2, 1)
base = {'sphere': (lambda: sphere(N), SPH), 'torus': (lambda: torus(N), TOR), 'tube': (lambda: tube(N), TUB)}
for s, (fn, exp) in base.items():
    case(f'{s}', fn, exp)
    case(f'{s}_x1e-3', (lambda fn=fn: fn() * 1e-3), exp)
    case(f'{s}_x1e3', (lambda fn=fn: fn() * 1e3), exp)
    case(f'{s}_at1e5', (lambda fn=fn: fn() + 1e5), exp)
    case(f'{s}_at1e7x', (lambda fn=fn: fn() + np.array([1e7, 0, 0])), exp, note='float32 step at 1e7 is 1.0: the unit shape is destroyed; a refusal is right')
    case(f'{s}_x1e3_at1e7x', (lambda fn=fn: fn() * 1e3 + np.array([1e7, 0, 0])), exp)
    case(f'{s}_x1e-3_at1e2', (lambda fn=fn: fn() * 1e-3 + 1e2), exp, note='float32 step at 100 is 7.6e-6, spacing ~1.3e-5')
case('sphere_density10', lambda: sphere_density(N, 10), SPH)
case('sphere_density100', lambda: sphere_density(N, 100), SPH)
case('sphere_density100_40k', lambda: sphere_density(40000, 100), SPH)
case('torus_scan_gap3', lambda: torus_scanlines(400000, 0.05, 0.002), TOR, note='lines y=k*0.05, ~0.003 apart along lines')
case('torus_scan_gap6', lambda: torus_scanlines(400000, 0.1, 0.002), TOR)
case('torus_scan_gap6_3k', lambda: torus_scanlines(400000, 0.1, 0.002), TOR, faces=3000)
for s, (fn, exp) in base.items():
    case(f'{s}_out1', (lambda fn=fn: add_outliers(fn(), 0.01)), exp)
    case(f'{s}_out5', (lambda fn=fn: add_outliers(fn(), 0.05)), exp)
    case(f'{s}_far', (lambda fn=fn: add_far(fn())), exp)
    case(f'{s}_dup2', (lambda fn=fn: np.repeat(fn(), 2, axis=0)), exp)
case('cube_random', lambda: box_surface(N, (1, 1, 1)), SPH)
case('cube_grid58', lambda: cube_grid(58), SPH)
case('cube_grid58_3k', lambda: cube_grid(58), SPH, faces=3000)
case('cube_grid30_uniform', lambda: cube_grid(30), SPH, faces=300)
case('double_torus', lambda: gen_cloud('double_torus', N), (-2, 0, 1))
case('double_torus_x1e3_at1e5', lambda: gen_cloud('double_torus', N) * 1e3 + 1e5, (-2, 0, 1))
case('thin_box_wall6', lambda: thin_box(40000, 6 * np.sqrt(48 / 40000)), (4, 0, 2), faces=2000, note='two nested closed boxes, wall 6 spacings')
case('thin_box_wall3', lambda: thin_box(40000, 3 * np.sqrt(48 / 40000)), (4, 0, 2), faces=2000)
case('moebius', lambda: moebius(N), (0, 1, 1), note='non-orientable: refused (its normals flip along a seam across the band), a mesh only with --uniform-size', refusal=True)
case('two_spheres_touch', lambda: two_spheres(N, 0.0), [(4, 0, 2), (2, 0, 1)], note='touching at one point: two spheres, or fused')
case('two_spheres_gap2sp', lambda: two_spheres(N, 2 * np.sqrt(8 * np.pi / N)), (4, 0, 2))
case('two_spheres_overlap', lambda: overlapping_spheres(N, 0.3), SPH)
case('sphere_hole_r0.3', lambda: sphere_hole(N, 0.3), (1, 1, 1))
case('sphere_hole_r0.1', lambda: sphere_hole(N, 0.1), (1, 1, 1), note='hole diameter ~ 0.2 ~ 4 spacings, 1.5 quad edges')
case('sphere_hole_r0.15_3k', lambda: sphere_hole(N, 0.15), (1, 1, 1), faces=3000)
case('moebius_3k', lambda: moebius(N), (0, 1, 1), faces=3000, refusal=True)
case('moebius_uniform', lambda: moebius(N), (0, 1, 1), args=['--uniform-size'], note='uniform_size: meshed cut open across the seam, with a warning', any_mesh=True)

case('sphere_x1e-6', lambda: sphere(N) * 1e-6, SPH)
case('torus_x1e6', lambda: torus(N) * 1e6, TOR)
case('torus_x1e-3_at1e5', lambda: torus(N) * 1e-3 + 1e5, TOR, note='float32 step 0.0078 vs spacing 2.7e-5: refusal is right')
case('sphere_at2e19x', lambda: sphere(N) + np.array([2.0 ** 19, 0, 0]), SPH, note='float32 step 0.0625 = 2.6 spacings')
case('sphere_at2e21x', lambda: sphere(N) + np.array([2.0 ** 21, 0, 0]), SPH, note='float32 step 0.25 = 10 spacings: refusal is right')
case('two_spheres_touch_3k', lambda: two_spheres(N, 0.0), [(4, 0, 2), (2, 0, 1)], faces=3000)
case('two_spheres_gap1sp', lambda: two_spheres(N, 1 * np.sqrt(8 * np.pi / N)), [(4, 0, 2), (2, 0, 1)])
case('tube_out1_seed1', lambda: add_outliers(tube(N, seed=1), 0.01, seed=11), TUB)
case('sphere_hole_r0.1_5k', lambda: sphere_hole(N, 0.1), (1, 1, 1), faces=5000)
case('torus_scan_gap6_uniform', lambda: torus_scanlines(400000, 0.1, 0.002), TOR, args=['--uniform-size'], note='uniform_size: the asked edge whatever the guard says')

def plane_grid(m):
    s = np.linspace(-1, 1, m); A, B = np.meshgrid(s, s)
    return np.c_[A.ravel(), B.ravel(), 0 * A.ravel()]
def flat_ellipsoid(n, c):
    P = sphere(n); P[:, 2] *= c
    return P
def pairs(P, d):
    return np.concatenate([P, P + np.array([d, 0, 0])])
case('plane_grid141', lambda: plane_grid(141), (1, 1, 1))
case('sphere_200', lambda: sphere(200), SPH, faces=100)
case('sphere_2000', lambda: sphere(2000), SPH)
case('ellipsoid_flat100', lambda: flat_ellipsoid(N, 0.01), SPH, note='1 x 1 x 0.01: the two sides 1 point spacing apart at the centre')
case('tube_thin_r0.05', lambda: tube(N, r=0.05, h=10.0, seed=3), TUB, note='35 point spacings around')
case('sphere_pairs_1e-5', lambda: pairs(sphere(N), 1e-5), SPH, note='every point twice, 1e-5 apart (2.9e-6 of the diagonal: over kNearDuplicate)')
case('sphere_pairs_1e-4', lambda: pairs(sphere(N), 1e-4), SPH, note='every point twice, 1e-4 apart (0.004 point spacings): merged as pairs, 943 faces as the plain sphere')
case('sphere_pairs_1e-3', lambda: pairs(sphere(N), 1e-3), SPH, note='every point twice, 1e-3 apart (0.04 point spacings)')

rows = []
if os.path.exists(OUT) and ONLY:
    rows = [r for r in json.load(open(OUT))['rows'] if r['shape'] not in ONLY]
for c in cases:
    if ONLY and c['name'] not in ONLY:
        continue
    P = c['fn']()
    ply = f"{WORK}/{c['name']}.ply"; write_ply(ply, P)
    obj = f"{WORK}/{c['name']}.obj"; dj = f"{WORK}/{c['name']}.json"
    for f in (obj, dj):
        if os.path.exists(f): os.remove(f)
    args = ['--faces', str(c['faces'])] + c['args']
    cmd = [BIN, 'mesh', ply, '-o', obj, '--diagnostics', dj, '-q'] + args
    t0 = time.time()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        rc, err = p.returncode, p.stderr.strip()[-400:]
    except subprocess.TimeoutExpired:
        rc, err = 'timeout', ''
    wall = time.time() - t0
    exp = c['exp'] if isinstance(c['exp'], list) else [c['exp']]
    got = None; faces = None; warn = []
    if rc == 0 and os.path.exists(dj):
        d = json.load(open(dj)); t = d['quad_metrics']['topology']
        got = (t['euler'], t['boundary_loops'], t['components']); faces = t['faces']; warn = d.get('warnings', [])
    if rc == 0:
        verdict = 'right' if got in [tuple(e) for e in exp] else 'WRONG'
        if c['refusal']:
            verdict = 'WRONG (a refusal expected)'
        elif verdict == 'WRONG' and c['any_mesh']:
            verdict = 'a mesh (any mesh is fine)'
        elif verdict == 'WRONG' and '--uniform-size' in c['args']:
            verdict = 'wrong as asked (uniform_size)'
    elif rc == 'timeout' or (isinstance(rc, int) and rc < 0):
        verdict = 'CRASH/HANG'
    else:
        verdict = 'refused (as expected)' if c['refusal'] else 'refused'
    row = dict(shape=c['name'], n=len(P), args=args, exit=rc, expected=[dict(chi=e[0], loops=e[1], components=e[2]) for e in exp],
               got=None if got is None else dict(chi=got[0], loops=got[1], components=got[2]), faces=faces,
               wall=round(wall, 2), verdict=verdict, stderr=err if rc != 0 else '', warnings=warn, note=c['note'],
               cmd=' '.join(cmd))
    rows.append(row)
    print(f"{c['name']:28s} n={len(P):7d} rc={rc} exp={exp} got={got} faces={faces} {wall:.1f}s {verdict} {err[-150:] if rc else ''}", flush=True)
json.dump(dict(binary=BIN, note='bench/sweep_unseen.py; one run each, wall on a loaded 2-core machine (two other engineers building and benchmarking)', rows=rows),
          open(OUT, 'w'), indent=1)
