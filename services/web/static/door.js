// The door in 3-D: orbit, standard views, the glass subsystem in place, an overlay of two revisions in the side
// view, a section plane, zebra stripes.
import { api, bytes, el, liveEvents, message } from './common.js';
import { THREE, OrbitControls, bounds, eachMesh, lights, makeRenderer, parseGLB, parseSTL, view, zebraMaterial } from './viewer.js';

const canvas = document.getElementById('door-canvas');
const renderer = makeRenderer(canvas);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xdfe3e9);
lights(scene);
const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
const controls = new OrbitControls(camera, canvas);
controls.enableDamping = true;
const zebra = zebraMaterial();
const section = new THREE.Plane(new THREE.Vector3(0, 0, -1), 0);
const glassMaterial = new THREE.MeshStandardMaterial({ color: 0x6fa8dc, transparent: true, opacity: 0.55, side: THREE.DoubleSide, roughness: 0.1, metalness: 0 });
const overlayMaterial = new THREE.MeshStandardMaterial({ color: 0xff8c1a, transparent: true, opacity: 0.45, side: THREE.DoubleSide, depthWrite: false });
const state = { door: null, glass: null, overlay: null, originals: new Map(), project: null, viewName: 'side' };

function resize() {
  const box = document.getElementById('door-view');
  const w = box.clientWidth; const h = box.clientHeight;
  renderer.setSize(w, h, false);
  camera.aspect = w / h; camera.updateProjectionMatrix();
}

function frame() {
  controls.update();
  renderer.render(scene, camera);
  requestAnimationFrame(frame);
}

const xrays = new Map();
function xrayOf(material) {
  if (!xrays.has(material)) {
    const see = material.clone();
    Object.assign(see, { transparent: true, opacity: 0.3, depthWrite: false });
    xrays.set(material, see);
  }
  return xrays.get(material);
}

function clipping() { return document.getElementById('section').checked ? [section] : []; }

function applyMaterials() {
  const useZebra = document.getElementById('zebra').checked;
  const xray = document.getElementById('xray').checked;
  const planes = clipping();
  if (state.door) eachMesh(state.door, (m) => {
    m.material = useZebra ? zebra : xray ? xrayOf(state.originals.get(m)) : state.originals.get(m);
    m.material.clippingPlanes = planes;
    m.material.needsUpdate = true;
  });
  zebra.clippingPlanes = planes;
  for (const extra of [state.glass, state.overlay]) if (extra) eachMesh(extra, (m) => { m.material.clippingPlanes = planes; m.material.needsUpdate = true; });
  if (state.glass) state.glass.visible = document.getElementById('glass').checked;
}

function placeSection() {
  if (!state.door) return;
  const { box } = bounds(state.door);
  const axis = document.getElementById('section-axis').value;
  const t = Number(document.getElementById('section-at').value);
  const normal = { x: new THREE.Vector3(-1, 0, 0), y: new THREE.Vector3(0, -1, 0), z: new THREE.Vector3(0, 0, -1) }[axis];
  const at = box.min[axis] + t * (box.max[axis] - box.min[axis]);
  section.set(normal, at);
  applyMaterials();
}

async function loadDoor(revision) {
  const q = revision ? `&revision=${revision}` : '';
  const door = await parseGLB(await bytes(`/api/blob?path=form.mesh_glb${q}`));
  door.name = 'door';
  if (state.door) scene.remove(state.door);
  state.door = door; state.originals = new Map();
  eachMesh(door, (m) => state.originals.set(m, m.material));
  scene.add(door);
  await loadGlass(revision);
  applyMaterials();
  placeSection();
  document.body.dataset.doorRevision = revision || 'head';
}

// The glass subsystem: a GLB of its own if the glass model has one, else its STL (Z-up, as CAD writes it).
async function loadGlass(revision) {
  const note = document.getElementById('glass-note');
  if (state.glass) { scene.remove(state.glass); state.glass = null; }
  const params = state.project.models.glass ? state.project.models.glass.parameters : [];
  const glb = params.find((p) => p.type === 'blob' && p.media_type === 'model/gltf-binary');
  const stl = params.find((p) => p.type === 'blob' && /stl/.test(p.media_type));
  const q = revision ? `&revision=${revision}` : '';
  try {
    if (glb) {
      state.glass = await parseGLB(await bytes(`/api/blob?path=glass.${glb.name}${q}`));
      note.textContent = `glass.${glb.name} (glTF), in place.`;
    } else if (stl) {
      state.glass = parseSTL(await bytes(`/api/blob?path=glass.${stl.name}${q}`), glassMaterial);
      note.textContent = `The glass model writes no GLB: shown from glass.${stl.name} (STL; STEP: glass.glass_step).`;
    } else { note.textContent = 'The project has no glass model with a mesh.'; return; }
    state.glass.name = 'glass';
    scene.add(state.glass);
  } catch (e) { note.textContent = `glass: ${e.message}`; }
}

async function setOverlay(revision) {
  if (state.overlay) { scene.remove(state.overlay); state.overlay = null; }
  if (!revision) { document.body.dataset.overlay = ''; return; }
  const other = await parseGLB(await bytes(`/api/blob?path=form.mesh_glb&revision=${revision}`));
  eachMesh(other, (m) => { m.material = overlayMaterial; m.renderOrder = 2; });
  state.overlay = other; other.name = 'overlay';
  scene.add(other);
  setView('side');
  applyMaterials();
  document.body.dataset.overlay = revision;
}

function setView(name) { state.viewName = name; if (state.door) view(camera, controls, state.door, name); }

async function loadRevisions() {
  const { revisions } = await api('GET', '/api/log?limit=200');
  for (const id of ['rev-a', 'rev-b']) {
    const sel = document.getElementById(id);
    const keep = sel.value;
    sel.querySelectorAll('option[data-rev]').forEach((o) => o.remove());
    for (const r of revisions) sel.append(el('option', { value: r.revision, 'data-rev': '1' }, `revision ${r.revision} (${r.author})`));
    if (keep) sel.value = keep;
  }
}

async function main() {
  state.project = await api('GET', '/api/project');
  document.getElementById('project-name').textContent = `Loom · ${state.project.name}`;
  document.getElementById('rev-a').append(el('option', { value: '' }, 'head'));
  await loadRevisions();
  resize();
  window.addEventListener('resize', resize);
  await loadDoor(null);
  setView('side');
  frame();
  document.querySelectorAll('[data-view]').forEach((b) => b.addEventListener('click', () => setView(b.dataset.view)));
  for (const id of ['zebra', 'glass', 'xray']) document.getElementById(id).addEventListener('change', applyMaterials);
  for (const id of ['section', 'section-axis', 'section-at']) document.getElementById(id).addEventListener('input', placeSection);
  document.getElementById('rev-a').addEventListener('change', (e) => loadDoor(e.target.value || null).catch((x) => message(x.message, 'error')));
  document.getElementById('rev-b').addEventListener('change', (e) => setOverlay(e.target.value || null).catch((x) => message(x.message, 'error')));
  window.addEventListener('keydown', (e) => {
    if (e.target.tagName === 'INPUT' || e.target.tagName === 'SELECT') return;
    const keys = { s: () => setView('side'), f: () => setView('front'), t: () => setView('top'),
      z: () => { const c = document.getElementById('zebra'); c.checked = !c.checked; applyMaterials(); },
      x: () => { const c = document.getElementById('section'); c.checked = !c.checked; placeSection(); } };
    if (keys[e.key]) { keys[e.key](); e.preventDefault(); }
  });
  liveEvents({ revision: async () => { await loadRevisions(); if (!document.getElementById('rev-a').value) await loadDoor(null); } });
  document.body.dataset.ready = '1';
}

main().catch((e) => message(e.message, 'error'));
