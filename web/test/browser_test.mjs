// The page in a real browser (issue 15): Debian's chromium, headless, driven by playwright-core
// (no browser download), against a real quadcloud-server on a free port, with its default web
// directory (found next to the binary in the build tree).
//
//   node web/test/browser_test.mjs --server build/server/quadcloud-server --out build/web-test
//       [--measure /path/to/cloud.ply]   (outside CI: page load and decode + first render figures)
//
// Exit 0 all checks passed, 1 a check failed, 77 skipped (no chromium or no playwright-core).
import { spawn } from 'node:child_process';
import { existsSync, mkdirSync, mkdtempSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import path from 'node:path';

const args = Object.fromEntries(process.argv.slice(2).reduce((acc, a, i, all) => {
  if (a.startsWith('--')) acc.push([a.slice(2), all[i + 1]]);
  return acc;
}, []));
const CHROMIUM = process.env.QUADCLOUD_CHROMIUM || '/usr/bin/chromium';
const SKIP = 77;
const MAX_UPLOAD = 6_000_000;  // the server's limit here: the 4.8 MB cloud below fits, 6.5 MB does not

if (!existsSync(CHROMIUM)) {
  console.log(`SKIP: no chromium at ${CHROMIUM} (Debian package chromium; scripts/setup.sh installs it)`);
  process.exit(SKIP);
}
let chromium;
try {
  ({ chromium } = await import('playwright-core'));
} catch (error) {
  console.log(`SKIP: playwright-core is not installed (npm ci --prefix web): ${error.message}`);
  process.exit(SKIP);
}

const outDir = path.resolve(args.out || 'web-test');
mkdirSync(outDir, { recursive: true });
const dataDir = mkdtempSync(path.join(tmpdir(), 'quadcloud-web-'));
const started = Date.now();
const log = (...m) => console.log(`[${((Date.now() - started) / 1000).toFixed(1)}s]`, ...m);
let failures = 0;
function check(ok, what, detail = '') {
  console.log(`${ok ? 'PASS' : 'FAIL'}: ${what}${detail ? ` (${detail})` : ''}`);
  if (!ok) failures++;
  return ok;
}

// ------------------------------------------------------------------ shapes, generated here

function mulberry32(seed) {
  return () => {
    seed |= 0; seed = (seed + 0x6d2b79f5) | 0;
    let t = Math.imul(seed ^ (seed >>> 15), 1 | seed);
    t = (t + Math.imul(t ^ (t >>> 7), 61 | t)) ^ t;
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };
}

// Binary little-endian PLY of float32 x y z.
function ply(points) {
  const n = points.length / 3;
  const header = Buffer.from(`ply\nformat binary_little_endian 1.0\nelement vertex ${n}\n` +
    'property float x\nproperty float y\nproperty float z\nend_header\n', 'ascii');
  const body = Buffer.alloc(n * 12);
  for (let i = 0; i < points.length; i++) body.writeFloatLE(points[i], 4 * i);
  return Buffer.concat([header, body]);
}

// A unit sphere with a cap cut off (z > zmax): one boundary loop. `bumps` adds a wavy relief.
function cappedSphere(n, seed, zmax = 0.7, bumps = 0) {
  const rand = mulberry32(seed);
  const p = [];
  while (p.length < 3 * n) {
    const z = 2 * rand() - 1;
    if (z > zmax) continue;
    const phi = 2 * Math.PI * rand();
    const s = Math.sqrt(1 - z * z);
    const r = 1 + bumps * Math.sin(5 * phi) * Math.sin(4 * Math.acos(z));
    p.push(r * s * Math.cos(phi), r * s * Math.sin(phi), r * z);
  }
  return p;
}

// ------------------------------------------------------------------ the server

function startServer() {
  return new Promise((resolve, reject) => {
    const server = spawn(args.server, ['--listen', '127.0.0.1:0', '--data-dir', dataDir, '--workers', '2',
      '--max-upload-bytes', String(MAX_UPLOAD), '--log-level', 'warn'], { stdio: ['ignore', 'pipe', 'pipe'] });
    let out = '';
    const timer = setTimeout(() => reject(new Error(`no "listening" line in 20 s: ${out}`)), 20000);
    server.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/listening on (http:\/\/\S+)/);
      if (m) {
        clearTimeout(timer);
        resolve({ server, url: m[1] });
      }
    });
    server.stderr.on('data', (d) => process.stderr.write(`server: ${d}`));
    server.on('exit', (code) => reject(new Error(`server exited with ${code}: ${out}`)));
  });
}

async function poll(what, fn, timeoutMs = 30000, everyMs = 100) {
  const deadline = Date.now() + timeoutMs;
  let last;
  while (Date.now() < deadline) {
    last = await fn();
    if (last) return last;
    await new Promise((r) => setTimeout(r, everyMs));
  }
  throw new Error(`timed out after ${timeoutMs} ms waiting for ${what}`);
}

// ------------------------------------------------------------------ pixels

// The WebGL canvas as RGBA (the renderer keeps its drawing buffer), summarised.
async function canvasPixels(page) {
  return page.evaluate(() => {
    const c = document.getElementById('view');
    const w = c.width, h = c.height;
    const ctx = new OffscreenCanvas(w, h).getContext('2d');
    ctx.drawImage(c, 0, 0);
    const data = ctx.getImageData(0, 0, w, h).data;
    const bg = [data[0], data[1], data[2]];
    let differs = 0;
    const colours = new Set();
    let hash = 0;
    const sample = [];
    for (let i = 0; i < data.length; i += 4) {
      const d = Math.abs(data[i] - bg[0]) + Math.abs(data[i + 1] - bg[1]) + Math.abs(data[i + 2] - bg[2]);
      if (d > 24) differs++;
      if ((i / 4) % 97 === 0) {
        colours.add((data[i] << 16) | (data[i + 1] << 8) | data[i + 2]);
        sample.push(data[i], data[i + 1], data[i + 2]);
      }
      hash = (Math.imul(hash, 31) + data[i] + 3 * data[i + 1] + 7 * data[i + 2]) | 0;
    }
    return { w, h, foreground: differs / (w * h), colours: colours.size, hash, sample };
  });
}

function pixelChange(a, b) {
  let changed = 0;
  for (let i = 0; i < a.sample.length; i += 3) {
    if (Math.abs(a.sample[i] - b.sample[i]) + Math.abs(a.sample[i + 1] - b.sample[i + 1]) +
        Math.abs(a.sample[i + 2] - b.sample[i + 2]) > 30) changed++;
  }
  return changed / (a.sample.length / 3);
}

// ------------------------------------------------------------------ the run

const { server, url } = await startServer();
const origin = new URL(url).origin;
log(`server at ${url}`);
const browser = await chromium.launch({
  executablePath: CHROMIUM,
  headless: true,
  // WebGL without a GPU: SwiftShader through ANGLE.
  args: ['--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--no-sandbox', '--disable-dev-shm-usage'],
});
const outside = [];
const consoleErrors = [];
const expectedErrors = [];  // the browser's own line for the refused upload of check 2
async function newPage(viewport = { width: 1280, height: 900 }) {
  const context = await browser.newContext({ viewport, acceptDownloads: false });
  const page = await context.newPage();
  page.on('request', (r) => {
    const u = new URL(r.url());
    if (u.protocol !== 'data:' && u.origin !== origin) outside.push(r.url());
  });
  page.on('console', (m) => {
    if (m.type() === 'error') consoleErrors.push({ text: m.text(), url: m.location().url });
  });
  page.on('pageerror', (e) => consoleErrors.push({ text: `uncaught: ${e.message}`, url: '' }));
  await page.addInitScript(() => {
    // Every text the job's status line shows, in order.
    window.__statusLog = [];
    document.addEventListener('DOMContentLoaded', () => {
      const el = document.getElementById('job-progress-text');
      new MutationObserver(() => window.__statusLog.push(el.textContent)).observe(el, { childList: true, characterData: true, subtree: true });
    });
  });
  return { context, page };
}
const api = async (p, init) => fetch(origin + p, init);
const jobCount = async () => (await (await api('/v1/jobs?limit=1000')).json()).jobs.length;

try {
  // 5 (first half): the page loads, with its import map and modules, within its own origin.
  const { page } = await newPage();
  const t0 = Date.now();
  const response = await page.goto(url + '/', { waitUntil: 'load' });
  await page.waitForFunction(() => document.getElementById('target_faces').value !== '');
  const loadMs = Date.now() - t0;
  const csp = response.headers()['content-security-policy'] || '';
  check(response.status() === 200 && /text\/html/.test(response.headers()['content-type']), 'GET / serves the page');
  check(/default-src 'none'/.test(csp) && /script-src 'self'/.test(csp) && !/https?:/.test(csp), 'CSP allows only the own origin', csp);
  const nav = await page.evaluate(() => JSON.stringify(performance.getEntriesByType('navigation')[0].toJSON()));
  log(`page load ${loadMs} ms to options filled; navigation ${JSON.parse(nav).loadEventEnd.toFixed(0)} ms to load`);
  check(await page.inputValue('#target_faces') === '5000', 'option defaults come from the API', await page.inputValue('#target_faces'));

  // 1: upload a small generated cloud through the file input; progress; the rendered result.
  const small = ply(cappedSphere(6000, 7));
  await page.setInputFiles('#file', { name: 'capped-sphere.ply', mimeType: 'application/octet-stream', buffer: small });
  await page.fill('#target_faces', '400');
  await page.click('#submit');
  await page.waitForURL(/\/jobs\/j[0-9a-f]{24}$/, { timeout: 20000 });
  const id1 = page.url().split('/').pop();
  log(`job ${id1} uploaded`);
  await page.waitForFunction((id) => window.quadcloud.rendered === id, id1, { timeout: 60000 });
  const statusLog = await page.evaluate(() => window.__statusLog);
  const events = await page.evaluate(() => window.quadcloud.events);
  // This job is small: it may end before the event stream opens (then the stream sends only its end,
  // and the progress shown came from GET /v1/jobs/{id}). That SSE progress arrives is checked on the
  // long job below, which cannot end that early.
  check(statusLog.some((t) => /%$/.test(t) && !/^done/.test(t)), 'progress was shown before the result',
    `${events} SSE progress messages; ${[...new Set(statusLog)].slice(0, 6).join(' | ')}`);
  const t = await page.evaluate(() => window.quadcloud);
  log(`result ${t.resultBytes} bytes; fetch ${t.fetchMs.toFixed(0)} ms, decode ${t.decodeMs.toFixed(0)} ms, ` +
      `topology ${t.analyseMs.toFixed(0)} ms, build+render ${t.buildMs.toFixed(0)} ms`);
  const on = await canvasPixels(page);
  check(on.foreground > 0.03 && on.colours > 8, 'the canvas is not blank',
    `${(100 * on.foreground).toFixed(1)}% of ${on.w}x${on.h} pixels off the background, ${on.colours} colours sampled`);
  const shownFaces = Number(await page.getAttribute('#view-summary', 'data-faces'));
  const panelFaces = Number((await page.textContent('#diag-faces')).replace(/,/g, ''));
  const diag = await (await api(`/v1/jobs/${id1}/diagnostics`)).json();
  check(shownFaces === panelFaces && panelFaces === diag.output.quads.faces, 'shown face count equals the diagnostics',
    `shown ${shownFaces}, panel ${panelFaces}, diagnostics ${diag.output.quads.faces}`);
  log('screenshots');
  await page.screenshot({ path: path.join(outDir, 'result.png'), fullPage: true });
  log('screenshot done');
  await page.uncheck('#show-wireframe');
  const off = await canvasPixels(page);
  const change = pixelChange(on, off);
  check(on.hash !== off.hash && change > 0.005, 'the wireframe toggle changes the picture', `${(100 * change).toFixed(1)}% of sampled pixels changed`);
  await page.locator('#view').screenshot({ path: path.join(outDir, 'view-no-wireframe.png') });
  await page.check('#show-wireframe');
  log('waiting for the input cloud');
  await page.waitForFunction(() => document.getElementById('show-cloud').labels[0].textContent.includes('('), null, { timeout: 20000 });
  log('input cloud in');
  await page.check('#show-cloud');
  await page.check('input[name=shading][value=smooth]');
  await page.locator('#view').screenshot({ path: path.join(outDir, 'view-smooth-cloud.png') });

  log('check 2: a malformed file');
  // 2: a malformed file shows the server's error text, and no job is listed for it.
  await page.goto(url + '/');
  await page.waitForFunction(() => document.getElementById('target_faces').value !== '' && window.quadcloud.jobsListed >= 1);
  const before = await jobCount();
  const listedBefore = await page.locator('#job-list li').count();
  // Neither PLY nor Draco: refused at upload (a PLY that only breaks after its header is accepted
  // and fails when it runs; that is the job's error, shown by check 3's page too).
  const bad = Buffer.from('solid not-a-point-cloud\nfacet normal 0 0 1\nendsolid\n');
  await page.setInputFiles('#file', { name: 'broken.ply', mimeType: 'application/octet-stream', buffer: bad });
  const refusal = await (await api('/v1/jobs', { method: 'POST', body: bad })).json();
  await page.click('#submit');
  await page.waitForFunction(() => document.getElementById('upload-error').textContent.includes('refused'), null, { timeout: 20000 });
  const shownError = await page.textContent('#upload-error');
  check(shownError.includes(refusal.detail), "a malformed file shows the server's error text", shownError);
  expectedErrors.push('/v1/jobs?');
  const after = await jobCount();
  const listings = await page.evaluate(() => window.quadcloud.jobsListed);
  await page.evaluate(() => window.dispatchEvent(new PopStateEvent('popstate')));  // the page lists the jobs again
  await page.waitForFunction((n) => window.quadcloud.jobsListed > n, listings, { timeout: 20000 });
  const listedAfter = await page.locator('#job-list li').count();
  check(after === before && listedAfter === listedBefore && !page.url().includes('/jobs/'), 'no job is listed for it',
    `${before} -> ${after} jobs on the server, ${listedBefore} -> ${listedAfter} listed`);
  await page.screenshot({ path: path.join(outDir, 'refused.png') });
  // Larger than the server takes: said before anything is sent.
  const posts = [];
  page.on('request', (r) => { if (r.method() === 'POST') posts.push(r.url()); });
  await page.setInputFiles('#file', { name: 'huge.ply', mimeType: 'application/octet-stream', buffer: Buffer.alloc(6_500_000, 32) });
  const sizeError = await page.textContent('#upload-error');
  check(/larger than this server accepts \(5\.7 MiB\)/.test(sizeError) && await page.isDisabled('#submit') && posts.length === 0,
    "a file over the server's limit is refused before upload", sizeError);

  // 4 and 3: a long job (a 400k-point cloud at 100k faces); /jobs/{id} reloaded mid-job resumes
  // showing progress; Cancel from the page ends it `cancelled`.
  log('check 3/4: a long job');
  const big = ply(cappedSphere(400000, 11, 0.8, 0.05));
  log(`generated ${(big.length / 1e6).toFixed(1)} MB`);
  await page.setInputFiles('#file', { name: 'big.ply', mimeType: 'application/octet-stream', buffer: big });
  await page.fill('#target_faces', '100000');
  await page.click('#submit');
  await page.waitForURL(/\/jobs\/j[0-9a-f]{24}$/, { timeout: 30000 });
  const id2 = page.url().split('/').pop();
  log(`long job ${id2} uploaded (${(big.length / 1e6).toFixed(1)} MB)`);
  await page.waitForFunction(() => window.quadcloud.events >= 1 && document.getElementById('job-state').textContent === 'running',
    null, { timeout: 30000 }).catch(() => {});
  const streamed = await page.evaluate(() => ({ events: window.quadcloud.events, log: window.__statusLog }));
  check(streamed.events >= 1 && streamed.log.some((t) => /%$/.test(t) && !/^done/.test(t)), 'SSE progress messages arrived',
    `${streamed.events} SSE progress messages; ${[...new Set(streamed.log)].slice(0, 6).join(' | ')}`);
  log('running; reloading');
  await page.reload();
  await page.waitForFunction(() => window.quadcloud.events >= 1 && document.getElementById('job-state').textContent === 'running',
    null, { timeout: 30000 });
  const resumed = await page.evaluate(() => ({ events: window.quadcloud.events, log: window.__statusLog }));
  check(resumed.events >= 1 && resumed.log.some((t) => /%$/.test(t)), '/jobs/{id} reloaded mid-job resumes showing progress',
    `${resumed.events} messages after the reload: ${[...new Set(resumed.log)].slice(-4).join(' | ')}`);
  await page.screenshot({ path: path.join(outDir, 'running.png') });
  await page.click('#cancel');
  await page.waitForFunction(() => document.getElementById('job-state').textContent === 'cancelled', null, { timeout: 30000 });
  const cancelled = await poll('the job to end', async () => {
    const j = await (await api(`/v1/jobs/${id2}`)).json();
    return ['cancelled', 'succeeded', 'failed'].includes(j.state) && j;
  });
  check(cancelled.state === 'cancelled', 'Cancel from the page ends the job cancelled', cancelled.state);
  await page.screenshot({ path: path.join(outDir, 'cancelled.png') });

  log('phone and keyboard');
  // A phone-sized window: the page fits its width.
  const phone = await newPage({ width: 390, height: 844 });
  await phone.page.goto(`${url}/jobs/${id1}`);
  await phone.page.waitForFunction((id) => window.quadcloud.rendered === id, id1, { timeout: 60000 });
  const overflow = await phone.page.evaluate(() => document.documentElement.scrollWidth - window.innerWidth);
  check(overflow <= 0, 'a phone-sized window needs no sideways scrolling', `${overflow} px wider`);
  await phone.page.screenshot({ path: path.join(outDir, 'phone.png'), fullPage: true });

  // Keyboard: the upload's controls are reached with Tab.
  await phone.page.goto(url + '/');
  const reached = new Set();
  for (let i = 0; i < 20; i++) {
    await phone.page.keyboard.press('Tab');
    reached.add(await phone.page.evaluate(() => document.activeElement && (document.activeElement.id || document.activeElement.tagName)));
  }
  check(['file', 'target_faces', 'alignment', 'pure_quad'].every((x) => reached.has(x)), 'controls are keyboard reachable', [...reached].join(' '));

  // 5 (second half): nothing outside the origin, no console errors but the refused upload's.
  check(outside.length === 0, 'no request outside the server origin', outside.slice(0, 3).join(' '));
  const unexpected = consoleErrors.filter((e) => !(expectedErrors.some((p) => e.url.includes(p)) && /status of 4\d\d/.test(e.text)));
  check(unexpected.length === 0, 'no console errors', unexpected.map((e) => `${e.text} ${e.url}`).slice(0, 3).join(' | '));

  // Outside CI: figures for one real scan.
  if (args.measure) {
    const m = await newPage();
    await m.page.goto(url + '/');
    await m.page.waitForFunction(() => document.getElementById('target_faces').value !== '');
    await m.page.setInputFiles('#file', args.measure);
    await m.page.click('#submit');
    await m.page.waitForURL(/\/jobs\/j[0-9a-f]{24}$/, { timeout: 60000 });
    const id = m.page.url().split('/').pop();
    await m.page.waitForFunction((i) => window.quadcloud.rendered === i, id, { timeout: 600000 });
    const rows = [];
    for (let run = 0; run < 5; run++) {
      const fresh = await newPage();  // a new context: nothing cached
      const t1 = Date.now();
      await fresh.page.goto(`${url}/jobs/${id}`, { waitUntil: 'load' });
      const loaded = Date.now() - t1;
      await fresh.page.waitForFunction((i) => window.quadcloud.rendered === i, id, { timeout: 600000 });
      await fresh.page.waitForFunction(() => document.getElementById('show-cloud').labels[0].textContent.includes('('), null, { timeout: 600000 });
      const q = await fresh.page.evaluate(() => ({ ...window.quadcloud, nav: performance.getEntriesByType('navigation')[0].loadEventEnd,
        resources: performance.getEntriesByType('resource').map((r) => [new URL(r.name).pathname + new URL(r.name).search, r.encodedBodySize]) }));
      const bytesOf = (re) => q.resources.filter(([p]) => re.test(p)).reduce((a, [, b]) => a + b, 0);
      rows.push({ loaded, nav: q.nav, ready: q.readyMs, decode: q.decodeMs, analyse: q.analyseMs, build: q.buildMs, total: q.decodeToRenderMs,
        bytes: q.resultBytes, faces: q.stats.faces, page_bytes: bytesOf(/^\/(app|vendor)\//), input_preview_bytes: bytesOf(/\/input\?/),
        all_bytes: q.resources.reduce((a, [, b]) => a + b, 0) });
      await fresh.context.close();
    }
    const obj = (await (await api(`/v1/jobs/${id}/result?format=obj`)).arrayBuffer()).byteLength;
    const plyBytes = (await (await api(`/v1/jobs/${id}/result?format=ply`)).arrayBuffer()).byteLength;
    const median = (k) => rows.map((r) => r[k]).sort((a, b) => a - b)[Math.floor(rows.length / 2)];
    const summary = { job: id, runs: rows, median: { load_ms: median('nav'), script_ready_ms: median('ready'), decode_ms: median('decode'), topology_ms: median('analyse'),
      build_render_ms: median('build'), decode_to_first_render_ms: median('total') }, draco_bytes: rows[0].bytes, obj_bytes: obj, ply_bytes: plyBytes,
      page_bytes: rows[0].page_bytes, input_preview_bytes: rows[0].input_preview_bytes, all_bytes_cold: rows[0].all_bytes };
    writeFileSync(path.join(outDir, 'measure.json'), JSON.stringify(summary, null, 2));
    console.log(JSON.stringify(summary.median), `draco ${summary.draco_bytes} B, obj ${obj} B, ply ${plyBytes} B`);
    await m.page.locator('#view').screenshot({ path: path.join(outDir, 'measure-view.png') });
  }
} catch (error) {
  check(false, 'the browser run', error.stack || String(error));
} finally {
  await browser.close().catch(() => {});
  server.kill('SIGTERM');
  await new Promise((r) => { server.once('exit', r); setTimeout(r, 5000); });
  rmSync(dataDir, { recursive: true, force: true });
}
log(`screenshots in ${outDir}`);
console.log(failures ? `${failures} check(s) failed` : 'all browser checks passed');
process.exit(failures ? 1 : 0);
