// The REST client: every request carries `Authorization: Bearer` when a token is set, and
// every error comes back as an ApiError holding the server's RFC 9457 problem (status,
// detail, and for a 422 the broken rules by field).
//
// Two facts about every request are told to whoever listens, so the page can say them in
// one place whatever view made the request: whether the server answered at all
// (`onReachable`), and whether it refused the token it was sent (`onRefused`).

const TOKEN_KEY = 'pendulab.token';

/** The token of this tab (sessionStorage: gone when the tab closes, never in a URL). */
export function token() {
  return sessionStorage.getItem(TOKEN_KEY) || '';
}

export function setToken(t) {
  if (t) sessionStorage.setItem(TOKEN_KEY, t);
  else sessionStorage.removeItem(TOKEN_KEY);
}

const reachableListeners = new Set();
const refusedListeners = new Set();
let lastAnswerMs = 0;

/** `fn(true)` after any answer from the server, `fn(false, message)` when a request could
 *  not reach it; returns the unsubscriber. */
export function onReachable(fn) {
  reachableListeners.add(fn);
  return () => reachableListeners.delete(fn);
}

/** `fn(detail)` when the server answers 401 to a request that carried a token (unknown,
 *  revoked or expired); returns the unsubscriber. */
export function onRefused(fn) {
  refusedListeners.add(fn);
  return () => refusedListeners.delete(fn);
}

/** When the server last answered (ms since the epoch; 0: never). */
export function lastAnswerAt() {
  return lastAnswerMs;
}

function tell(listeners, ...args) {
  for (const fn of listeners) {
    try { fn(...args); } catch (e) { console.error(e); }
  }
}

/** A failed request: `status`, `problem` (the server's document, when it sent one). */
export class ApiError extends Error {
  constructor(status, problem, fallback) {
    super((problem && (problem.detail || problem.title)) || fallback || `HTTP ${status}`);
    this.status = status;
    this.problem = problem || null;
  }

  /** The broken rules `[{field, message}]` of a validation problem. */
  get fieldErrors() {
    return (this.problem && Array.isArray(this.problem.errors)) ? this.problem.errors : [];
  }
}

function headers(extra) {
  const h = { Accept: 'application/json, application/problem+json', ...extra };
  const t = token();
  if (t) h.Authorization = `Bearer ${t}`;
  return h;
}

/** `fetch` with the token; resolves to the Response, throws ApiError on a non-2xx. */
export async function raw(method, path, { body, contentType, accept } = {}) {
  const init = { method, headers: headers(accept ? { Accept: accept } : {}), cache: 'no-store' };
  if (body !== undefined) {
    init.headers['Content-Type'] = contentType || 'application/json';
    init.body = typeof body === 'string' ? body : JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(path, init);
  } catch (e) {
    const err = new ApiError(0, null, `the server cannot be reached (${e.message})`);
    tell(reachableListeners, false, err.message);
    throw err;
  }
  lastAnswerMs = Date.now();
  tell(reachableListeners, true);
  if (!resp.ok) {
    let problem = null;
    const ct = resp.headers.get('Content-Type') || '';
    if (ct.includes('json')) {
      try { problem = await resp.json(); } catch { /* a body that is not JSON: status only */ }
    }
    const err = new ApiError(resp.status, problem, `${method} ${path}: HTTP ${resp.status}`);
    if (resp.status === 401 && init.headers.Authorization) tell(refusedListeners, err.message);
    throw err;
  }
  return resp;
}

/** A JSON request; resolves to the parsed body (null for 204). */
export async function json(method, path, body, contentType) {
  const resp = await raw(method, path, { body, contentType });
  if (resp.status === 204) return null;
  return resp.json();
}

export const get = (path) => json('GET', path);
export const post = (path, body) => json('POST', path, body === undefined ? {} : body);
export const del = (path) => json('DELETE', path);
/** RFC 7396 merge patch. */
export const patch = (path, body) => json('PATCH', path, body, 'application/merge-patch+json');

/** The token this tab holds for another site `node` (sessionStorage, like this node's). */
export function siteToken(node) {
  return sessionStorage.getItem(`${TOKEN_KEY}@${node}`) || '';
}

export function setSiteToken(node, t) {
  if (t) sessionStorage.setItem(`${TOKEN_KEY}@${node}`, t);
  else sessionStorage.removeItem(`${TOKEN_KEY}@${node}`);
}

/**
 * A JSON request to another node's API at `base` (its advertised URL) with that node's
 * `token`: a CORS request (the page's CSP and the node's `--allowed-origins` both have to
 * admit it) carrying the token in its Authorization header only, never a cookie. Its
 * answers are that node's: they tell none of this node's listeners. Throws ApiError, with
 * status 0 when the node could not be reached or refused this page's origin.
 */
export async function remote(base, method, path, token, body) {
  const init = {
    method,
    mode: 'cors',
    credentials: 'omit',
    cache: 'no-store',
    headers: { Accept: 'application/json, application/problem+json', Authorization: `Bearer ${token}` },
  };
  if (body !== undefined) {
    init.headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(`${base}${path}`, init);
  } catch (e) {
    throw new ApiError(0, null, `${base} cannot be reached from this page, or does not admit its origin ${location.origin} (${e.message})`);
  }
  let doc = null;
  if ((resp.headers.get('Content-Type') || '').includes('json')) {
    try { doc = await resp.json(); } catch { /* a body that is not JSON: status only */ }
  }
  if (!resp.ok) throw new ApiError(resp.status, doc, `${method} ${path}: HTTP ${resp.status}`);
  return doc;
}

/**
 * Who the caller is: `{name, role, auth}`. A server without the auth routes (404) admits
 * everyone, so it reads as an admin without auth.
 */
export async function whoami() {
  try {
    return await get('/api/v1/whoami');
  } catch (e) {
    if (e.status === 404) return { name: 'anonymous', role: 'admin', auth: false };
    throw e;
  }
}

/** The server's liveness probe (no token needed): resolves when it answers. */
export async function health() {
  await raw('GET', '/healthz');
}

const RANK = { observer: 0, operator: 1, admin: 2 };

/** Whether `who` may do what `role` may. */
export function atLeast(who, role) {
  return who && (RANK[who.role] ?? -1) >= RANK[role];
}

/** Saves a response body as a file (downloads need the token, so no plain link). */
export async function download(path, filename) {
  const resp = await raw('GET', path, { accept: '*/*' });
  const blob = await resp.blob();
  const url = URL.createObjectURL(blob);
  const a = document.createElement('a');
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  // The click has started the download; the object URL can go after this task.
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

/** Path segment of an id (ids are server-made, but never trusted into a URL raw). */
export const seg = encodeURIComponent;
