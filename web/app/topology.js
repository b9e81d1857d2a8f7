// Off the main thread: the quad mesh behind the triangles DRACOLoader decoded.
//
// quadcloud writes a polygon as a fan of triangles (engine/src/io/draco.cpp): the per-corner
// attribute `added_edges` is 1 on a corner whose opposite edge is a fan diagonal, not an edge of
// the polygon. Draco keeps one point per distinct (position, added_edges) pair, so points are
// welded back by position first. Out: the welded mesh, its polygon edges (the wireframe), its
// boundary edges, the interior vertices of valence 3 and of valence 5 or more (as
// ../shared/tools/render.py marks them: boundary vertices skipped), and the face counts.

function nextPow2(n) {
  let p = 1;
  while (p < n) p *= 2;
  return p;
}

// murmur3's finalizer over three words: every input bit reaches the low bits the tables use
// (float bits of round coordinates end in long runs of zeros).
function fmix(h) {
  h ^= h >>> 16;
  h = Math.imul(h, 0x85ebca6b);
  h ^= h >>> 13;
  h = Math.imul(h, 0xc2b2ae35);
  return (h ^ (h >>> 16)) >>> 0;
}

function hash3(a, b, c) {
  return fmix(a ^ fmix(b ^ fmix(c + 0x9e3779b9)));
}

// Point -> welded vertex, by the bits of the position.
function weld(positions) {
  const points = positions.length / 3;
  const bits = new Uint32Array(positions.buffer, positions.byteOffset, positions.length);
  const size = nextPow2(Math.max(2, points * 2));
  const mask = size - 1;
  const table = new Int32Array(size).fill(-1);
  const remap = new Uint32Array(points);
  const welded = [];
  let count = 0;
  const out = new Float32Array(positions.length);
  for (let p = 0; p < points; p++) {
    const a = bits[3 * p], b = bits[3 * p + 1], c = bits[3 * p + 2];
    let slot = hash3(a, b, c) & mask;
    for (;;) {
      const v = table[slot];
      if (v < 0) {
        table[slot] = count;
        out[3 * count] = positions[3 * p];
        out[3 * count + 1] = positions[3 * p + 1];
        out[3 * count + 2] = positions[3 * p + 2];
        welded.push(p);
        remap[p] = count++;
        break;
      }
      const q = welded[v];
      if (bits[3 * q] === a && bits[3 * q + 1] === b && bits[3 * q + 2] === c) {
        remap[p] = v;
        break;
      }
      slot = (slot + 1) & mask;
    }
  }
  return { remap, vertices: out.slice(0, 3 * count), count };
}

function find(parent, x) {
  while (parent[x] !== x) {
    parent[x] = parent[parent[x]];
    x = parent[x];
  }
  return x;
}

export function analyse(index, positions, added) {
  const { remap, vertices, count: vertexCount } = weld(positions);
  const triangles = index.length / 3;
  const tri = new Uint32Array(index.length);
  for (let i = 0; i < index.length; i++) tri[i] = remap[index[i]];

  // Undirected edges (a < b): how many triangle corners face them, the first two triangles and the
  // direction each runs it in, and whether a corner flags it as a fan diagonal.
  const size = nextPow2(Math.max(2, triangles * 3 + 1));
  const mask = size - 1;
  const ea = new Uint32Array(size);
  const eb = new Uint32Array(size);
  const uses = new Uint32Array(size);  // 0: empty slot
  const flagged = new Uint8Array(size);
  const t0 = new Int32Array(size), t1 = new Int32Array(size);
  const from0 = new Uint32Array(size), from1 = new Uint32Array(size);
  const cornerSlot = new Int32Array(3 * triangles).fill(-1);
  let edges = 0;
  for (let t = 0; t < triangles; t++) {
    for (let k = 0; k < 3; k++) {
      const from = tri[3 * t + (k + 1) % 3], to = tri[3 * t + (k + 2) % 3];
      if (from === to) continue;
      const a = Math.min(from, to), b = Math.max(from, to);
      let slot = hash3(a, b, 0x51ed) & mask;
      while (uses[slot] && (ea[slot] !== a || eb[slot] !== b)) slot = (slot + 1) & mask;
      if (!uses[slot]) {
        ea[slot] = a;
        eb[slot] = b;
        t0[slot] = t;
        from0[slot] = from;
        edges++;
      } else if (uses[slot] === 1) {
        t1[slot] = t;
        from1[slot] = from;
      }
      uses[slot]++;
      cornerSlot[3 * t + k] = slot;
      if (added && added[index[3 * t + k]] !== 0) flagged[slot] = 1;
    }
  }
  // Diagonals, per corner: a flagged edge joins the triangle of the flag to the one across it.
  // Shared by exactly two triangles in opposite directions, that is the other one (as
  // engine/src/io/draco.cpp reads it); when more share it (two polygons around a vertex of valence
  // 2 have the same diagonal), the one running it the other way that does not end at the same vertex.
  const cornerJoined = new Uint8Array(3 * triangles);
  const parent = new Int32Array(triangles);
  for (let t = 0; t < triangles; t++) parent[t] = t;
  const join = (ta, ca, tb, cb) => {
    cornerJoined[ca] = 1;
    cornerJoined[cb] = 1;
    const ra = find(parent, ta), rb = find(parent, tb);
    if (ra !== rb) parent[ra] = rb;
  };
  const crowded = new Map();  // slot -> corners facing it, for flagged edges of more than two triangles
  for (let c = 0; c < 3 * triangles; c++) {
    const slot = cornerSlot[c];
    if (slot < 0 || !flagged[slot]) continue;
    if (uses[slot] === 2) {
      if (from0[slot] !== from1[slot] && t0[slot] * 3 <= c && c < t0[slot] * 3 + 3) {
        const t = t1[slot];
        for (let k = 0; k < 3; k++) if (cornerSlot[3 * t + k] === slot) join(t0[slot], c, t, 3 * t + k);
      }
    } else if (uses[slot] > 2) {
      if (!crowded.has(slot)) crowded.set(slot, []);
      crowded.get(slot).push(c);
    }
  }
  for (const corners of crowded.values()) {
    for (const c of corners) {
      if (cornerJoined[c] || !(added[index[c]] !== 0)) continue;
      const t = (c / 3) | 0, k = c % 3;
      const from = tri[3 * t + (k + 1) % 3], apex = tri[c];
      for (const d of corners) {
        const u = (d / 3) | 0, j = d % 3;
        if (u === t || cornerJoined[d] || tri[3 * u + (j + 1) % 3] === from || tri[d] === apex) continue;
        join(t, c, u, d);
        break;
      }
    }
  }
  // Groups of joined triangles; one whose boundary is not one simple loop stays triangles.
  const root = new Int32Array(triangles);
  const groupSize = new Uint32Array(triangles);
  for (let t = 0; t < triangles; t++) {
    root[t] = find(parent, t);
    groupSize[root[t]]++;
  }
  const start = new Uint32Array(triangles + 1);
  for (let t = 0; t < triangles; t++) start[t + 1] = start[t] + groupSize[t];
  const fill = start.slice(0, triangles);
  const members = new Uint32Array(triangles);
  for (let t = 0; t < triangles; t++) members[fill[root[t]]++] = t;
  const simple = new Uint8Array(triangles);
  let faces = 0, quads = 0;
  const degrees = {};
  const next = new Map();
  for (let g = 0; g < triangles; g++) {
    const n = groupSize[g];
    if (!n) continue;
    if (n === 1) {
      simple[g] = 1;
      faces++;
      degrees[3] = (degrees[3] || 0) + 1;
      continue;
    }
    next.clear();
    let ok = true, boundaryCount = 0, first = -1;
    for (let i = start[g]; i < start[g + 1] && ok; i++) {
      const t = members[i];
      for (let k = 0; k < 3; k++) {
        if (cornerJoined[3 * t + k]) continue;
        const from = tri[3 * t + (k + 1) % 3], to = tri[3 * t + (k + 2) % 3];
        if (next.has(from)) { ok = false; break; }
        next.set(from, to);
        if (first < 0) first = from;
        boundaryCount++;
      }
    }
    ok = ok && boundaryCount === n + 2;
    if (ok) {
      let at = first, steps = 0;
      do {
        at = next.get(at);
        steps++;
      } while (at !== undefined && at !== first && steps <= boundaryCount);
      ok = at === first && steps === boundaryCount;
    }
    if (ok) {
      simple[g] = 1;
      faces++;
      if (n === 2) quads++;
      degrees[n + 2] = (degrees[n + 2] || 0) + 1;
    } else {
      faces += n;
      degrees[3] = (degrees[3] || 0) + n;
    }
  }

  // Polygon edges: every edge but those all of whose sides are diagonals inside a polygon.
  const inside = new Uint32Array(size);
  for (let c = 0; c < 3 * triangles; c++) {
    if (cornerJoined[c] && simple[root[(c / 3) | 0]]) inside[cornerSlot[c]]++;
  }
  let polygonEdges = 0;
  for (let s = 0; s < size; s++) if (uses[s] && inside[s] < uses[s]) polygonEdges++;
  const quadEdges = new Uint32Array(2 * polygonEdges);
  const boundary = [];
  const valence = new Uint32Array(vertexCount);
  const onBoundary = new Uint8Array(vertexCount);
  let q = 0;
  for (let s = 0; s < size; s++) {
    if (!uses[s] || inside[s] >= uses[s]) continue;
    const a = ea[s], b = eb[s];
    quadEdges[q++] = a;
    quadEdges[q++] = b;
    valence[a]++;
    valence[b]++;
    if (uses[s] === 1) {
      boundary.push(a, b);
      onBoundary[a] = 1;
      onBoundary[b] = 1;
    }
  }

  // Boundary loops: connected components of the boundary edges.
  const bparent = new Int32Array(vertexCount);
  for (let v = 0; v < vertexCount; v++) bparent[v] = v;
  for (let i = 0; i < boundary.length; i += 2) {
    const ra = find(bparent, boundary[i]), rb = find(bparent, boundary[i + 1]);
    if (ra !== rb) bparent[ra] = rb;
  }
  let loops = 0;
  for (let v = 0; v < vertexCount; v++) if (onBoundary[v] && find(bparent, v) === v) loops++;

  const low = [], high = [];
  for (let v = 0; v < vertexCount; v++) {
    if (onBoundary[v] || valence[v] === 0) continue;
    if (valence[v] <= 3) low.push(v);
    else if (valence[v] >= 5) high.push(v);
  }
  // Smooth-shading normals (area-weighted face normals), here rather than on the page's thread.
  const normals = new Float32Array(3 * vertexCount);
  for (let t = 0; t < triangles; t++) {
    const a = 3 * tri[3 * t], b = 3 * tri[3 * t + 1], c = 3 * tri[3 * t + 2];
    const ux = vertices[b] - vertices[a], uy = vertices[b + 1] - vertices[a + 1], uz = vertices[b + 2] - vertices[a + 2];
    const vx = vertices[c] - vertices[a], vy = vertices[c + 1] - vertices[a + 1], vz = vertices[c + 2] - vertices[a + 2];
    const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
    for (const v of [a, b, c]) {
      normals[v] += nx;
      normals[v + 1] += ny;
      normals[v + 2] += nz;
    }
  }
  for (let v = 0; v < normals.length; v += 3) {
    const l = Math.hypot(normals[v], normals[v + 1], normals[v + 2]) || 1;
    normals[v] /= l;
    normals[v + 1] /= l;
    normals[v + 2] /= l;
  }
  return {
    vertices,
    normals,
    index: tri,
    quadEdges,
    boundaryEdges: Uint32Array.from(boundary),
    valence3: Uint32Array.from(low),
    valence5: Uint32Array.from(high),
    stats: { vertices: vertexCount, triangles, faces, quads, degrees, edges: polygonEdges, boundaryLoops: loops,
             irregular: low.length + high.length, valence3: low.length, valence5: high.length },
  };
}

// As a worker: {index, positions, added} in, the analysis out (its arrays transferred).
if (typeof WorkerGlobalScope !== 'undefined' && self instanceof WorkerGlobalScope) {
  self.onmessage = (event) => {
    try {
      const { index, positions, added } = event.data;
      const r = analyse(index, positions, added);
      self.postMessage({ ok: true, result: r },
        [r.vertices.buffer, r.normals.buffer, r.index.buffer, r.quadEdges.buffer, r.boundaryEdges.buffer, r.valence3.buffer, r.valence5.buffer]);
    } catch (error) {
      self.postMessage({ ok: false, error: String(error && error.message || error) });
    }
  };
}
