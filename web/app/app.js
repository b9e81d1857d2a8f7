// The quadcloud page: one more client of the public API (/v1/..., /openapi.json).
//   /            upload form and recent jobs
//   /jobs/{id}   one job: live stages (Server-Sent Events), Cancel, then the mesh, diagnostics, downloads
import { Viewer } from './viewer.js';

const $ = (id) => document.getElementById(id);
const timing = { start: performance.now() };
window.quadcloud = timing;  // figures for whoever measures the page (the browser test)

const STAGES = {
  queued: 'waiting in the queue',
  load: 'reading the input',
  clean: 'cleaning the cloud',
  sampling: 'measuring density and noise',
  knn_graph: 'neighbour graph',
  neighborhoods: 'neighbourhoods',
  normals: 'normals',
  curvature: 'curvature',
  cross_field: 'cross field',
  singularities: 'singularities',
  subsample: 'subsampling',
  surrogate_mesh: 'surrogate mesh',
  mesh_field: 'field on the surrogate',
  cut: 'cutting',
  parameterize: 'parameterization',
  rounding: 'integer rounding',
  extract_quads: 'extracting quads',
  clean_mesh: 'cleaning the mesh',
  surface_projection: 'projecting onto the surface',
  metrics: 'measuring quality',
  done: 'done',
};
const stageLabel = (s) => (s ? STAGES[s] || s.replace(/_/g, ' ') : '');

function formatBytes(n) {
  if (n >= 1 << 30) return (n / (1 << 30)).toFixed(1) + ' GiB';
  if (n >= 1 << 20) return (n / (1 << 20)).toFixed(1) + ' MiB';
  if (n >= 1 << 10) return (n / (1 << 10)).toFixed(1) + ' KiB';
  return n + ' bytes';
}
const fmt = (v, digits = 3) => (v === null || v === undefined ? '–' :
  typeof v === 'number' ? (Number.isInteger(v) ? v.toLocaleString('en') : v.toPrecision(digits)) : String(v));

// A problem+json (or any failed answer) as one readable sentence.
async function problemText(response) {
  let text = '';
  try {
    text = await response.text();
    const p = JSON.parse(text);
    if (p && (p.detail || p.title)) return `${p.title || response.status}: ${p.detail || ''}`.trim();
  } catch (_) { /* not JSON */ }
  return `${response.status} ${response.statusText}${text ? ': ' + text.slice(0, 300) : ''}`;
}

function problemFromXhr(xhr) {
  try {
    const p = JSON.parse(xhr.responseText);
    if (p && (p.detail || p.title)) return `${p.title || xhr.status}: ${p.detail || ''}`.trim();
  } catch (_) { /* not JSON */ }
  return `${xhr.status} ${xhr.statusText}`;
}

async function getJson(url) {
  const r = await fetch(url, { headers: { Accept: 'application/json' } });
  if (!r.ok) throw new Error(await problemText(r));
  return r.json();
}

// ---------------------------------------------------------------- options and limits

const config = { maxUploadBytes: null, options: null };

async function loadConfig() {
  const [spec, limits] = await Promise.all([getJson('/openapi.json'), getJson('/v1/limits')]);
  const o = spec.components.schemas.JobOptions.properties;
  config.options = o;
  config.maxUploadBytes = limits.max_upload_bytes;
  const setup = (id, schema) => {
    const el = $(id);
    if ('minimum' in schema) el.min = schema.minimum;
    if ('maximum' in schema) el.max = schema.maximum;
    if ('default' in schema) {
      if (el.type === 'checkbox') el.checked = schema.default;
      else el.value = schema.default;
    }
  };
  setup('target_faces', o.target_faces);
  setup('target_edge_length', o.target_edge_length);
  setup('alignment', o.alignment);
  setup('conformal_scale', o.conformal_scale);
  setup('pure_quad', o.pure_quad);
  $('limits').textContent = `Faces ${o.target_faces.minimum.toLocaleString('en')}–${o.target_faces.maximum.toLocaleString('en')}` +
    `, alignment ${o.alignment.minimum}–${o.alignment.maximum}; files up to ${formatBytes(limits.max_upload_bytes)}` +
    ` and ${limits.max_points.toLocaleString('en')} points.`;
  updateSubmit();
}

// ---------------------------------------------------------------- upload

let chosenFile = null;

function chooseFile(file) {
  chosenFile = file || null;
  $('upload-error').textContent = '';
  $('file-info').textContent = chosenFile ? `${chosenFile.name}, ${formatBytes(chosenFile.size)}` : '';
  if (chosenFile && config.maxUploadBytes !== null && chosenFile.size > config.maxUploadBytes) {
    $('upload-error').textContent = `${chosenFile.name} is ${formatBytes(chosenFile.size)}: larger than this server ` +
      `accepts (${formatBytes(config.maxUploadBytes)}).`;
    chosenFile = null;
  } else if (chosenFile && chosenFile.size === 0) {
    $('upload-error').textContent = `${chosenFile.name} is empty.`;
    chosenFile = null;
  }
  updateSubmit();
}

function updateSubmit() {
  $('submit').disabled = !chosenFile || config.options === null;
}

function optionQuery() {
  const q = new URLSearchParams();
  const check = (id) => {
    const el = $(id);
    if (!el.checkValidity()) throw new Error(`${el.labels[0].textContent}: ${el.validationMessage}`);
    return el.value;
  };
  if ($('size-mode').value === 'edge') q.set('target_edge_length', check('target_edge_length'));
  else q.set('target_faces', check('target_faces'));
  q.set('alignment', check('alignment'));
  q.set('conformal_scale', check('conformal_scale'));
  q.set('pure_quad', $('pure_quad').checked ? 'true' : 'false');
  return q;
}

function upload(event) {
  event.preventDefault();
  if (!chosenFile) return;
  $('upload-error').textContent = '';
  let query;
  try {
    query = optionQuery();
  } catch (error) {
    $('upload-error').textContent = error.message;
    return;
  }
  const file = chosenFile;
  const xhr = new XMLHttpRequest();
  const bar = $('upload-progress');
  bar.hidden = false;
  bar.value = 0;
  $('submit').disabled = true;
  $('upload-status').textContent = `Uploading ${file.name}…`;
  xhr.upload.onprogress = (e) => {
    if (!e.lengthComputable) return;
    bar.value = e.loaded / e.total;
    $('upload-status').textContent = `Uploading ${file.name}: ${Math.round(100 * e.loaded / e.total)}%`;
  };
  const done = () => {
    bar.hidden = true;
    updateSubmit();
  };
  xhr.onload = () => {
    done();
    if (xhr.status === 200 || xhr.status === 202) {
      const job = JSON.parse(xhr.responseText);
      $('upload-status').textContent = `Uploaded ${file.name}: job ${job.id}.`;
      refreshJobs();
      navigate(`/jobs/${job.id}`);
    } else {
      $('upload-status').textContent = '';
      $('upload-error').textContent = `${file.name} was refused. ${problemFromXhr(xhr)}`;
    }
  };
  xhr.onerror = () => {
    done();
    $('upload-status').textContent = '';
    $('upload-error').textContent = `The upload of ${file.name} failed: the server could not be reached.`;
  };
  xhr.open('POST', `/v1/jobs?${query}`);
  xhr.setRequestHeader('Content-Type', 'application/octet-stream');
  xhr.setRequestHeader('Idempotency-Key', `web-${Date.now()}-${Math.random().toString(16).slice(2)}`);
  xhr.send(file);
}

function setupUpload() {
  $('file').addEventListener('change', (e) => chooseFile(e.target.files[0]));
  // A file dropped anywhere on the page is taken (and never opened by the browser instead).
  const drop = $('drop');
  document.addEventListener('dragover', (e) => {
    e.preventDefault();
    drop.classList.add('over');
  });
  document.addEventListener('dragleave', (e) => { if (!e.relatedTarget) drop.classList.remove('over'); });
  document.addEventListener('drop', (e) => {
    e.preventDefault();
    drop.classList.remove('over');
    if (e.dataTransfer && e.dataTransfer.files.length) {
      chooseFile(e.dataTransfer.files[0]);
      $('file').value = '';
    }
  });
  $('size-mode').addEventListener('change', () => {
    const edge = $('size-mode').value === 'edge';
    $('row-edge').hidden = !edge;
    $('row-faces').hidden = edge;
  });
  $('upload-form').addEventListener('submit', upload);
}

// ---------------------------------------------------------------- recent jobs

async function refreshJobs() {
  try {
    const page = await getJson('/v1/jobs?limit=20');
    const jobs = page.jobs.slice().sort((a, b) => (a.created_at < b.created_at ? 1 : -1));
    const list = $('job-list');
    list.replaceChildren(...jobs.map((job) => {
      const li = document.createElement('li');
      li.dataset.id = job.id;
      const a = document.createElement('a');
      a.href = `/jobs/${job.id}`;
      a.textContent = job.id;
      if (job.id === current.id) a.setAttribute('aria-current', 'page');
      const state = document.createElement('span');
      state.className = `state ${job.state}`;
      state.textContent = job.state;
      const when = document.createElement('span');
      when.className = 'hint';
      when.textContent = ` ${new Date(job.created_at).toLocaleString()} · ${job.input.format}, ${formatBytes(job.input.bytes)}`;
      li.append(a, ' ', state, when);
      return li;
    }));
    $('jobs-empty').hidden = jobs.length > 0;
    timing.jobsListed = (timing.jobsListed || 0) + 1;
  } catch (error) {
    $('jobs-empty').hidden = false;
    $('jobs-empty').textContent = `The jobs could not be listed: ${error.message}`;
  }
}

// ---------------------------------------------------------------- one job

const current = { id: null, events: null, viewer: null };

function showState(state) {
  const el = $('job-state');
  el.textContent = state;
  el.className = `state ${state}`;
  const active = state === 'queued' || state === 'running';
  $('cancel').hidden = !active;
}

function showProgress(stage, fraction) {
  $('job-stage').textContent = stage ? `stage: ${stageLabel(stage)}` : '';
  $('job-progress').value = fraction;
  $('job-progress-text').textContent = stage ? `${stageLabel(stage)}: ${Math.round(100 * fraction)}%` : '';
}

function closeEvents() {
  if (current.events) {
    current.events.close();
    current.events = null;
  }
}

async function openJob(id) {
  closeEvents();
  current.id = id;
  $('welcome').hidden = true;
  $('job').hidden = false;
  $('job-id').textContent = id;
  $('job-error').textContent = '';
  $('result').hidden = true;
  showProgress('', 0);
  document.title = `quadcloud · ${id}`;
  let job;
  try {
    job = await getJson(`/v1/jobs/${id}`);
  } catch (error) {
    showState('unknown');
    $('job-error').textContent = error.message;
    return;
  }
  if (current.id !== id) return;
  showState(job.state);
  showProgress(job.progress.stage || job.state, job.progress.fraction || 0);
  if (job.state === 'succeeded') return showResult(id);
  if (job.state === 'failed' || job.state === 'cancelled') return showEnd(job);
  watch(id);
}

// Stream the job's progress; EventSource reconnects by itself (Last-Event-ID) if the stream drops.
function watch(id) {
  const events = new EventSource(`/v1/jobs/${id}/events?format=sse`);
  current.events = events;
  timing.events = 0;
  events.addEventListener('progress', (e) => {
    const d = JSON.parse(e.data);
    timing.events++;
    showState(d.state);
    showProgress(d.stage || d.state, d.fraction || 0);
  });
  events.addEventListener('end', (e) => {
    events.close();
    if (current.events === events) current.events = null;
    const d = JSON.parse(e.data);
    refreshJobs();
    if (current.id !== id) return;
    if (d.state === 'succeeded') {
      showState('succeeded');
      showProgress('done', 1);
      showResult(id);
    } else if (d.state === 'deleted') {
      showState('deleted');
      $('job-error').textContent = 'This job was deleted.';
    } else {
      showEnd(d);
    }
  });
}

function showEnd(job) {
  showState(job.state);
  const e = job.error;
  const stage = e && e.stage ? e.stage : job.stage;
  $('job-stage').textContent = stage ? `stopped at: ${stageLabel(stage)}` : '';
  $('job-progress').value = 0;
  $('job-progress-text').textContent = '';
  $('job-error').textContent = job.state === 'cancelled' ? 'The job was cancelled.' :
    `The job ${job.state}${e ? ` at ${stageLabel(e.stage)}: ${e.message} (${e.code})` : ''}.`;
}

async function cancel() {
  const id = current.id;
  $('cancel').disabled = true;
  try {
    const r = await fetch(`/v1/jobs/${id}`, { method: 'DELETE' });
    if (!r.ok) throw new Error(await problemText(r));
    const job = await r.json();
    $('job-progress-text').textContent = r.status === 202 ? 'Cancelling…' : 'Cancelled.';
    if (job.state === 'cancelled') {
      closeEvents();
      showEnd(job);
      refreshJobs();
    }
  } catch (error) {
    $('job-error').textContent = `Cancel failed: ${error.message}`;
  } finally {
    $('cancel').disabled = false;
  }
}

async function fetchBuffer(url) {
  const r = await fetch(url);
  if (!r.ok) throw new Error(await problemText(r));
  return r.arrayBuffer();
}

function term(dl, name, value) {
  const dt = document.createElement('dt');
  dt.textContent = name;
  const dd = document.createElement('dd');
  dd.textContent = value;
  dl.append(dt, dd);
}

function showDiagnostics(d) {
  const m = d.quad_metrics, t = m.topology;
  const dl = $('diagnostics');
  dl.replaceChildren();
  const item = (name, value, id) => {
    term(dl, name, value);
    if (id) dl.lastChild.id = id;
  };
  item('input points', `${fmt(d.cleaning.points_in)} (${fmt(d.cleaning.points_out)} after cleaning)`);
  item('faces', fmt(d.output.quads.faces), 'diag-faces');
  item('vertices', fmt(d.output.quads.vertices));
  item('quad fraction', `${(100 * m.quad_fraction).toFixed(1)}%`);
  item('Euler characteristic χ', fmt(t.euler));
  item('genus', fmt(t.genus));
  item('boundary loops', fmt(t.boundary_loops));
  item('components', fmt(t.components));
  item('irregular vertices', fmt(m.irregular_vertices));
  item('angle RMS deviation', `${fmt(m.angle_rms_deviation_deg)}°`);
  item('scaled Jacobian', `mean ${fmt(m.scaled_jacobian_mean)}, min ${fmt(m.scaled_jacobian_min)}`);
  item('distance points→mesh', `RMS ${fmt(m.points_to_mesh_rms)}, max ${fmt(m.points_to_mesh_max)}`);
  item('distance mesh→points', `RMS ${fmt(m.mesh_to_points_rms)}, max ${fmt(m.mesh_to_points_max)}`);
  item('run time', `${fmt(d.total_seconds)} s`);
  $('timings').tBodies[0].replaceChildren(...d.timings.map((s) => {
    const tr = document.createElement('tr');
    const a = document.createElement('td');
    a.textContent = s.stage;
    const b = document.createElement('td');
    b.textContent = s.seconds.toFixed(3);
    tr.append(a, b);
    return tr;
  }));
  const warnings = d.warnings.length ? d.warnings : ['none'];
  $('warnings').replaceChildren(...warnings.map((w) => {
    const li = document.createElement('li');
    li.textContent = w;
    return li;
  }));
}

function showDownloads(id) {
  const items = [];
  for (const mesh of ['quads', 'triangles']) {
    for (const [format, label] of [['ply', 'PLY'], ['obj', 'OBJ'], ['draco', 'Draco']]) {
      items.push([`/v1/jobs/${id}/result?format=${format}&mesh=${mesh}`, `${mesh} · ${label}`]);
    }
  }
  items.push([`/v1/jobs/${id}/diagnostics`, 'diagnostics · JSON']);
  $('downloads').replaceChildren(...items.map(([href, label]) => {
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = href;
    a.textContent = label;
    a.setAttribute('download', '');
    li.append(a);
    return li;
  }));
}

async function showResult(id) {
  $('result').hidden = false;
  showDownloads(id);
  if (!current.viewer) {
    current.viewer = new Viewer($('view'));
    setupViewControls();
  }
  const viewer = current.viewer;
  viewer.clear();
  $('view-summary').textContent = 'Loading the mesh…';
  try {
    const t0 = performance.now();
    const [diagnostics, buffer] = await Promise.all([getJson(`/v1/jobs/${id}/diagnostics`),
      fetchBuffer(`/v1/jobs/${id}/result?format=draco`)]);
    if (current.id !== id) return;
    showDiagnostics(diagnostics);
    const t1 = performance.now();
    const resultBytes = buffer.byteLength;  // the decoder's worker takes the buffer
    const shown = await viewer.showMesh(buffer);
    if (current.id !== id) return;
    // Past about one face per 8x8 pixels the edges paint the whole surface dark: start without them.
    const canvas = $('view');
    const dense = shown.stats.faces > (canvas.clientWidth * canvas.clientHeight) / 64;
    if (dense && !wireframeTouched) $('show-wireframe').checked = false;
    applyViewControls();
    const s = shown.stats;
    $('view-summary').textContent = `Shown: ${s.faces.toLocaleString('en')} faces (${s.quads.toLocaleString('en')} quads), ` +
      `${s.vertices.toLocaleString('en')} vertices, ${s.edges.toLocaleString('en')} edges; ` +
      `${s.valence3.toLocaleString('en')} interior vertices of valence 3 (red) and ${s.valence5.toLocaleString('en')} of ` +
      `valence 5 or more (blue); ${s.boundaryLoops} boundary loop${s.boundaryLoops === 1 ? '' : 's'} (orange).`;
    if (dense && !$('show-wireframe').checked) {
      $('view-summary').textContent += ' Quad edges are off: at this size they would cover the surface; zoom in and turn them on.';
    }
    $('view-summary').dataset.faces = s.faces;
    Object.assign(timing, { resultBytes, fetchMs: t1 - t0, decodeMs: shown.decodeMs,
      analyseMs: shown.analyseMs, buildMs: shown.buildMs, decodeToRenderMs: shown.totalMs, stats: s });
    timing.rendered = id;
    // The input cloud, subsampled by the server, drawn when asked for.
    fetchBuffer(`/v1/jobs/${id}/input?max_points=200000`)
      .then((b) => (current.id === id ? viewer.showCloud(b) : 0))
      .then((n) => { if (n) $('show-cloud').labels[0].lastChild.textContent = ` input points (${n.toLocaleString('en')})`; })
      .catch((error) => { $('show-cloud').disabled = true; $('show-cloud').title = error.message; });
  } catch (error) {
    $('view-summary').textContent = '';
    $('job-error').textContent = `The result could not be shown: ${error.message}`;
  }
}

function applyViewControls() {
  const v = current.viewer;
  v.setFlat(document.querySelector('input[name=shading]:checked').value === 'flat');
  v.setVisible('wireframe', $('show-wireframe').checked);
  v.setVisible('irregular', $('show-irregular').checked);
  v.setVisible('boundary', $('show-boundary').checked);
  v.setVisible('cloud', $('show-cloud').checked);
}

let wireframeTouched = false;

function setupViewControls() {
  for (const el of document.querySelectorAll('.view-controls input')) el.addEventListener('change', applyViewControls);
  $('show-wireframe').addEventListener('change', () => { wireframeTouched = true; });
  $('reset-view').addEventListener('click', () => current.viewer.resetView());
}

// ---------------------------------------------------------------- routing

function route() {
  const m = location.pathname.match(/^\/jobs\/([^/]+)$/);
  document.body.classList.toggle('job-open', !!m);  // on a phone the job comes first
  if (m) {
    openJob(decodeURIComponent(m[1]));
  } else {
    closeEvents();
    current.id = null;
    $('job').hidden = true;
    $('welcome').hidden = false;
    document.title = 'quadcloud';
  }
  refreshJobs();
}

function navigate(path) {
  if (location.pathname !== path) history.pushState(null, '', path);
  route();
  $('main').focus({ preventScroll: true });
}

function start() {
  setupUpload();
  $('cancel').addEventListener('click', cancel);
  document.addEventListener('click', (e) => {
    const a = e.target.closest && e.target.closest('a');
    if (!a || a.hasAttribute('download') || a.origin !== location.origin || e.ctrlKey || e.metaKey || e.shiftKey) return;
    if (a.pathname === '/' || a.pathname.startsWith('/jobs/')) {
      e.preventDefault();
      navigate(a.pathname);
    }
  });
  window.addEventListener('popstate', route);
  loadConfig().catch((error) => { $('upload-error').textContent = `The server's limits could not be read: ${error.message}`; });
  route();
  setInterval(() => { if (!document.hidden) refreshJobs(); }, 5000);
  timing.readyMs = performance.now() - timing.start;
}

start();
