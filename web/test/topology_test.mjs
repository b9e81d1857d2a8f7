// web/app/topology.js on meshes made here, written as quadcloud's Draco writer writes polygons
// (engine/src/io/draco.cpp): a fan from corner 0 per polygon, `added_edges` 1 on corner 1 of every
// fan triangle but the last, and one point per triangle corner (as Draco keeps points apart that
// differ in that attribute), so the welding is exercised too.
//   node --test web/test/topology_test.mjs
import assert from 'node:assert/strict';
import test from 'node:test';
import { analyse } from '../app/topology.js';

function fanSoup(vertices, polygons, rotate = 0) {
  const positions = [], added = [], index = [];
  for (const face of polygons) {
    for (let k = 0; k + 2 < face.length; k++) {
      const corners = [[face[0], 0], [face[k + 1], k + 3 < face.length ? 1 : 0], [face[k + 2], 0]];
      // Draco may start a triangle at any corner (orientation kept): rotate some.
      for (let r = 0; r < 3; r++) {
        const [v, flag] = corners[(r + rotate * k) % 3];
        index.push(positions.length / 3);
        positions.push(...vertices[v]);
        added.push(flag);
      }
    }
  }
  return analyse(Uint32Array.from(index), Float32Array.from(positions), Uint8Array.from(added));
}

function grid(n) {
  const vertices = [], polygons = [];
  for (let j = 0; j <= n; j++) for (let i = 0; i <= n; i++) vertices.push([i, j, 0]);
  for (let j = 0; j < n; j++) {
    for (let i = 0; i < n; i++) {
      const v = j * (n + 1) + i;
      polygons.push([v, v + 1, v + n + 2, v + n + 1]);
    }
  }
  return { vertices, polygons };
}

test('a quad grid: its quads, its edges, one boundary loop, no interior irregular vertex', () => {
  const { vertices, polygons } = grid(4);
  const r = fanSoup(vertices, polygons, 1);
  assert.equal(r.stats.vertices, 25);
  assert.equal(r.stats.faces, 16);
  assert.equal(r.stats.quads, 16);
  assert.equal(r.stats.edges, 40);  // 2 * 4 * 5
  assert.equal(r.quadEdges.length, 80);
  assert.equal(r.stats.boundaryLoops, 1);
  assert.equal(r.boundaryEdges.length / 2, 16);
  assert.equal(r.stats.irregular, 0);  // boundary vertices are not counted
  // A flat grid: every smooth-shading normal is the plane's (the fans are all oriented alike).
  for (let v = 0; v < r.stats.vertices; v++) assert.ok(Math.abs(r.normals[3 * v + 2] - 1) < 1e-6, `normal of ${v}`);
});

test('a cube: six quads, twelve edges, eight vertices of valence 3, closed', () => {
  const vertices = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]];
  const polygons = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]];
  const r = fanSoup(vertices, polygons, 2);
  assert.deepEqual([r.stats.faces, r.stats.quads, r.stats.edges, r.stats.boundaryLoops], [6, 6, 12, 0]);
  assert.equal(r.stats.valence3, 8);
  assert.equal(r.stats.valence5, 0);
  // No diagonal among the drawn edges: every drawn edge is axis-aligned (length 1).
  for (let e = 0; e < r.quadEdges.length; e += 2) {
    const a = r.quadEdges[e], b = r.quadEdges[e + 1];
    let d = 0;
    for (let c = 0; c < 3; c++) d += (r.vertices[3 * a + c] - r.vertices[3 * b + c]) ** 2;
    assert.equal(d, 1);
  }
});

test('polygons of more sides and a vertex of valence 5', () => {
  // Five quads around a centre vertex: valence 5 there.
  const vertices = [[0, 0, 0]];
  for (let k = 0; k < 10; k++) {
    const a = (Math.PI * k) / 5, r = k % 2 ? 1.6 : 1;
    vertices.push([r * Math.cos(a), r * Math.sin(a), 0]);
  }
  const polygons = [];
  for (let k = 0; k < 5; k++) polygons.push([0, 1 + 2 * k, 2 + 2 * k, 1 + ((2 * k + 2) % 10)]);
  polygons.push([2, 1, 11]);  // a triangle outside, on the edge 1-2: it stays a triangle
  const r = fanSoup(vertices.concat([[2, -1, 0]]), polygons);
  assert.equal(r.stats.faces, 6);
  assert.equal(r.stats.quads, 5);
  assert.deepEqual(r.stats.degrees, { 3: 1, 4: 5 });
  assert.equal(r.stats.valence5, 1);  // the centre
  assert.equal(r.stats.valence3, 0);
  assert.equal(r.stats.boundaryLoops, 1);
  // One hexagon: a single face of degree 6.
  const hex = fanSoup([[0, 0, 0], [1, 0, 0], [2, 1, 0], [1, 2, 0], [0, 2, 0], [-1, 1, 0]], [[0, 1, 2, 3, 4, 5]]);
  assert.deepEqual(hex.stats.degrees, { 6: 1 });
  assert.equal(hex.stats.edges, 6);
});

test('two quads around a vertex of valence 2 share their diagonal and stay two quads', () => {
  // Quads (0,1,2,3) and (2,1,0,4): the edge 0-2 is the diagonal of both, four triangles use it.
  const vertices = [[0, 0, 0], [1, 1, 0.2], [2, 0, 0], [1, -1, 0], [1, 2, 0]];
  const r = fanSoup(vertices, [[0, 1, 2, 3], [2, 1, 0, 4]]);
  assert.equal(r.stats.faces, 2);
  assert.equal(r.stats.quads, 2);
});

test('triangles only (no added_edges attribute): every triangle a face', () => {
  const r = analyse(Uint32Array.from([0, 1, 2, 2, 1, 3]), Float32Array.from([0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0]), null);
  assert.deepEqual([r.stats.faces, r.stats.quads, r.stats.edges, r.stats.boundaryLoops], [2, 0, 5, 1]);
});
