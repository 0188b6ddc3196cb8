// The dashboard's entry: who the caller is (GET /api/v1/whoami decides what the page offers),
// the login form, the hash router, and the e-stop that is always one key away.
//
// Views: #/sessions · #/s/ID (configure and run) · #/s/ID/analysis · #/s/ID/runs[/RUN] ·
// #/devices.

import * as api from './api.js';
import * as schema from './schema.js';
import { h, mount } from './dom.js';
import { renderSessions } from './views/sessions.js';
import { renderSession } from './views/session.js';
import { renderDevices } from './views/devices.js';

const main = document.getElementById('main');
const banner = document.getElementById('banner');
const estopBar = document.getElementById('estop-bar');
const estopBtn = document.getElementById('estop');
const estopTarget = document.getElementById('estop-target');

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
  logout.hidden = !api.token();
  // Logged in: only the way out is offered; a refused or missing token: the way in.
  document.getElementById('login-fields').hidden = !!who && !!api.token();
  // With auth off there is nothing to log in with; a failed whoami keeps the form.
  document.getElementById('login').hidden = !!who && who.auth === false;
  tokenInput.value = '';
  document.body.dataset.role = who ? who.role : 'none';
  estopBar.hidden = !ctx.canOperate;
}

async function identify() {
  try {
    ctx.who = await api.whoami();
  } catch (e) {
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
    api.setToken('');
    ctx.banner('That token was refused.');
    return;
  }
  route();
});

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
  try {
    if (!schema.document_()) await schema.load();
    if (parts[0] === 's' && parts[1]) await renderSession(main, ctx, parts[1], parts[2] || 'run', parts[3]);
    else if (parts[0] === 'devices') await renderDevices(main, ctx);
    else await renderSessions(main, ctx);
  } catch (e) {
    console.error(e);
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
