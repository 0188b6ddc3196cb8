// The dashboard's entry: who the caller is (GET /api/v1/whoami decides what the page offers),
// the login form, the hash router, the e-stop that is always one key away, and what the
// page says when the server refuses its token or cannot be reached.
//
// Views: #/sessions · #/s/ID (configure and run) · #/s/ID/analysis · #/s/ID/runs[/RUN] ·
// #/devices · #/sites[/NODE/ID] (every node of the zenoh network; a remote session read-only).

import * as api from './api.js';
import * as schema from './schema.js';
import { h, mount } from './dom.js';
import { renderSessions } from './views/sessions.js';
import { renderSession } from './views/session.js';
import { renderDevices } from './views/devices.js';
import { renderSites } from './views/sites.js';

const main = document.getElementById('main');
const banner = document.getElementById('banner');
const estopBar = document.getElementById('estop-bar');
const estopBtn = document.getElementById('estop');
const estopTarget = document.getElementById('estop-target');
const offlineEl = document.getElementById('offline');

/** What every view gets. */
const ctx = {
  who: null,
  /** Operators and admins drive sessions; observers only watch. */
  canOperate: false,
  leave: [],
  /** Runs `fn` when the view is left (timers, sockets). */
  onLeave(fn) { this.leave.push(fn); },
  banner(msg, kind = 'error') {
    if (!msg) { banner.hidden = true; banner.textContent = ''; return; }
    banner.hidden = false;
    banner.className = `banner ${kind}`;
    banner.textContent = msg;
  },
  /** The session the e-stop acts on (null: every running session in the list). */
  estopSession: null,
  /** Sessions known to run (from the list view), for an e-stop with no session open. */
  running: [],
  setEstopTarget(id) {
    this.estopSession = id;
    estopTarget.textContent = id ? `session ${id.slice(0, 8)}` : 'all running';
  },
};

async function estop() {
  if (!ctx.canOperate) return;
  let ids = ctx.estopSession ? [ctx.estopSession] : ctx.running.slice();
  if (!ctx.estopSession) {
    try {
      const list = await api.get('/api/v1/sessions');
      ids = list.sessions.filter((s) => s.state === 'running' || s.state === 'paused').map((s) => s.id);
    } catch { /* the list failed: use the ids the page knows */ }
  }
  estopBtn.classList.add('fired');
  const results = await Promise.allSettled(ids.map((id) => api.post(`/api/v1/sessions/${api.seg(id)}/estop`)));
  const failed = results.filter((r) => r.status === 'rejected').map((r) => r.reason.message);
  ctx.banner(failed.length ? `E-stop: ${failed.join('; ')}` : `E-stop sent to ${ids.length} session(s).`, failed.length ? 'error' : 'info');
  setTimeout(() => estopBtn.classList.remove('fired'), 600);
  window.dispatchEvent(new CustomEvent('pendulab:estop'));
}

estopBtn.addEventListener('click', estop);
document.addEventListener('keydown', (e) => {
  // Ctrl+Shift+Space anywhere, even inside a field: an e-stop must not depend on focus.
  if (e.code === 'Space' && e.ctrlKey && e.shiftKey && !e.altKey && !e.metaKey) {
    e.preventDefault();
    estop();
  }
});

function renderWho() {
  const who = ctx.who;
  const el = document.getElementById('who');
  const logout = document.getElementById('logout');
  const tokenInput = document.getElementById('token');
  const auth = who && who.auth !== false;
  mount(el, who ? [h('span.name', who.name), ' ', h(`span.role.role-${who.role}`, who.role), auth ? null : h('span.noauth', ' (auth off)')] : '');
  // Logged in: only the way out is offered; a refused or missing token: the way in.
  const loggedIn = !!who && !!api.token();
  logout.hidden = !loggedIn;
  document.getElementById('login-fields').hidden = loggedIn;
  // With auth off there is nothing to log in with; a failed whoami keeps the form.
  document.getElementById('login').hidden = !!who && who.auth === false;
  tokenInput.value = '';
  document.body.dataset.role = who ? who.role : 'none';
  estopBar.hidden = !ctx.canOperate;
}

/** The token was refused (bad, revoked, expired): forget it and offer the login again,
 *  with the server's reason. */
function refused(detail) {
  api.setToken('');
  ctx.who = null;
  ctx.canOperate = false;
  renderWho();
  ctx.banner(`The server refused the token: ${detail}. Log in with a valid token.`);
}

async function identify() {
  const sent = !!api.token();
  try {
    ctx.who = await api.whoami();
  } catch (e) {
    if (e.status === 401 && sent) {
      refused(e.message);
      return false;
    }
    ctx.who = null;
    ctx.canOperate = false;
    renderWho();
    ctx.banner(e.status === 401 ? 'Log in with a token (plb_…) to use this lab.' : `whoami: ${e.message}`);
    return false;
  }
  ctx.canOperate = api.atLeast(ctx.who, 'operator');
  renderWho();
  return true;
}

document.getElementById('login').addEventListener('submit', async (e) => {
  e.preventDefault();
  const t = document.getElementById('token').value.trim();
  if (!t) return;
  api.setToken(t);
  ctx.banner(null);
  if (!(await identify())) {
    // identify() said why (the server's refusal, or that it cannot be reached).
    api.setToken('');
    renderWho();
    return;
  }
  route();
});

// A token revoked (or expired) while the page is open: the next request is refused.
api.onRefused((detail) => {
  if (!ctx.who) return;
  refused(detail);
  route();
});

// --- the server out of reach: said once, plainly, for every view; retried until it answers
const RETRY_MIN_MS = 1000;
const RETRY_MAX_MS = 5000;
/** With no answer for this long, the page asks the server itself (views that do not poll). */
const HEARTBEAT_MS = 5000;
const OFFLINE_TITLE = 'Disabled: cannot reach the server (retrying)';
let offline = false;
/** The last view could not be made (the server did not answer): make it again when it does. */
let viewFailed = false;
let retryMs = RETRY_MIN_MS;
let retryTimer = 0;

function showOffline() {
  offlineEl.hidden = false;
  offlineEl.textContent = `Cannot reach the server at ${location.origin}, retrying every ${Math.round(retryMs / 1000)} s. `
    + 'The buttons are disabled until it answers; the page comes back by itself.';
}

/** Disables every enabled button of the view and says why on each (restored by online()). */
function holdButtons() {
  for (const b of main.querySelectorAll('button')) {
    if (b.dataset.offline) continue;
    b.dataset.offline = b.disabled ? 'was-disabled' : 'disabled';
    b.dataset.titleBefore = b.title || '';
    b.disabled = true;
    b.title = OFFLINE_TITLE;
  }
}

function releaseButtons() {
  for (const b of main.querySelectorAll('button[data-offline]')) {
    if (b.dataset.offline === 'disabled') b.disabled = false;
    b.title = b.dataset.titleBefore || '';
    if (!b.title) b.removeAttribute('title');
    delete b.dataset.offline;
    delete b.dataset.titleBefore;
  }
}

function probeLater() {
  clearTimeout(retryTimer);
  retryTimer = setTimeout(() => {
    retryMs = Math.min(RETRY_MAX_MS, retryMs * 2);
    if (offline) showOffline();
    api.health().catch(() => probeLater());
  }, retryMs);
}

async function online() {
  offline = false;
  retryMs = RETRY_MIN_MS;
  clearTimeout(retryTimer);
  offlineEl.hidden = true;
  delete document.body.dataset.offline;
  releaseButtons();
  // A page that could not even start (no schema, no whoami) starts now; a view that is up
  // refreshes itself.
  if (!ctx.who || !schema.document_()) {
    ctx.banner(null);
    if (!schema.document_()) await schema.load().catch(() => {});
    if (await identify()) await route();
  } else if (viewFailed) {
    await route();
  } else {
    window.dispatchEvent(new CustomEvent('pendulab:online'));
  }
}

api.onReachable((up) => {
  if (up) {
    if (offline) online();
    return;
  }
  if (offline) return;
  offline = true;
  document.body.dataset.offline = 'true';
  showOffline();
  holdButtons();
  probeLater();
});

setInterval(() => {
  if (!offline && document.visibilityState === 'visible' && Date.now() - api.lastAnswerAt() > HEARTBEAT_MS) {
    api.health().catch(() => {});
  }
}, HEARTBEAT_MS);

document.getElementById('logout').addEventListener('click', async () => {
  api.setToken('');
  await identify();
  route();
});

async function route() {
  for (const fn of ctx.leave.splice(0)) {
    try { fn(); } catch (e) { console.error(e); }
  }
  ctx.setEstopTarget(null);
  const parts = (location.hash.replace(/^#\/?/, '') || 'sessions').split('/').map(decodeURIComponent);
  for (const a of document.querySelectorAll('[data-nav]')) {
    a.toggleAttribute('aria-current', a.dataset.nav === (parts[0] === 's' ? 'sessions' : parts[0]));
  }
  if (!ctx.who) {
    mount(main, h('section.card', h('h1', 'pendulab'), h('p', 'A remote lab for rotary inverted pendulums. Enter a token above to continue.')));
    return;
  }
  viewFailed = false;
  try {
    if (!schema.document_()) await schema.load();
    if (parts[0] === 's' && parts[1]) await renderSession(main, ctx, parts[1], parts[2] || 'run', parts[3]);
    else if (parts[0] === 'devices') await renderDevices(main, ctx);
    else if (parts[0] === 'sites') await renderSites(main, ctx, parts[1], parts[2]);
    else await renderSessions(main, ctx);
  } catch (e) {
    viewFailed = true;
    // Out of reach is said by the offline notice, and the view is made again when it answers.
    if (e.status !== 0) console.error(e);
    mount(main, h('section.card', h('h1', 'Something went wrong'), h('p.error', e.message)));
  }
  document.body.dataset.view = parts[0];
}

window.addEventListener('hashchange', route);

(async function start() {
  try {
    await schema.load();
  } catch (e) {
    // The schema is readable by everyone the server lets in; a 401 means log in first.
    if (e.status !== 401) ctx.banner(`Could not read the API schema: ${e.message}`);
  }
  if (await identify()) {
    if (!schema.document_()) await schema.load();
  }
  await route();
  document.body.dataset.ready = 'true';
})();
