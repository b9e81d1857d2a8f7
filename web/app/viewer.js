// The 3D view: a quad mesh decoded from the API's Draco result (three's DRACOLoader, in its worker),
// its polygon edges, irregular vertices and boundary loops (topology.js, in another worker), and the
// input cloud as points. Renders on demand (orbit, zoom, pan, a toggle), not in a loop.
import * as THREE from 'three';
import { DRACOLoader } from 'three/addons/loaders/DRACOLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const COLORS = {
  background: 0xf3f5f8,
  surface: 0xc9d3de,
  wire: 0x18222e,
  boundary: 0xff7a00,
  valence3: 0xd62728,
  valence5: 0x1f5fd6,
  cloud: 0x1b9e5a,
};

let dracoLoader = null;
function draco() {
  if (!dracoLoader) {
    dracoLoader = new DRACOLoader();
    // Decode the position and, when the mesh has polygons, quadcloud's `added_edges` (the one
    // GENERIC attribute of its meshes); the default set (normal, colour, uv) is not there.
    dracoLoader.defaultAttributeIDs = { position: 'POSITION', added_edges: 'GENERIC' };
    dracoLoader.defaultAttributeTypes = { position: 'Float32Array', added_edges: 'Uint8Array' };
    dracoLoader.setWorkerLimit(1);
  }
  return dracoLoader;
}

// A round point sprite, drawn here (no image to fetch).
let discTexture = null;
function disc() {
  if (!discTexture) {
    const c = document.createElement('canvas');
    c.width = c.height = 32;
    const ctx = c.getContext('2d');
    ctx.fillStyle = '#fff';
    ctx.beginPath();
    ctx.arc(16, 16, 14, 0, 2 * Math.PI);
    ctx.fill();
    discTexture = new THREE.CanvasTexture(c);
  }
  return discTexture;
}

export function decodeDraco(buffer) {
  return new Promise((resolve, reject) => {
    draco().decodeDracoFile(buffer, resolve, null, null, THREE.LinearSRGBColorSpace, reject).catch(reject);
  });
}

function analyseInWorker(geometry) {
  return new Promise((resolve, reject) => {
    const worker = new Worker('/app/topology.js', { type: 'module' });
    worker.onmessage = (event) => {
      worker.terminate();
      if (event.data.ok) resolve(event.data.result);
      else reject(new Error(event.data.error));
    };
    worker.onerror = (event) => {
      worker.terminate();
      reject(new Error(event.message || 'topology worker failed'));
    };
    const index = geometry.index.array;
    const positions = geometry.attributes.position.array;
    // DRACOLoader pads a one-byte attribute to a stride of four (an interleaved attribute): unpack it.
    const flags = geometry.attributes.added_edges;
    let added = null;
    if (flags) {
      added = new Uint8Array(flags.count);
      for (let i = 0; i < flags.count; i++) added[i] = flags.getX(i);
    }
    worker.postMessage({ index, positions, added });
  });
}

export class Viewer {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(COLORS.background);
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
    this.camera.position.set(0, 0, 3);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x556070, 1.6));
    this.light = new THREE.DirectionalLight(0xffffff, 1.8);
    this.light.position.set(0.5, 1, 1);
    this.camera.add(this.light);
    this.scene.add(this.camera);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.listenToKeyEvents(canvas);  // arrow keys pan when the canvas has focus
    this.controls.addEventListener('change', () => this.render());
    this.group = new THREE.Group();
    this.scene.add(this.group);
    this.layers = {};
    this.material = new THREE.MeshStandardMaterial({
      color: COLORS.surface, roughness: 0.75, metalness: 0.0, flatShading: true, side: THREE.DoubleSide,
      polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
    });
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(canvas);
    this.resize();
  }

  resize() {
    const w = Math.max(1, this.canvas.clientWidth), h = Math.max(1, this.canvas.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  clear() {
    this.group.traverse((obj) => {
      if (obj.geometry) obj.geometry.dispose();
      if (obj.material && obj.material !== this.material) obj.material.dispose();
    });
    this.group.clear();
    this.layers = {};
    this.render();
  }

  // Decode `buffer` (the Draco quad mesh), analyse it, show it. Returns the analysis' stats and timings.
  async showMesh(buffer) {
    const t0 = performance.now();
    const decoded = await decodeDraco(buffer);
    const t1 = performance.now();
    const a = await analyseInWorker(decoded);
    decoded.dispose();
    const t2 = performance.now();
    this.clear();
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(a.vertices, 3));
    geometry.setIndex(new THREE.BufferAttribute(a.index, 1));
    geometry.setAttribute('normal', new THREE.BufferAttribute(a.normals, 3));
    geometry.computeBoundingSphere();
    const surface = new THREE.Mesh(geometry, this.material);
    const positions = geometry.attributes.position;

    const lines = (edges, color) => {
      const g = new THREE.BufferGeometry();
      g.setAttribute('position', positions);
      g.setIndex(new THREE.BufferAttribute(edges, 1));
      return new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color }));
    };
    const dots = (ids, color, size) => {
      const g = new THREE.BufferGeometry();
      const p = new Float32Array(ids.length * 3);
      for (let i = 0; i < ids.length; i++) {
        p[3 * i] = a.vertices[3 * ids[i]];
        p[3 * i + 1] = a.vertices[3 * ids[i] + 1];
        p[3 * i + 2] = a.vertices[3 * ids[i] + 2];
      }
      g.setAttribute('position', new THREE.BufferAttribute(p, 3));
      return new THREE.Points(g, new THREE.PointsMaterial({ color, size, sizeAttenuation: false, map: disc(), alphaTest: 0.5 }));
    };
    this.layers.surface = surface;
    this.layers.wireframe = lines(a.quadEdges, COLORS.wire);
    this.layers.boundary = lines(a.boundaryEdges, COLORS.boundary);
    this.layers.boundary.renderOrder = 2;
    this.layers.irregular = new THREE.Group();
    this.layers.irregular.add(dots(a.valence3, COLORS.valence3, 9), dots(a.valence5, COLORS.valence5, 9));
    for (const layer of Object.values(this.layers)) this.group.add(layer);
    this.fit(geometry.boundingSphere);
    this.render();
    const t3 = performance.now();
    return { stats: a.stats, decodeMs: t1 - t0, analyseMs: t2 - t1, buildMs: t3 - t2, totalMs: t3 - t0 };
  }

  async showCloud(buffer) {
    const decoded = await decodeDraco(buffer);
    if (this.layers.cloud) this.group.remove(this.layers.cloud);
    const points = new THREE.Points(decoded, new THREE.PointsMaterial({ color: COLORS.cloud, size: 2, sizeAttenuation: false }));
    points.visible = this.cloudVisible === true;
    this.layers.cloud = points;
    this.group.add(points);
    this.render();
    return decoded.attributes.position.count;
  }

  fit(sphere) {
    const r = sphere.radius || 1;
    this.controls.target.copy(sphere.center);
    // The narrower of the two fields of view decides (a phone held upright is narrow).
    const vertical = THREE.MathUtils.degToRad(this.camera.fov);
    const horizontal = 2 * Math.atan(Math.tan(vertical / 2) * this.camera.aspect);
    const distance = r / Math.sin(Math.min(vertical, horizontal) / 2) * 1.05;
    this.camera.near = distance / 100;
    this.camera.far = distance * 10;
    this.camera.position.copy(sphere.center).add(new THREE.Vector3(0.25, 0.3, 1).normalize().multiplyScalar(distance));
    this.camera.updateProjectionMatrix();
    this.home = { target: sphere.center.clone(), position: this.camera.position.clone() };
    this.controls.update();
  }

  resetView() {
    if (!this.home) return;
    this.controls.target.copy(this.home.target);
    this.camera.position.copy(this.home.position);
    this.controls.update();
    this.render();
  }

  setVisible(name, visible) {
    if (name === 'cloud') this.cloudVisible = visible;
    if (this.layers[name]) this.layers[name].visible = visible;
    this.render();
  }

  setFlat(flat) {
    this.material.flatShading = flat;
    this.material.needsUpdate = true;
    this.render();
  }
}
