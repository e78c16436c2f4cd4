// The evolution page: the origin in the centre, eight variants around it, all live 3-D views turning together in
// one WebGL renderer (a scissored viewport per cell); verdict badges; select, mark and steer, mate, rate, undo,
// commit; the lineage as a tree of thumbnails, an ancestor clicked to branch from it; keyboard shortcuts.
import { api, bytes, el, fmt, liveEvents, message } from './common.js';
import { THREE, bounds, lights, makeRenderer, parseGLB } from './viewer.js';

const ORDER = [1, 2, 3, 8, 0, 4, 7, 6, 5]; // grid cells, row by row: the origin in the centre, variants clockwise
const MARK_TEXT = { '++': '++', '+': '+', '-': '−', '--': '−−' };
const canvas = document.getElementById('evo-canvas');
// no multisampling: nine viewports a frame, and without a GPU (SwiftShader) every sample is the CPU's
const renderer = makeRenderer(canvas, { alpha: true, antialias: false });
renderer.setScissorTest(true);
const camera = new THREE.PerspectiveCamera(30, 1, 0.01, 100);
const background = new THREE.Color(0xe4e8ee);
const state = {
  session: null, generation: null, scenes: new Map(), cells: new Map(), selected: [], focus: null,
  marks: new Map(), yaw: 0.35, pitch: 0.15, spin: true, fit: null, busy: false, thumbs: new Map(), loading: 0,
};
// what the tests and benchmarks/bench_web.py read: click-to-render times, the session, one frame on demand
window.loomEvo = { timings: [], session: () => state.session && state.session.id, draw: () => draw() };

function makeScene(object) {
  const scene = new THREE.Scene();
  lights(scene);
  if (object) scene.add(object);
  return scene;
}

function buildGrid() {
  const grid = document.getElementById('grid');
  grid.textContent = '';
  state.cells.clear();
  for (const n of ORDER) {
    const cell = el('div', { class: `cell${n === 0 ? ' origin' : ''}`, 'data-number': n, tabindex: 0 },
      el('span', { class: 'label' }, n === 0 ? 'origin' : String(n)), el('span', { class: 'mark' }), el('div', { class: 'badges' }));
    cell.addEventListener('click', (e) => select(n, e.shiftKey || e.ctrlKey || e.metaKey || state.selected.length > 0 && e.altKey));
    grid.append(cell);
    state.cells.set(n, cell);
  }
}

// -- rendering --------------------------------------------------------------------------------------------------
function placeCamera() {
  if (!state.fit) return;
  const { center, radius } = state.fit;
  const d = radius / Math.sin((camera.fov * Math.PI) / 360) * 1.02;
  camera.position.set(center.x + d * Math.sin(state.yaw) * Math.cos(state.pitch), center.y + d * Math.sin(state.pitch),
    center.z + d * Math.cos(state.yaw) * Math.cos(state.pitch));
  camera.near = d / 100; camera.far = d * 10;
  camera.lookAt(center);
}

function draw() {
  const w = window.innerWidth; const h = window.innerHeight;
  const size = renderer.getSize(new THREE.Vector2());
  if (size.x !== w || size.y !== h) renderer.setSize(w, h, false);
  renderer.setScissor(0, 0, w, h);
  renderer.setClearColor(0x000000, 0);
  renderer.clear();
  placeCamera();
  for (const [n, cell] of state.cells) {
    const scene = state.scenes.get(n);
    if (!scene) continue;
    const r = cell.getBoundingClientRect();
    if (r.bottom < 0 || r.top > h || r.width < 2) continue;
    // the view ends above the verdict badges, so that they never cover the door's lower half
    const b = cell.querySelector('.badges').getBoundingClientRect();
    const bottom = b.height > 0 && b.top > r.top + r.height / 3 ? b.top - 2 : r.bottom;
    const x = r.left + 2; const y = h - bottom + 2; const cw = r.width - 4; const ch = bottom - r.top - 4;
    renderer.setViewport(x, y, cw, ch);
    renderer.setScissor(x, y, cw, ch);
    renderer.setClearColor(background, 1);
    camera.aspect = cw / ch; camera.updateProjectionMatrix();
    renderer.render(scene, camera);
  }
}

// While an operation is under way the views hold still: the old generation is about to go, and without a GPU
// each frame of nine viewports costs the CPU that the server on the same machine is working with.
let last = performance.now();
function frame(now) {
  if (!state.busy) {
    if (state.spin) state.yaw += Math.min(now - last, 100) * 0.0004;
    draw();
  }
  last = now;
  requestAnimationFrame(frame);
}

// -- a generation -----------------------------------------------------------------------------------------------
async function loadMeshes(g, phases) {
  const buffer = await bytes(`/api/evolution/sessions/${state.session.id}/generations/${g}/meshes`);
  phases.fetched = performance.now();
  const headerLength = new DataView(buffer).getUint32(0, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, headerLength)));
  let offset = 4 + headerLength;
  const parts = header.meshes.map((m) => { const part = buffer.slice(offset, offset + m.size); offset += m.size; return [m.number, part]; });
  return Promise.all(parts.map(async ([n, part]) => [n, await parseGLB(part)]));
}

async function show(generation, { clicked, operated } = {}) {
  const token = ++state.loading;
  state.generation = generation;
  state.selected = []; state.focus = null; state.marks.clear();
  document.getElementById('gen-label').textContent = `generation ${generation.number} (${generation.operator}), rate ${generation.rate.toFixed(2)}`;
  document.getElementById('rate').value = generation.rate; document.getElementById('rate-value').textContent = generation.rate.toFixed(1);
  drawCells();
  const phases = { start: clicked || performance.now(), operated: operated || clicked || performance.now() };
  const meshes = await loadMeshes(generation.number, phases);
  phases.parsed = performance.now();
  if (token !== state.loading) return;
  for (const s of state.scenes.values()) s.traverse((o) => { if (o.geometry) o.geometry.dispose(); });
  state.scenes.clear();
  const members = new Set(generation.members.map((m) => m.number));
  for (const [n, object] of meshes) if (members.has(n)) state.scenes.set(n, makeScene(object));
  const origin = meshes.find(([n]) => n === 0);
  if (origin) state.fit = bounds(origin[1]);
  draw();
  phases.drawn = performance.now();
  await new Promise((resolve) => requestAnimationFrame(resolve));
  document.body.dataset.rendered = `${generation.number}:${state.scenes.size}`;
  document.body.dataset.renders = String(Number(document.body.dataset.renders || 0) + 1);
  if (clicked) {
    const now = performance.now();
    window.loomEvo.timings.push({ generation: generation.number, ms: now - clicked, operation: phases.operated - clicked,
      meshes: phases.fetched - phases.operated, parse: phases.parsed - phases.fetched, draw: phases.drawn - phases.parsed,
      frame: now - phases.drawn });
  }
  if (!generation.members.every((m) => m.verdict)) checkVerdicts(generation.number);
  loadLineage();
}

function badgeClass(path, value, broken) {
  if (broken.some((c) => c.startsWith(path))) return 'fail';
  if (value === false) return 'fail';
  return 'pass';
}

function drawCells() {
  const g = state.generation;
  for (const [n, cell] of state.cells) {
    const member = g && g.members.find((m) => m.number === n);
    cell.style.visibility = member ? 'visible' : 'hidden';
    cell.classList.toggle('selected', state.selected.includes(n));
    cell.querySelector('.mark').textContent = state.marks.has(n) ? MARK_TEXT[state.marks.get(n)] : '';
    const badges = cell.querySelector('.badges');
    badges.textContent = '';
    cell.dataset.verdict = '';
    if (!member) continue;
    cell.dataset.variant = member.id;
    if (!member.verdict) { badges.append(el('span', { class: 'badge' }, 'checking…')); continue; }
    const v = member.verdict;
    cell.dataset.verdict = v.ok ? 'ok' : 'broken';
    if (v.error) { badges.append(el('span', { class: 'badge fail', title: v.error }, 'fails')); continue; }
    for (const [path, { value, unit }] of Object.entries(v.values)) {
      const short = path.split('.').pop().replace(/_/g, ' ');
      badges.append(el('span', { class: `badge ${badgeClass(path, value, v.broken)}`, title: `${path} = ${fmt(value, unit)}`, 'data-path': path },
        typeof value === 'boolean' ? short : `${short} ${fmt(value, unit)}`));
    }
  }
  const sel = document.getElementById('selected');
  sel.textContent = state.selected.length ? state.selected.map((n) => `${g.number}.${n}`).join(', ') : 'none';
  drawWeights();
}

function drawWeights() {
  const box = document.getElementById('weights');
  box.textContent = '';
  if (document.getElementById('mate-mode').value !== 'average' || state.selected.length < 2) return;
  for (const n of state.selected) {
    const input = el('input', { type: 'range', min: 0, max: 1, step: 0.05, value: 1, 'data-number': n, 'aria-label': `weight of ${n}` });
    box.append(el('label', { style: 'display:flex; gap:4px' }, `${state.generation.number}.${n}`, input));
  }
}

async function checkVerdicts(number) {
  try {
    const { generation } = await api('POST', `/api/evolution/sessions/${state.session.id}/check`, { generation: number });
    if (state.generation && state.generation.number === number) { state.generation = generation; drawCells(); }
    document.body.dataset.checked = String(number);
  } catch (e) { message(`verdicts: ${e.message}`, 'error'); }
}

function select(n, add) {
  if (!state.generation || !state.generation.members.some((m) => m.number === n)) return;
  if (add) {
    const i = state.selected.indexOf(n);
    if (i >= 0) state.selected.splice(i, 1); else state.selected.push(n);
  } else state.selected = state.selected.length === 1 && state.selected[0] === n ? [] : [n];
  state.focus = n;
  drawCells();
}

function mark(m) {
  const n = state.focus;
  if (n === null || n === 0) { message('mark a variant (1–8): click it first', 'info'); return; }
  if (state.marks.get(n) === m) state.marks.delete(n); else state.marks.set(n, m);
  drawCells();
}

// -- operations ------------------------------------------------------------------------------------------------
async function operate(op, body) {
  if (!state.session) { message('start a session first', 'info'); return; }
  if (state.busy) return;
  state.busy = true;
  const clicked = performance.now();
  try {
    const r = await api('POST', `/api/evolution/sessions/${state.session.id}/${op}`, { rate: Number(document.getElementById('rate').value), ...body });
    if (op === 'commit') {
      message(`committed ${r.variant.id} as revision ${r.revision}`, 'ok');
      document.body.dataset.committed = String(r.revision);
      return;
    }
    await show(r.generation, { clicked, operated: performance.now() });
  } catch (e) {
    message(e.field ? `${e.message}` : e.message, 'error');
  } finally { state.busy = false; }
}

const ops = {
  mutate: () => operate('mutate', {}),
  steer: () => {
    const ranks = [...state.marks].map(([number, m]) => ({ number, mark: m }));
    if (!ranks.length) { message('mark variants with + ++ − −− first', 'info'); return; }
    return operate('steer', { ranks });
  },
  mate: () => {
    const g = state.generation;
    if (state.selected.length < 2) { message('shift-click two or more variants to mate', 'info'); return; }
    const mode = document.getElementById('mate-mode').value;
    const weights = mode === 'average' ? state.selected.map((n) => Number(document.querySelector(`#weights input[data-number="${n}"]`)?.value ?? 1)) : [];
    return operate('mate', { parents: state.selected.map((n) => `${g.number}.${n}`), mode, weights, rate: undefined });
  },
  undo: () => operate('undo', {}),
  commit: () => {
    if (state.selected.length !== 1) { message('select one variant to commit', 'info'); return; }
    return operate('commit', { variant: `${state.generation.number}.${state.selected[0]}` });
  },
};

// -- export: the selected variant as a file (STEP, STL or GLB; printable at a scale), downloaded ------------------
async function exportVariant(format) {
  if (!state.session || !state.generation) { message('start a session first', 'info'); return; }
  if (state.selected.length !== 1) { message('select one variant to export', 'info'); return; }
  const variant = `${state.generation.number}.${state.selected[0]}`;
  const scale = document.getElementById('export-scale').value;
  const body = { variant, format };
  if (format !== 'step') {
    body.printable = document.getElementById('export-printable').checked || scale !== '';
    if (scale) body.scale = scale;
  }
  try {
    const r = await api('POST', `/api/evolution/sessions/${state.session.id}/export`, body);  // the file: not JSON
    const file = await r.blob();
    const name = (r.headers.get('content-disposition') || '').match(/filename="([^"]+)"/)?.[1] || `variant.${format}`;
    const url = URL.createObjectURL(file);
    const a = el('a', { href: url, download: name });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60_000);
    message(`exported ${variant} as ${name} (${(file.size / 1024).toFixed(0)} KiB)`, 'ok');
    document.body.dataset.exported = name;
  } catch (e) {
    message(e.message, 'error');
  }
}

async function start() {
  try {
    const r = await api('POST', '/api/evolution/sessions', { rate: Number(document.getElementById('rate').value) });
    state.session = r.session;
    message(`session ${r.session.id} (seed ${r.session.seed}) over ${r.session.genes.length} genes`, 'ok');
    await show(r.generation, { clicked: performance.now() });
  } catch (e) { message(e.message, 'error'); }
}

// -- lineage ---------------------------------------------------------------------------------------------------
let thumbRenderer = null;
async function thumbnail(g) {
  if (state.thumbs.has(g)) return state.thumbs.get(g);
  const promise = (async () => {
    const buffer = await bytes(`/api/evolution/sessions/${state.session.id}/generations/${g}/meshes?members=0`);
    const n = new DataView(buffer).getUint32(0, true);
    const object = await parseGLB(buffer.slice(4 + n));
    if (!thumbRenderer) { thumbRenderer = makeRenderer(document.createElement('canvas')); thumbRenderer.setPixelRatio(1); thumbRenderer.setSize(128, 88, false); }
    const scene = makeScene(object);
    scene.background = background;
    const cam = camera.clone();
    const fit = bounds(object);
    const d = fit.radius / Math.sin((cam.fov * Math.PI) / 360);
    cam.aspect = 128 / 88; cam.position.set(fit.center.x + d * 0.48, fit.center.y + d * 0.25, fit.center.z + d * 0.84);
    cam.lookAt(fit.center); cam.updateProjectionMatrix();
    thumbRenderer.render(scene, cam);
    return thumbRenderer.domElement.toDataURL('image/png');
  })();
  state.thumbs.set(g, promise);
  return promise;
}

async function loadLineage() {
  if (!state.session) return;
  const { head, generations } = await api('GET', `/api/evolution/sessions/${state.session.id}/lineage`);
  const children = new Map();
  for (const g of generations) {
    const p = g.parent ?? -1;
    if (!children.has(p)) children.set(p, []);
    children.get(p).push(g);
  }
  const box = document.getElementById('lineage');
  box.textContent = '';
  const walk = (parent, depth) => {
    for (const g of children.get(parent) || []) {
      const img = el('img', { alt: `generation ${g.number}` });
      const node = el('div', { class: `lnode${g.number === head ? ' head' : ''}`, style: `margin-left:${depth * 12}px`, 'data-generation': g.number,
        title: 'click to branch from here', onclick: () => operate('undo', { generation: g.number }) }, img, `${g.number} · ${g.operator}`);
      box.append(node);
      thumbnail(g.number).then((url) => { img.src = url; }).catch(() => {});
      walk(g.number, depth + 1);
    }
  };
  walk(-1, 0);
}

// -- wiring ----------------------------------------------------------------------------------------------------
function wire() {
  document.getElementById('start').addEventListener('click', start);
  for (const op of Object.keys(ops)) document.getElementById(op).addEventListener('click', () => ops[op]());
  document.getElementById('mate-mode').addEventListener('change', drawWeights);
  for (const b of document.querySelectorAll('#export-bar [data-format]')) b.addEventListener('click', () => exportVariant(b.dataset.format));
  document.getElementById('rate').addEventListener('input', (e) => { document.getElementById('rate-value').textContent = Number(e.target.value).toFixed(1); });
  let drag = null;
  const grid = document.getElementById('grid');
  grid.addEventListener('pointerdown', (e) => { drag = { x: e.clientX, y: e.clientY, yaw: state.yaw, pitch: state.pitch, moved: false }; });
  window.addEventListener('pointermove', (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x; const dy = e.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 4) { drag.moved = true; state.spin = false; }
    state.yaw = drag.yaw - dx * 0.01; state.pitch = Math.max(-1.4, Math.min(1.4, drag.pitch + dy * 0.01));
  });
  window.addEventListener('pointerup', () => { drag = null; });
  window.addEventListener('keydown', (e) => {
    if (e.target.tagName === 'INPUT' || e.target.tagName === 'SELECT') return;
    const k = e.key;
    if (/^[0-8]$/.test(k)) select(Number(k), e.shiftKey);
    else if (k === '+') mark('+');
    else if (k === '=') mark('++');
    else if (k === '-') mark('-');
    else if (k === '_') mark('--');
    else if (k === 'Enter') ops.steer();
    else if (k === 'm') ops.mutate();
    else if (k === 'a') ops.mate();
    else if (k === 'u') ops.undo();
    else if (k === 'c') ops.commit();
    else if (k === ' ') state.spin = !state.spin;
    else if (k === 'Escape') { state.selected = []; state.marks.clear(); drawCells(); }
    else return;
    e.preventDefault();
  });
}

async function main() {
  buildGrid();
  wire();
  requestAnimationFrame(frame);
  const project = await api('GET', '/api/project');
  document.getElementById('project-name').textContent = `Loom · ${project.name}`;
  const status = await api('GET', '/api/evolution');
  liveEvents({ revision: (r) => { document.body.dataset.headRevision = r.revision; } });
  if (!status.available) {
    message(`evolution: ${status.message}`, 'error');
    document.getElementById('start').disabled = true;
    document.body.dataset.ready = 'unavailable';
    return;
  }
  if (status.sessions.length) {
    const last = status.sessions[status.sessions.length - 1];
    const r = await api('GET', `/api/evolution/sessions/${last.id}`);
    state.session = r.session;
    await show(r.generation);
  }
  document.body.dataset.ready = '1';
}

main().catch((e) => message(e.message, 'error'));
