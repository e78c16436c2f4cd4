// Shared by the three pages: the API with the page's CSRF token, live events (SSE), formatting, messages.
export const csrf = document.querySelector('meta[name="loom-csrf"]').content;

export class ApiError extends Error {
  constructor(error, status) {
    super(error.message || `HTTP ${status}`);
    this.field = error.field || '';
    this.code = error.code || '';
    this.status = status;
  }
}

export async function api(method, url, body) {
  const init = { method, headers: { Accept: 'application/json' } };
  if (method !== 'GET') {
    init.headers['Content-Type'] = 'application/json';
    init.headers['X-Loom-CSRF'] = csrf;
    init.body = JSON.stringify(body || {});
  }
  const r = await fetch(url, init);
  const ct = r.headers.get('content-type') || '';
  if (!ct.startsWith('application/json')) {
    if (!r.ok) throw new ApiError({ message: `HTTP ${r.status}` }, r.status);
    return r;
  }
  const data = await r.json();
  if (!r.ok) throw new ApiError(data.error || {}, r.status);
  return data;
}

export async function bytes(url) {
  const r = await fetch(url);
  if (!r.ok) {
    let message = `HTTP ${r.status}`;
    try { message = (await r.json()).error.message; } catch (e) { /* not JSON */ }
    throw new ApiError({ message }, r.status);
  }
  return r.arrayBuffer();
}

export function liveEvents(handlers) {
  const source = new EventSource('/api/events');
  for (const [kind, fn] of Object.entries(handlers)) {
    source.addEventListener(kind, (e) => fn(JSON.parse(e.data)));
  }
  source.onopen = () => setStatus('live', 'ok');
  source.onerror = () => setStatus('reconnecting…', 'warn');
  return source;
}

export function setStatus(text, kind) {
  const el = document.getElementById('live');
  if (el) { el.textContent = text; el.className = `live ${kind}`; }
}

export function fmt(value, unit) {
  let text;
  if (value === null || value === undefined) text = '—';
  else if (typeof value === 'number') text = Number.isInteger(value) ? String(value) : Number(value.toPrecision(6)).toString();
  else if (typeof value === 'boolean') text = value ? 'true' : 'false';
  else if (Array.isArray(value)) text = `[${value.flat(Infinity).length} numbers]`;
  else if (typeof value === 'object' && value.blob) text = `${value.blob}, ${(value.size / 1024).toFixed(1)} KiB`;
  else text = String(value);
  return unit && typeof value === 'number' ? `${text} ${unit}` : text;
}

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'class') node.className = v;
    else if (k.startsWith('on')) node.addEventListener(k.slice(2), v);
    else if (k === 'dataset') Object.assign(node.dataset, v);
    else node.setAttribute(k, v);
  }
  for (const c of children) node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return node;
}

export function message(text, kind = 'info') {
  const box = document.getElementById('messages');
  if (!box) return;
  const item = el('div', { class: `msg ${kind}`, role: kind === 'error' ? 'alert' : 'status' }, text);
  box.prepend(item);
  while (box.children.length > 6) box.lastChild.remove();
  if (kind !== 'error') setTimeout(() => item.remove(), 6000);
  else item.addEventListener('click', () => item.remove());
}
