// The project page: the model graph live, parameters with units, set with a dry run first, log, diff, revert.
import { api, el, fmt, liveEvents, message } from './common.js';

const state = { project: null, values: {}, revision: null, pending: null, nodes: {}, edges: [] };
const SVG = 'http://www.w3.org/2000/svg';

function svg(tag, attrs = {}) {
  const n = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, v);
  return n;
}

function modelOf(path) { return path.split('.')[0]; }

// Columns by the longest chain of connections leading to each model (back edges of loops ignored).
function layout(project) {
  const names = Object.keys(project.models);
  const preds = Object.fromEntries(names.map((n) => [n, new Set()]));
  const edges = new Set();
  for (const c of project.connections) {
    const t = modelOf(c.target);
    for (const s of c.sources) {
      const m = modelOf(s);
      if (m !== t) { preds[t].add(m); edges.add(`${m}>${t}`); }
    }
  }
  const depth = {};
  const visiting = new Set();
  const walk = (n) => {
    if (n in depth) return depth[n];
    if (visiting.has(n)) return 0;
    visiting.add(n);
    let d = 0;
    for (const p of preds[n]) d = Math.max(d, walk(p) + 1);
    visiting.delete(n);
    depth[n] = d;
    return d;
  };
  names.forEach(walk);
  const columns = [];
  for (const n of names) (columns[depth[n]] ||= []).push(n);
  return { columns, edges: [...edges].map((e) => e.split('>')) };
}

function drawGraph() {
  const box = document.getElementById('graph-svg');
  box.textContent = '';
  const { columns, edges } = layout(state.project);
  const W = box.clientWidth || 700; const H = box.clientHeight || 260;
  const root = svg('svg', { viewBox: `0 0 ${W} ${H}`, role: 'img', 'aria-label': 'model graph' });
  const defs = svg('defs');
  const marker = svg('marker', { id: 'arrow', viewBox: '0 0 10 10', refX: 10, refY: 5, markerWidth: 7, markerHeight: 7, orient: 'auto' });
  marker.append(svg('path', { d: 'M0,0 L10,5 L0,10 z', fill: '#9aa4b3' }));
  defs.append(marker); root.append(defs);
  const pos = {};
  const colW = W / columns.length;
  columns.forEach((col, i) => col.forEach((n, j) => {
    pos[n] = { x: colW * (i + 0.5), y: (H / col.length) * (j + 0.5) };
  }));
  const bw = Math.min(150, colW * 0.7); const bh = 46;
  state.edges = [];
  for (const [a, b] of edges) {
    const p = pos[a]; const q = pos[b];
    const x1 = p.x + bw / 2; const x2 = q.x - bw / 2;
    const path = svg('path', { class: 'edge', d: `M${x1},${p.y} C${(x1 + x2) / 2},${p.y} ${(x1 + x2) / 2},${q.y} ${x2},${q.y}` });
    path.dataset.from = a; path.dataset.to = b;
    root.append(path); state.edges.push(path);
  }
  state.nodes = {};
  for (const [n, p] of Object.entries(pos)) {
    const g = svg('g', { class: 'node', transform: `translate(${p.x - bw / 2},${p.y - bh / 2})`, 'data-model': n, tabindex: 0 });
    g.append(svg('rect', { width: bw, height: bh }));
    const t = svg('text', { x: bw / 2, y: 17 }); t.textContent = n; g.append(t);
    const s = svg('text', { x: bw / 2, y: 34, class: 'sub' }); s.textContent = `v${state.project.models[n].version}`; g.append(s);
    g.addEventListener('mousemove', (e) => showTip(e, n));
    g.addEventListener('mouseleave', hideTip);
    root.append(g);
    state.nodes[n] = { g, sub: s };
  }
  box.append(root);
}

function showTip(e, model) {
  const tip = document.getElementById('tip');
  const node = state.nodes[model];
  const lines = [`${model}${node.error ? `\nFAILED: ${node.error}` : ''}`];
  for (const p of state.project.models[model].parameters) {
    const v = state.values[p.path];
    if (!v || p.type === 'blob') continue;
    lines.push(`${p.role === 'output' ? '→' : '←'} ${p.name} = ${fmt(v.value, v.unit)}`);
  }
  tip.textContent = lines.join('\n');
  tip.style.display = 'block';
  tip.style.left = `${Math.min(e.clientX + 14, window.innerWidth - 470)}px`;
  tip.style.top = `${e.clientY + 12}px`;
}
function hideTip() { document.getElementById('tip').style.display = 'none'; }

function setNode(model, cls, text) {
  const node = state.nodes[model];
  if (!node) return;
  node.g.classList.remove('running', 'done', 'failed', 'skipped');
  if (cls) node.g.classList.add(cls);
  if (text !== undefined) node.sub.textContent = text;
}

// -- live propagations ----------------------------------------------------------------------------------------------
function onPropagation(e) {
  const label = document.getElementById('prop-state');
  if (e.kind === 'begin') {
    for (const n of Object.keys(state.nodes)) { setNode(n, 'skipped', `v${state.project.models[n].version}`); state.nodes[n].error = ''; }
    label.textContent = `— ${e.dry_run ? 'dry run' : 'propagating'} ${e.paths.join(', ')}`;
  } else if (e.kind === 'started') {
    setNode(e.model, 'running', e.iteration ? `running (sweep ${e.iteration})` : 'running…');
    for (const p of state.edges) p.classList.toggle('hot', p.dataset.to === e.model);
  } else if (e.kind === 'finished') {
    setNode(e.model, 'done', `${(e.seconds * 1000).toFixed(0)} ms · ${e.changed.length} changed`);
    for (const c of e.changed) state.values[c.path] = { value: c.value, unit: c.unit };
  } else if (e.kind === 'loop') {
    label.textContent = `— loop ${e.models.join(' ⇄ ')}: iteration ${e.iteration}, residual ${e.residual.toExponential(2)}`;
  } else if (e.kind === 'committed') {
    for (const p of state.edges) p.classList.remove('hot');
    label.textContent = e.dry_run ? `— dry run against revision ${e.revision}: ${e.changes.length} changes`
      : `— committed revision ${e.revision} in ${(e.seconds * 1000).toFixed(0)} ms`;
  } else if (e.kind === 'failed') {
    for (const p of state.edges) p.classList.remove('hot');
    if (e.model && state.nodes[e.model]) { setNode(e.model, 'failed', 'failed'); state.nodes[e.model].error = e.message; }
    label.textContent = `— failed: ${e.message}`;
  }
}

// A revision committed elsewhere (the CLI, evolution): its models replayed from the journal's timings.
function onRevision(r) {
  document.body.dataset.headRevision = r.revision;
  if (state.revision === null || r.revision > state.revision) {
    if (!state.animatingOwn) {
      const order = Object.keys(r.timings).sort((a, b) => (r.starts[a] || 0) - (r.starts[b] || 0));
      order.forEach((m, i) => setTimeout(() => setNode(m, 'done', `${(r.timings[m] * 1000).toFixed(0)} ms`), 120 * i));
      document.getElementById('prop-state').textContent = `— revision ${r.revision} by ${r.author}`;
    }
    loadValues();
    loadLog();
  }
}

// -- values, parameters ---------------------------------------------------------------------------------------------
async function loadValues() {
  const v = await api('GET', '/api/values');
  state.values = v.values; state.revision = v.revision;
  document.getElementById('values-revision').textContent = v.revision;
  document.body.dataset.revision = v.revision;
  drawParams();
}

function drawParams() {
  const model = document.getElementById('param-model').value;
  const body = document.querySelector('#params tbody');
  body.textContent = '';
  for (const p of state.project.models[model].parameters) {
    const v = state.values[p.path];
    const bounds = p.choices.length ? p.choices.join(' | ') : (p.minimum !== null || p.maximum !== null)
      ? `[${p.minimum ?? ''}, ${p.maximum ?? ''}]` : '';
    body.append(el('tr', { 'data-path': p.path },
      el('td', { title: p.description }, p.name), el('td', {}, p.role),
      el('td', { class: 'value' }, v ? fmt(v.value) : '—'), el('td', {}, p.unit), el('td', {}, bounds)));
  }
}

// -- set: dry run, then commit ----------------------------------------------------------------------------------
function changesTable(changes) {
  if (!changes.length) return el('p', { class: 'sub' }, 'nothing changes');
  const t = el('table', {}, el('tr', {}, el('th', {}, 'parameter'), el('th', {}, 'old'), el('th', {}, 'new'), el('th', {}, 'unit')));
  for (const c of changes) {
    if (typeof c.new === 'object' && c.new && c.new.blob) continue;
    t.append(el('tr', { 'data-path': c.path }, el('td', {}, c.path), el('td', {}, fmt(c.old)), el('td', { class: 'new' }, fmt(c.new)), el('td', {}, c.unit)));
  }
  return t;
}

async function dryRun(ev) {
  ev.preventDefault();
  const path = document.getElementById('set-path').value;
  const value = document.getElementById('set-value').value.trim();
  const out = document.getElementById('dry-result');
  const commit = document.getElementById('commit');
  commit.disabled = true; state.pending = null;
  out.textContent = 'dry run…';
  try {
    const r = await api('POST', '/api/propagate', { changes: { [path]: value }, dry_run: true });
    out.textContent = '';
    out.append(el('p', { class: 'sub' }, `dry run against revision ${r.revision}: ${r.changes.length} values would change`), changesTable(r.changes));
    state.pending = { path, value, base: r.revision };
    commit.disabled = r.changes.length === 0;
  } catch (e) {
    out.textContent = '';
    out.append(el('p', { class: 'fail', role: 'alert' }, e.message));
  }
}

async function commit() {
  const p = state.pending;
  if (!p) return;
  const out = document.getElementById('dry-result');
  state.animatingOwn = true;
  try {
    const r = await api('POST', '/api/propagate', { changes: { [p.path]: p.value }, base_revision: p.base });
    out.textContent = '';
    out.append(el('p', { class: 'pass', id: 'committed' }, `committed revision ${r.revision}`), changesTable(r.changes));
    message(`revision ${r.revision}: ${p.path} = ${p.value}`, 'ok');
    await loadValues(); await loadLog();
  } catch (e) {
    out.append(el('p', { class: 'fail', role: 'alert' }, e.message));
    message(e.message, 'error');
  } finally {
    state.animatingOwn = false;
    document.getElementById('commit').disabled = true;
    state.pending = null;
  }
}

// -- log, diff, revert ------------------------------------------------------------------------------------------
async function loadLog() {
  const { revisions } = await api('GET', '/api/log?limit=50');
  const body = document.querySelector('#log tbody');
  body.textContent = '';
  for (const r of revisions) {
    const set = Object.entries(r.change_set).map(([p, v]) => `${p}=${r.typed[p] || fmt(v)}`).join(', ');
    body.append(el('tr', { 'data-revision': r.revision }, el('td', {}, r.revision), el('td', {}, r.author),
      el('td', { title: r.message }, set || r.message), el('td', {}, r.change_count),
      el('td', {}, el('button', { onclick: () => revert(r.revision), title: `restore the free inputs of revision ${r.revision}` }, 'revert'))));
  }
}

async function revert(revision) {
  if (!window.confirm(`Restore the free inputs of revision ${revision}, as a new revision?`)) return;
  try {
    const r = await api('POST', '/api/revert', { revision });
    message(r.revision ? `reverted to ${revision} as revision ${r.revision.revision}` : `the head already has revision ${revision}'s inputs`, 'ok');
    await loadValues(); await loadLog();
  } catch (e) { message(e.message, 'error'); }
}

async function diff() {
  const a = document.getElementById('diff-from').value.trim();
  const b = document.getElementById('diff-to').value.trim();
  const out = document.getElementById('diff-result');
  try {
    const r = await api('GET', `/api/diff?from=${encodeURIComponent(a)}${b ? `&to=${encodeURIComponent(b)}` : ''}`);
    out.textContent = '';
    out.append(el('p', { class: 'sub' }, `revision ${r.from} → ${r.to ?? 'head'}: ${r.changes.length} values differ`), changesTable(r.changes));
  } catch (e) { out.textContent = ''; out.append(el('p', { class: 'fail', role: 'alert' }, e.message)); }
}

async function main() {
  state.project = await api('GET', '/api/project');
  document.getElementById('project-name').textContent = `Loom · ${state.project.name}`;
  const models = document.getElementById('param-model');
  for (const m of Object.keys(state.project.models)) models.append(el('option', { value: m }, m));
  models.addEventListener('change', drawParams);
  const paths = document.getElementById('set-path');
  for (const [m, info] of Object.entries(state.project.models)) {
    for (const p of info.parameters) if (p.role === 'input' && p.type !== 'blob') paths.append(el('option', { value: p.path, 'data-unit': p.unit }, p.path));
  }
  const showUnit = () => { document.getElementById('set-unit').textContent = paths.selectedOptions[0]?.dataset.unit || ''; };
  paths.addEventListener('change', showUnit); showUnit();
  document.getElementById('set-form').addEventListener('submit', dryRun);
  document.getElementById('commit').addEventListener('click', commit);
  document.getElementById('diff-go').addEventListener('click', diff);
  drawGraph();
  window.addEventListener('resize', drawGraph);
  await loadValues();
  await loadLog();
  liveEvents({ propagation: onPropagation, revision: onRevision });
  document.body.dataset.ready = '1';
}

main().catch((e) => message(e.message, 'error'));
