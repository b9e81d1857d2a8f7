#!/usr/bin/env python3
"""Sweep of inputs the other sweeps do not cover (bench/README.md, "2026-12-24, sweep of unseen
inputs"): generated clouds (numpy; written as binary float32 PLY) at other scales and placements,
uneven densities, scan lines, outliers, duplicates, grids, sharp and thin-walled boxes, a Moebius
strip, touching spheres, small holes; since 2026-12-26 scanner-like clouds (merged depth scans, given
as several PLY files, one a scan, to one `quadcloud mesh`; noise on genus 2 and 3; density steps,
stripes, clumps; open, machined and thin shapes). Per case: `quadcloud mesh --faces N --diagnostics`, the exit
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

# 2026-12-25 (coordinator): parametric surfaces sampled uniformly by area, polyhedra with acute
# edges, depth scans. Wrong or refused on main f329592: the acute solids (refused as "too thin").
def param_n(f, u0, u1, v0, v1, n, seed=0):
    """n points of f(u, v) uniform by area, with unit normals (f_u x f_v)."""
    g = rng(seed); h = 1e-5
    def d(u, v):
        fu = (f(u + h, v) - f(u - h, v)) / (2 * h); fv = (f(u, v + h) - f(u, v - h)) / (2 * h)
        return np.cross(fu, fv)
    amax = 1.05 * np.linalg.norm(d(g.uniform(u0, u1, 20000), g.uniform(v0, v1, 20000)), axis=1).max()
    P, Nn, got = [], [], 0
    while got < n:
        u = g.uniform(u0, u1, 4 * n); v = g.uniform(v0, v1, 4 * n); c = d(u, v); a = np.linalg.norm(c, axis=1)
        k = g.uniform(0, amax, 4 * n) < a
        P.append(f(u[k], v[k])); Nn.append(c[k] / a[k, None]); got += k.sum()
    return np.concatenate(P)[:n], np.concatenate(Nn)[:n]
def param(f, u0, u1, v0, v1, n, seed=0):
    """n points on the surface f(u, v), uniform by area (rejection on |f_u x f_v|)."""
    return param_n(f, u0, u1, v0, v1, n, seed)[0]
def xyz(x, y, z): return np.stack([x, y, z], axis=1)
def torus_f(R, a): return lambda u, v: xyz((R + a * np.cos(v)) * np.cos(u), (R + a * np.cos(v)) * np.sin(u), a * np.sin(v))
def sphere_f(u, v): return xyz(np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v))
def trefoil(n, a=0.25, seed=0):
    def c(t): return np.stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t), -np.sin(3 * t)], axis=1)
    def f(u, v):
        T = c(u + 1e-4) - c(u - 1e-4); T /= np.linalg.norm(T, axis=1, keepdims=True)
        A = np.cross(T, np.array([0.0, 0, 1])); A /= np.linalg.norm(A, axis=1, keepdims=True)
        return c(u) + a * (np.cos(v)[:, None] * A + np.sin(v)[:, None] * np.cross(T, A))
    return param(f, 0, 2 * np.pi, 0, 2 * np.pi, n, seed)
def disc_holes(n, k=5, rh=0.12, seed=0):
    g = rng(seed); P = []
    while sum(len(p) for p in P) < n:
        q = g.uniform(-1, 1, (4 * n, 2)); q = q[(q ** 2).sum(1) < 1]
        for i in range(k):
            q = q[((q - 0.5 * np.array([np.cos(2 * np.pi * i / k), np.sin(2 * np.pi * i / k)])) ** 2).sum(1) > rh * rh]
        P.append(q)
    q = np.concatenate(P)[:n]
    return xyz(q[:, 0], q[:, 1], 0.1 * np.sin(2 * q[:, 0]))
def linked_tori(n):
    a = param(torus_f(1, 0.25), 0, 2 * np.pi, 0, 2 * np.pi, n // 2, 0)
    b = param(torus_f(1, 0.25), 0, 2 * np.pi, 0, 2 * np.pi, n - n // 2, 1)
    return np.concatenate([a, xyz(b[:, 0] + 1, b[:, 2], b[:, 1])])
def bumpy(n, amp, freq, seed=0):
    def f(u, v):
        d = sphere_f(u, v)
        return d * (1 + amp * np.sin(freq * d[:, 0]) * np.sin(freq * d[:, 1]) * np.sin(freq * d[:, 2]))[:, None]
    return param(f, 0, 2 * np.pi, 0, np.pi, n, seed)
def triangles(V, F, n, seed=0):
    """n points uniform on the triangles F of the vertices V."""
    V = np.asarray(V, float); F = np.asarray(F); g = rng(seed)
    A = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    k = g.choice(len(F), n, p=A / A.sum()); r = g.uniform(0, 1, (n, 2))
    m = r.sum(1) > 1; r[m] = 1 - r[m]
    return V[F[k, 0]] + r[:, :1] * (V[F[k, 1]] - V[F[k, 0]]) + r[:, 1:] * (V[F[k, 2]] - V[F[k, 0]])
def prism(n, deg, L=2.0):
    """A triangular prism whose apex edge has an interior angle of `deg` degrees."""
    t = np.radians(deg) / 2
    V = [(x, y, z) for z in (0, L) for (x, y) in ((0, 0), (np.cos(t), np.sin(t)), (np.cos(t), -np.sin(t)))]
    return triangles(V, [(0, 1, 2), (3, 4, 5), (0, 1, 4), (0, 4, 3), (0, 2, 5), (0, 5, 3), (1, 2, 5), (1, 5, 4)], n)
def cone(n, h, base=True, seed=0):
    """A cone of radius 1 and height h, with its base: a rim of atan(h) between side and base."""
    side = np.pi * np.sqrt(1 + h * h); ns = int(n * side / (side + (np.pi if base else 0)))
    a = param(lambda u, v: xyz(v * np.cos(u), v * np.sin(u), h * (1 - v)), 0, 2 * np.pi, 0, 1, ns, seed)
    if not base: return a
    return np.concatenate([a, param(lambda u, v: xyz(v * np.cos(u), v * np.sin(u), 0 * u), 0, 2 * np.pi, 0, 1, n - ns, seed + 1)])
def depth_scan(P, cell=0.02, sigma=0.002):
    """The points of P seen from +z: the highest per cell, with noise."""
    key = np.floor(P[:, :2] / cell).astype(int); order = np.argsort(-P[:, 2])
    _, first = np.unique(key[order], axis=0, return_index=True)
    D = P[order][first]
    return D + rng(3).normal(scale=sigma, size=D.shape)
TAU = 2 * np.pi
case('trefoil', lambda: trefoil(N), TOR)
case('trefoil_3k', lambda: trefoil(N), TOR, faces=3000)
case('trefoil_noisy', lambda: trefoil(40000) + rng(5).normal(scale=0.01, size=(40000, 3)), TOR, faces=2000)
case('helicoid', lambda: param(lambda u, v: xyz(v * np.cos(u), v * np.sin(u), 0.3 * u), 0, 2 * TAU, 0.2, 1.0, N), (1, 1, 1))
case('annulus_narrow', lambda: param(lambda u, v: xyz(v * np.cos(u), v * np.sin(u), 0 * u), 0, TAU, 0.9, 1.0, N), (0, 2, 1))
case('disc_5holes', lambda: disc_holes(N), (-4, 6, 1))
case('disc_5holes_small', lambda: disc_holes(N, rh=0.06), (-4, 6, 1), faces=2000)
case('linked_tori', lambda: linked_tori(N), (0, 0, 2))
case('cigar10', lambda: param(sphere_f, 0, TAU, 0, np.pi, N) * np.array([10, 1, 1]), SPH)
case('bumpy_sphere', lambda: bumpy(N, 0.1, 5), SPH, faces=2000)
case('bumpy_sphere_hf', lambda: bumpy(40000, 0.05, 10), SPH, faces=4000)
case('thin_torus_100', lambda: param(torus_f(1, 0.08), 0, TAU, 0, TAU, N), TOR, faces=100)
case('torus_200k_50', lambda: param(torus_f(1, 0.4), 0, TAU, 0, TAU, 200000), TOR, faces=50)
case('torus_depth_scan', lambda: depth_scan(param(torus_f(1, 0.4), 0, TAU, 0, TAU, 200000)), (0, 2, 1), note='the torus seen from +z: an annulus')
case('tetrahedron', lambda: triangles([(1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)], [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)], N), SPH)
case('prism30', lambda: prism(N, 30), SPH, note='an apex edge of 30 degrees')
case('prism45', lambda: prism(N, 45), SPH)
case('prism45_3k', lambda: prism(N, 45), SPH, faces=3000)
case('prism90_3k', lambda: prism(N, 90), SPH, faces=3000)
case('cone_h1', lambda: cone(N, 1.0), SPH, note='45 degree rim, apex')
case('cone_h1_40k', lambda: cone(40000, 1.0), SPH)
case('cone_h0.5', lambda: cone(N, 0.5), SPH, note='26.6 degree rim')
case('cone_open', lambda: cone(N, 1.0, base=False), (1, 1, 1))

# 2026-12-26 (branch sweep4): clouds as scanners and users make them. Merged partial depth scans
# (a list of clouds: one PLY a scan, all given to `quadcloud mesh`, which merges them) with
# registration error and per-view noise, occlusion shadows; Gaussian and one-axis noise on genus 2
# and 3; a 10x density step, striped and clustered sampling; open shapes; machined parts with sharp
# rims; thin plates, a spike, a thin handle, thin tori; 2k-200k points. Spacing s = sqrt(area / n).
def unit(v): v = np.asarray(v, float); return v / np.linalg.norm(v)
def torus_sdf(p, c, R, a, axis=2):
    q = p - c; ax = [0, 1, 2]; ax.remove(axis)
    return np.hypot(np.hypot(q[:, ax[0]], q[:, ax[1]]) - R, q[:, axis]) - a
def torus_chain(n, k, d=2.3, R=1.0, a=0.3, seed=0):
    """k tori (R, a) in a row d apart, fused where they overlap: genus k (their union's surface)."""
    cs = [np.array([(i - (k - 1) / 2) * d, 0, 0]) for i in range(k)]
    P, Nn = [], []
    for i, c in enumerate(cs):
        p, nn = param_n(torus_f(R, a), 0, TAU, 0, TAU, int(1.4 * n / k) + 100, seed + i); p = p + c
        keep = np.ones(len(p), bool)
        for j, c2 in enumerate(cs):
            if j != i: keep &= torus_sdf(p, c2, R, a) > 0
        P.append(p[keep]); Nn.append(nn[keep])
    P = np.concatenate(P); Nn = np.concatenate(Nn); idx = rng(seed + 50).permutation(len(P))[:n]
    return P[idx], Nn[idx]
def rot(axis, ang):
    axis = unit(axis); K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
def scans(P, Nn, dirs, cell, reg=0.0, noise=0.0, max_deg=75.0, radius=1.0, seed=0):
    """Depth scans of the dense cloud P (normals Nn) from the directions dirs (towards the scanner):
    per cell of a cell x cell grid across the view the nearest point (a z-buffer: occlusion), kept
    where the incidence is under max_deg; each scan then moved by a rigid registration error (a shift
    of reg cells in a random direction and a rotation of reg cells at `radius`) and given noise of
    `noise` cells along its view direction. Returns the list of scans."""
    g = rng(seed); out = []; ctr = P.mean(0)
    for d in dirs:
        d = unit(d); e1 = unit(np.cross(d, [0.3, 0.5, 0.8] if abs(d[2]) > 0.9 else [0, 0, 1])); e2 = np.cross(d, e1)
        key = np.floor(np.c_[P @ e1, P @ e2] / cell).astype(np.int64); order = np.argsort(-(P @ d))
        _, first = np.unique(key[order], axis=0, return_index=True)
        sel = order[first]; sel = sel[Nn[sel] @ d > np.cos(np.radians(max_deg))]
        S = P[sel] + g.normal(scale=noise * cell, size=(len(sel), 1)) * d
        if reg > 0:
            Rm = rot(g.normal(size=3), reg * cell / radius); S = (S - ctr) @ Rm.T + ctr + reg * cell * unit(g.normal(size=3))
        out.append(S)
    return out
TETRA = [(1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)]
def sphere_n(n, seed=0):
    P = sphere(n, seed=seed); return P, P.copy()
def torus_n(n, R=1.0, a=0.4, seed=0):
    return param_n(torus_f(R, a), 0, TAU, 0, TAU, n, seed)
def faces_n(parts, n, seed=0):
    """parts: (area, sampler(m, g) -> (P, N)); n points split by area."""
    g = rng(seed); A = np.array([p[0] for p in parts]); m = g.multinomial(n, A / A.sum())
    got = [p[1](k, g) for p, k in zip(parts, m) if k > 0]
    return np.concatenate([a for a, _ in got]), np.concatenate([b for _, b in got])
def rect(o, a, b):
    o, a, b = (np.asarray(x, float) for x in (o, a, b)); nn = unit(np.cross(a, b))
    return (np.linalg.norm(a) * np.linalg.norm(b), lambda m, g: (o + g.uniform(0, 1, (m, 1)) * a + g.uniform(0, 1, (m, 1)) * b, np.tile(nn, (m, 1))))
def box_parts(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float); s = hi - lo; ex, ey, ez = np.diag(s)
    return [rect(lo, ey, ex), rect(lo + ez, ex, ey), rect(lo, ex, ez), rect(lo + ey, ez, ex), rect(lo, ez, ey), rect(lo + ex, ey, ez)]
def box_pocket(n, r=0.3, depth=1.0, seed=0):
    """cube [-1,1]^3 with a blind round pocket (radius r, depth) in its top face: outward normals."""
    def top(m, g):
        q = g.uniform(-1, 1, (3 * m + 100, 2)); q = q[(q ** 2).sum(1) > r * r][:m]
        return np.c_[q, np.ones(len(q))], np.tile([0, 0, 1.0], (len(q), 1))
    def wall(m, g):
        t = g.uniform(0, TAU, m); z = g.uniform(1 - depth, 1, m)
        return np.c_[r * np.cos(t), r * np.sin(t), z], -np.c_[np.cos(t), np.sin(t), 0 * t]
    def bottom(m, g):
        t = g.uniform(0, TAU, m); rr = r * np.sqrt(g.uniform(0, 1, m))
        return np.c_[rr * np.cos(t), rr * np.sin(t), np.full(m, 1 - depth)], np.tile([0, 0, 1.0], (m, 1))
    parts = [p for i, p in enumerate(box_parts((-1, -1, -1), (1, 1, 1))) if i != 1]
    return faces_n(parts + [(4 - np.pi * r * r, top), (TAU * r * depth, wall), (np.pi * r * r, bottom)], n, seed)
def cube_hole(n, r=0.4, seed=0):
    """cube [-1,1]^3 with a round through-hole of radius r along z: genus 1, 90 degree rims."""
    def cap(zs):
        def f(m, g):
            q = g.uniform(-1, 1, (3 * m + 100, 2)); q = q[(q ** 2).sum(1) > r * r][:m]
            return np.c_[q, np.full(len(q), zs)], np.tile([0, 0, np.sign(zs)], (len(q), 1))
        return (4 - np.pi * r * r, f)
    def wall(m, g):
        t = g.uniform(0, TAU, m); return np.c_[r * np.cos(t), r * np.sin(t), g.uniform(-1, 1, m)], -np.c_[np.cos(t), np.sin(t), 0 * t]
    sides = [p for i, p in enumerate(box_parts((-1, -1, -1), (1, 1, 1))) if i >= 2]
    return faces_n(sides + [cap(-1.0), cap(1.0), (TAU * r * 2, wall)], n, seed)[0]
def l_bracket(n, t=0.4, L=2.0, w=1.0, seed=0):
    """An L-profile (legs L long, t thick) extruded w: a closed solid with 90 degree and 270 degree edges."""
    V2 = np.array([(0, 0), (L, 0), (L, t), (t, t), (t, L), (0, L)], float)
    tri2 = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5)]
    V = np.concatenate([np.c_[V2, np.zeros(6)], np.c_[V2, np.full(6, w)]]); F = []
    for a, b, c in tri2: F += [(a, c, b), (a + 6, b + 6, c + 6)]
    for i in range(6):
        j = (i + 1) % 6; F += [(i, j, j + 6), (i, j + 6, i + 6)]
    return triangles(V, F, n, seed)
def capped_cylinder(n, r=0.5, h=2.0, seed=0):
    A = np.array([TAU * r * h, np.pi * r * r, np.pi * r * r]); m = rng(seed).multinomial(n, A / A.sum()); g = rng(seed + 1)
    t = g.uniform(0, TAU, m[0]); side = np.c_[r * np.cos(t), r * np.sin(t), g.uniform(-h / 2, h / 2, m[0])]
    caps = []
    for k, zs in ((m[1], -h / 2), (m[2], h / 2)):
        t = g.uniform(0, TAU, k); rr = r * np.sqrt(g.uniform(0, 1, k)); caps.append(np.c_[rr * np.cos(t), rr * np.sin(t), np.full(k, zs)])
    return np.concatenate([side] + caps)
def rounded_box(n, half=(1.0, 0.7, 0.5), rf=0.2, seed=0):
    """A box of half-extents `half` whose 12 edges are filleted with radius rf (tangent-continuous)."""
    h = np.asarray(half, float) - rf; g = rng(seed); parts = []
    for ax in range(3):
        o = [i for i in range(3) if i != ax]
        parts.append((8 * h[o[0]] * h[o[1]], ('face', ax)))
        parts.append((4 * 2 * h[ax] * np.pi / 2 * rf, ('edge', ax)))
    parts.append((4 * np.pi * rf * rf, ('corner', 0)))
    A = np.array([p[0] for p in parts]); m = g.multinomial(n, A / A.sum()); out = []
    for (a, (kind, ax)), k in zip(parts, m):
        o = [i for i in range(3) if i != ax]
        if kind == 'face':
            P = np.zeros((k, 3)); P[:, o[0]] = g.uniform(-h[o[0]], h[o[0]], k); P[:, o[1]] = g.uniform(-h[o[1]], h[o[1]], k)
            P[:, ax] = np.where(g.uniform(0, 1, k) < 0.5, -1, 1) * (h[ax] + rf)
        elif kind == 'edge':
            t = g.uniform(0, np.pi / 2, k); s0 = np.where(g.uniform(0, 1, k) < 0.5, -1, 1); s1 = np.where(g.uniform(0, 1, k) < 0.5, -1, 1)
            P = np.zeros((k, 3)); P[:, ax] = g.uniform(-h[ax], h[ax], k)
            P[:, o[0]] = s0 * (h[o[0]] + rf * np.cos(t)); P[:, o[1]] = s1 * (h[o[1]] + rf * np.sin(t))
        else:
            d = sphere(k, seed=seed + 7); P = np.sign(d) * h + rf * d
        out.append(P)
    return np.concatenate(out)
def plate(n, t, seed=0):
    """a closed 2 x 2 x t plate (a box): the two big faces t apart."""
    return box_surface(n, (1.0, 1.0, t / 2), seed)
def sphere_spike(n, rb=0.06, L=1.0, seed=0):
    """unit sphere with a cone spike (base radius rb, tip at 1 + L on +x): their union's surface."""
    x0 = np.sqrt(1 - rb * rb); hL = 1 + L - x0; As = 4 * np.pi; Ac = np.pi * rb * np.hypot(rb, hL)
    ns = int(n * As / (As + Ac)); P = sphere(int(ns * 1.01) + 10, seed=seed)
    P = P[~((P[:, 0] > x0) & (np.hypot(P[:, 1], P[:, 2]) < rb * (1 + L - P[:, 0]) / hL))][:ns]
    C = param(lambda u, v: xyz(x0 + v * hL, (1 - v) * rb * np.cos(u), (1 - v) * rb * np.sin(u)), 0, TAU, 0, 1, n - ns, seed + 1)
    return np.concatenate([P, C[np.linalg.norm(C, axis=1) > 1]])
def sphere_handle(n, a=0.06, seed=0):
    """unit sphere with a handle: a torus (R 0.6, tube a) centred at (1.1, 0, 0) in the xz plane; the
    union's surface, genus 1."""
    c = np.array([1.1, 0, 0]); R = 0.6
    At = 4 * np.pi ** 2 * R * a; nt = int(n * At / (At + 4 * np.pi)) ; ns = n - nt
    S = sphere(int(ns * 1.1), seed=seed); S = S[torus_sdf(S, c, R, a, axis=1) > 0][:ns]
    T, _ = param_n(torus_f(R, a), 0, TAU, 0, TAU, int(nt * 1.3), seed + 1); T = xyz(T[:, 0], T[:, 2], T[:, 1]) + c
    T = T[np.linalg.norm(T, axis=1) > 1][:nt]
    return np.concatenate([S, T])
def heightfield(n, f, half=1.0, seed=0):
    return param(lambda u, v: xyz(u, v, f(u, v)), -half, half, -half, half, n, seed)
def disc_param(f, n, seed=0):
    return param(lambda u, v: xyz(v * np.cos(u), v * np.sin(u), f(v * np.cos(u), v * np.sin(u))), 0, TAU, 0, 1, n, seed)
def terrain(x, y):
    return 0.15 * np.sin(3 * x) * np.cos(2 * y) + 0.25 * np.exp(-((x - 0.3) ** 2 + (y + 0.2) ** 2) / 0.05) + 0.1 * np.exp(-((x + 0.5) ** 2 + (y - 0.4) ** 2) / 0.02)
def slot_sheet(n, width, L=0.8, seed=0):
    """a 2 x 2 square with an interior slot (a hole) L long and `width` wide: chi 0, 2 loops."""
    g = rng(seed); q = g.uniform(-1, 1, (2 * n, 2)); q = q[~((np.abs(q[:, 0]) < L / 2) & (np.abs(q[:, 1]) < width / 2))][:n]
    return np.c_[q, 0.1 * np.sin(1.5 * q[:, 0]) * np.cos(q[:, 1])]
def c_band(n, gap, r0=0.6, r1=1.0, seed=0):
    """an annulus r0-r1 cut across by a gap `gap` wide (at y = 0, x > 0): a disc, chi 1, 1 loop."""
    g = rng(seed); q = g.uniform(-1, 1, (3 * n, 2)); rr = np.hypot(q[:, 0], q[:, 1])
    q = q[(rr > r0) & (rr < r1) & ~((q[:, 0] > 0) & (np.abs(q[:, 1]) < gap / 2))][:n]
    return np.c_[q, 0 * q[:, 0]]
def density_step(P, axis_val, ratio, seed=0):
    """keep every point with axis_val < 0 and 1/ratio of the others: a sharp density step."""
    return P[(axis_val < 0) | (rng(seed + 9).uniform(0, 1, len(P)) < 1.0 / ratio)]
def stripes(P, coord, gap, width):
    d = np.abs(coord - np.round(coord / gap) * gap); return P[d < width / 2]
def clusters(P, n_centres, radius, seed=0):
    """keep the points within `radius` of n_centres random points of P: clumps with gaps."""
    g = rng(seed); C = P[g.choice(len(P), n_centres, replace=False)]; keep = np.zeros(len(P), bool)
    for i in range(0, len(C), 256):
        keep |= (((P[:, None, :] - C[None, i:i + 256]) ** 2).sum(-1) < radius * radius).any(1)
    return P[keep]
def noisy(P, sigma, seed=0, axis=None):
    g = rng(seed)
    if axis is None: return P + g.normal(scale=sigma, size=P.shape)
    return P + g.normal(scale=sigma, size=(len(P), 1)) * unit(axis)
SPC_T3 = np.sqrt(3 * 4 * np.pi ** 2 * 0.3 / 20000)     # genus-3 chain at 20k: 0.042 (overlaps removed: a bit less)
SPC_DT = np.sqrt(4 * np.pi ** 2 * 0.4 * 2 / 20000)     # gen_cloud double torus: a rough figure (its two tori merged)
SPC_SPH = np.sqrt(4 * np.pi / 20000)
G2, G3 = (-2, 0, 1), (-4, 0, 1)
# merged partial scans (several PLY files); the dense cloud scanned is 300k points, cell = the scan spacing
SCELL = 0.025
case('scan4_sphere_reg0.3', lambda: scans(*sphere_n(300000), TETRA, SCELL, reg=0.3, noise=0.1), SPH, note='4 depth scans (tetrahedron views, incidence < 75 deg), each moved 0.3 spacings; 4 PLY files')
case('scan4_sphere_reg1', lambda: scans(*sphere_n(300000), TETRA, SCELL, reg=1.0, noise=0.1), SPH)
case('scan4_sphere_reg2', lambda: scans(*sphere_n(300000), TETRA, SCELL, reg=2.0, noise=0.1), SPH, note='overlaps: layers up to ~4 spacings apart')
case('scan3_sphere_reg1', lambda: scans(*sphere_n(300000), TETRA[:3], SCELL, reg=1.0, noise=0.1), (1, 1, 1), note='the 4th view missing: a hole round it')
case('scan2_torus_reg1', lambda: scans(*torus_n(300000), [(0, 0, 1), (0, 0, -1)], SCELL, reg=1.0, noise=0.1), (0, 4, 2), note='from +z and -z: two annuli (the equators unseen)')
case('scan6_pocket', lambda: scans(*box_pocket(400000), [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], SCELL, reg=0.5, noise=0.1, radius=1.4), (2, 2, 2), note='cube with a blind pocket, 6 axis views: its walls unseen, its bottom a separate disc')
case('scan2_terrain_reg0.5', lambda: scans(*param_n(lambda u, v: xyz(u, v, terrain(u, v)), -1, 1, -1, 1, 300000), [(0.3, 0, 1), (-0.3, 0.1, 1)], 0.02, reg=0.5, noise=0.1, radius=1.4), (1, 1, 1), note='two depth scans of the terrain from 17 degrees either side, moved 0.5 spacings')
case('scan2_terrain_reg1', lambda: scans(*param_n(lambda u, v: xyz(u, v, terrain(u, v)), -1, 1, -1, 1, 300000), [(0.3, 0, 1), (-0.3, 0.1, 1)], 0.02, reg=1.0, noise=0.1, radius=1.4), (1, 1, 1))
case('scan8_torus_reg0', lambda: scans(*torus_n(400000), [(0, 0, 1), (0, 0, -1)] + [(np.cos(t), np.sin(t), 0.8) for t in (0.4, 2.0, 3.6, 5.2)] + [(np.cos(t), np.sin(t), -0.8) for t in (1.2, 2.8, 4.4, 6.0)], SCELL, reg=0.0, noise=0.1, radius=1.4), TOR, note='10 views registered exactly')
case('scan8_torus_reg0.3', lambda: scans(*torus_n(400000), [(0, 0, 1), (0, 0, -1)] + [(np.cos(t), np.sin(t), 0.8) for t in (0.4, 2.0, 3.6, 5.2)] + [(np.cos(t), np.sin(t), -0.8) for t in (1.2, 2.8, 4.4, 6.0)], SCELL, reg=0.3, noise=0.1, radius=1.4), TOR)
case('scan8_torus_reg1', lambda: scans(*torus_n(400000), [(0, 0, 1), (0, 0, -1)] + [(np.cos(t), np.sin(t), s) for t in (0.4, 2.0, 3.6, 5.2) for s in (0.8,)] + [(np.cos(t), np.sin(t), -0.8) for t in (1.2, 2.8, 4.4, 6.0)], SCELL, reg=1.0, noise=0.1, radius=1.4), TOR, note='10 views (+-z and 8 at 39 degrees elevation): all of it seen')
case('scan14_g3_reg1', lambda: scans(*torus_chain(400000, 3), [(0, 0, 1), (0, 0, -1)] + [(np.cos(t), np.sin(t), s) for t in (0.4, 1.45, 2.5, 3.55, 4.6, 5.65) for s in (0.8, -0.8)], 0.04, reg=1.0, noise=0.1, radius=3.0), G3, faces=2000, note='14 views (+-z, 12 at +-39 degrees, cell 0.04): all of it seen')
# noise on genus 2 and 3
case('g3', lambda: torus_chain(20000, 3)[0], G3, faces=1000)
case('g3_noise0.25', lambda: noisy(torus_chain(20000, 3)[0], 0.25 * SPC_T3), G3)
case('g3_noise0.5', lambda: noisy(torus_chain(20000, 3)[0], 0.5 * SPC_T3), G3)
case('g3_noise1', lambda: noisy(torus_chain(20000, 3)[0], 1.0 * SPC_T3), G3)
case('g3_noise1_z', lambda: noisy(torus_chain(20000, 3)[0], 1.0 * SPC_T3, axis=(0, 0, 1)), G3, note='noise along z only')
case('g3_noise0.5_2k', lambda: noisy(torus_chain(2000, 3)[0], 0.5 * SPC_T3 * 10 ** 0.5), G3, faces=200)
case('g3_5k', lambda: torus_chain(5000, 3)[0], G3, faces=250)
case('g3_200k', lambda: torus_chain(200000, 3)[0], G3, faces=10000)
case('g3_500q', lambda: torus_chain(20000, 3)[0], G3, faces=500)
case('g3_2000q', lambda: torus_chain(20000, 3)[0], G3, faces=2000)
case('dt_noise0.5', lambda: noisy(gen_cloud('double_torus', N), 0.5 * SPC_DT), G2)
case('dt_noise1', lambda: noisy(gen_cloud('double_torus', N), 1.0 * SPC_DT), G2)
case('dt_noise1_z', lambda: noisy(gen_cloud('double_torus', N), 1.0 * SPC_DT, axis=(0, 0, 1)), G2)
# sampling
case('sphere_step10', lambda: density_step(sphere(40000), sphere(40000)[:, 0], 10), SPH, note='x > 0 sampled 10x sparser')
case('plane_step10', lambda: density_step(heightfield(40000, lambda x, y: 0.1 * np.sin(2 * x) * np.cos(y)), heightfield(40000, lambda x, y: 0.1 * np.sin(2 * x) * np.cos(y))[:, 0], 10), (1, 1, 1))
case('terrain_stripes', lambda: stripes(heightfield(400000, terrain), heightfield(400000, terrain)[:, 1], 0.02, 0.0015), (1, 1, 1), note='scan lines y = k 0.02, ~0.0025 apart along a line')
case('terrain_stripes_wide', lambda: stripes(heightfield(400000, terrain), heightfield(400000, terrain)[:, 1], 0.04, 0.0015), (1, 1, 1), note='lines 0.04 apart, 16x closer along')
case('sphere_clusters', lambda: clusters(sphere(60000), 5000, 0.045), SPH, note='clumps of radius 0.045 round 5000 random centres: no empty disc over 3.0 spacings in radius')
case('sphere_clusters_sparse', lambda: clusters(sphere(60000), 1500, 0.04), SPH, note='1500 clumps of radius 0.04: 45% covered, empty discs up to 6.1 spacings in radius (real holes of the data: any mesh)', any_mesh=True)
# open shapes
case('hemisphere', lambda: sphere(40000)[sphere(40000)[:, 2] > 0], (1, 1, 1))
case('monkey_saddle', lambda: disc_param(lambda x, y: 0.5 * (x ** 3 - 3 * x * y * y), N), (1, 1, 1))
case('terrain', lambda: heightfield(N, terrain), (1, 1, 1))
case('half_cylinder', lambda: param(lambda u, v: xyz(np.cos(u), np.sin(u), v), 0, np.pi, -1.5, 1.5, N), (1, 1, 1))
case('slot_sheet_4sp', lambda: slot_sheet(N, 4 * np.sqrt(4 / N)), (0, 2, 1), note='interior slot 4 spacings wide')
case('slot_sheet_2sp', lambda: slot_sheet(N, 2 * np.sqrt(4 / N)), [(0, 2, 1), (1, 1, 1)], note='interior slot 2 spacings wide: under the few spacings a cloud resolves, closed or open both right')
case('slot_sheet_8sp', lambda: slot_sheet(N, 8 * np.sqrt(4 / N)), (0, 2, 1))
case('slot_sheet_6sp', lambda: slot_sheet(N, 6 * np.sqrt(4 / N)), (0, 2, 1))
case('slot_sheet_8sp_80k', lambda: slot_sheet(80000, 8 * np.sqrt(4 / 80000)), (0, 2, 1), note='the 4-spacing slot of 20k (0.057 wide) at 80k points: 8 spacings, under one edge at 1000 quads')
case('slot_sheet_4sp_4k', lambda: slot_sheet(N, 4 * np.sqrt(4 / N)), (0, 2, 1), faces=4000)
case('c_band_gap6sp', lambda: c_band(N, 6 * np.sqrt(np.pi * 0.64 / N)), (1, 1, 1))
case('c_band_gap10sp', lambda: c_band(N, 10 * np.sqrt(np.pi * 0.64 / N)), (1, 1, 1))
case('c_band_gap4.5sp', lambda: c_band(N, 4.5 * np.sqrt(np.pi * 0.64 / N)), (1, 1, 1))
case('c_band_gap3sp', lambda: c_band(N, 3 * np.sqrt(np.pi * 0.64 / N)), (1, 1, 1), note='an annulus cut by a gap of 3 spacings: a disc')
case('c_band_gap1.5sp', lambda: c_band(N, 1.5 * np.sqrt(np.pi * 0.64 / N)), [(1, 1, 1), (0, 2, 1)], note='a gap of 1.5 spacings: cut or bridged both right')
# machined
case('cube_hole', lambda: cube_hole(N), TOR)
case('cube_hole_500q', lambda: cube_hole(N), TOR, faces=500)
case('cube_hole_2000q', lambda: cube_hole(N), TOR, faces=2000)
case('cube_hole_5k', lambda: cube_hole(5000), TOR, faces=250)
case('cube_hole_200k', lambda: cube_hole(200000), TOR, faces=10000)
case('l_bracket', lambda: l_bracket(N), SPH)
case('capped_cylinder', lambda: capped_cylinder(N), SPH)
case('rounded_box', lambda: rounded_box(N), SPH)
# thin parts
case('plate_4sp', lambda: plate(40000, 4 * np.sqrt((8 + 8 * 0.05) / 40000)), SPH, faces=2000, note='2 x 2 plate 4 spacings thick')
case('plate_6sp', lambda: plate(40000, 6 * np.sqrt((8 + 8 * 0.07) / 40000)), SPH, faces=2000)
case('sphere_spike', lambda: sphere_spike(N), SPH, note='cone spike, base radius 0.06 (2.4 spacings), 1 long')
case('sphere_handle', lambda: sphere_handle(N), TOR, note='handle tube radius 0.06 (~2.4 sphere spacings)')
case('sphere_handle_a0.1', lambda: sphere_handle(N, 0.1), TOR)
case('torus_a6sp', lambda: param(torus_f(1, 144 * np.pi ** 2 / 20000), 0, TAU, 0, TAU, N), TOR, note='minor radius 6 spacings (0.071)')
case('torus_a10sp', lambda: param(torus_f(1, 400 * np.pi ** 2 / 20000), 0, TAU, 0, TAU, N), TOR, note='minor radius 10 spacings (0.197)')
case('torus_a6sp_500q', lambda: param(torus_f(1, 144 * np.pi ** 2 / 20000), 0, TAU, 0, TAU, N), TOR, faces=500)

rows = []
if os.path.exists(OUT) and ONLY:
    rows = [r for r in json.load(open(OUT))['rows'] if r['shape'] not in ONLY]
for c in cases:
    if ONLY and c['name'] not in ONLY:
        continue
    P = c['fn']()
    if isinstance(P, list):  # several scans: one PLY each, merged by quadcloud
        plys = [f"{WORK}/{c['name']}_scan{i}.ply" for i in range(len(P))]
        for f, S in zip(plys, P): write_ply(f, S)
        P = np.concatenate(P)
    else:
        plys = [f"{WORK}/{c['name']}.ply"]; write_ply(plys[0], P)
    obj = f"{WORK}/{c['name']}.obj"; dj = f"{WORK}/{c['name']}.json"
    for f in (obj, dj):
        if os.path.exists(f): os.remove(f)
    args = ['--faces', str(c['faces'])] + c['args']
    cmd = [BIN, 'mesh', *plys, '-o', obj, '--diagnostics', dj, '-q'] + args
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
