// Every site of the zenoh network (GET /api/v1/sites): each node with its rigs and
// sessions, this node marked, and a link to every other node's own dashboard. A remote
// session opens here (#/sites/NODE/ID): its live plot from zenoh through this node
// (/api/v1/sites/{node}/sessions/{id}/stream), and its commands (start, stop, e-stop) sent
// straight to the owning node's API at its advertised URL with a token of that node,
// asked for at the first command and kept for the tab. The owning node checks the token
// and the page's origin (its --allowed-origins); its refusal is shown as it said it.
//
// Bounded as the live view is: the node puts every sample, the page keeps every
// decimation-th in a ring of WINDOW_S × DISPLAY_HZ rows and redraws at most REDRAW_HZ.

import * as api from '../api.js';
import { h, mount, shortId, labelCells } from '../dom.js';
import { Ring } from '../ring.js';
import { Stream } from '../stream.js';
import { threePanels } from '../plots.js';
import { WINDOW_S, DISPLAY_HZ } from './live.js';

/** How often the list asks the network again (a node that leaves goes with the next). */
const REFRESH_MS = 2000;
const REDRAW_HZ = 20;

/** `#/sites` (the list) or `#/sites/NODE/ID` (one remote session). */
export async function renderSites(main, ctx, node, id) {
  if (node && id) return renderRemote(main, ctx, node, id);
  const box = h('section.card', h('h1', 'Sites'));
  const list = h('div.sites');
  const note = h('p.help', 'Every node on this lab\'s zenoh network, asked every two seconds. A remote session opens here with its live plot; its commands go to its own node, with a token of that node.');
  box.append(note, list);
  mount(main, box);

  async function refresh() {
    const { sites, zenoh } = await api.get('/api/v1/sites');
    note.hidden = !zenoh;
    mount(list, !zenoh ? h('p.empty', 'This node is not on zenoh (--no-zenoh): it is the only site it knows.') : null,
      sites.map((s) => siteCard(s)));
    for (const t of list.querySelectorAll('table')) labelCells(t);
  }
  await refresh();
  const timer = setInterval(() => refresh().catch((e) => ctx.banner(`sites: ${e.message}`)), REFRESH_MS);
  ctx.onLeave(() => clearInterval(timer));
}

/** Where a node's dashboard shows session `id` (or its list). */
function dashboardUrl(site, id) {
  if (!site.url) return null;
  return `${site.url}/${id ? `#/s/${encodeURIComponent(id)}` : ''}`;
}

function siteCard(s) {
  const open = !s.this_node && s.url ? h('a.open-remote', { href: dashboardUrl(s), rel: 'noopener' }, `open on ${s.node}`) : null;
  const sessions = h('table.stack.site-sessions', { 'aria-label': `Sessions on ${s.node}` },
    h('thead', h('tr', ['Session', 'State', 'Owner', 'Plant'].map((c) => h('th', { scope: 'col' }, c)))),
    h('tbody', s.sessions.map((x) => h('tr', { dataset: { session: x.id, state: x.state } },
      h('td', h('a', { href: s.this_node ? `#/s/${encodeURIComponent(x.id)}` : `#/sites/${encodeURIComponent(s.node)}/${encodeURIComponent(x.id)}`, title: x.id }, h('code', shortId(x.id)))),
      h('td', h(`span.state.state-${x.state}`, x.state), x.reason ? h('span.reason', ` ${x.reason}`) : null),
      h('td', x.owner),
      h('td', x.plant)))));
  const rigs = s.devices.length ? h('table.stack.site-rigs', { 'aria-label': `Rigs on ${s.node}` },
    h('thead', h('tr', ['Rig', 'Link', 'Session'].map((c) => h('th', { scope: 'col' }, c)))),
    h('tbody', s.devices.map((d) => h('tr', { dataset: { device: d.id, link: d.link } },
      h('td', d.name ? `${d.name} ` : '', h('code', { title: d.id }, shortId(d.id))),
      h('td', h(`span.link.link-${d.link}`, d.link)),
      h('td', d.session ? h('code', shortId(d.session)) : '—'))))) : h('p.empty', 'No rigs registered.');
  return h('article.site', { dataset: { node: s.node, thisNode: String(s.this_node) } },
    h('h2', s.node, s.this_node ? h('span.this-node', ' (this node)') : null, ' ', open),
    s.url ? h('p.site-url', h('code', s.url), s.version ? ` · pendulab ${s.version}` : null) : null,
    s.error ? h('p.error', `Not all of it answered: ${s.error}`) : null,
    h('h3', `Sessions (${s.sessions.length})`),
    s.sessions.length ? h('div.table-scroll', sessions) : h('p.empty', 'No sessions.'),
    h('h3', 'Rigs'), rigs);
}

/** The commands of a remote session, sent to the node that owns it (`site.url`) with a
 *  token of that node; `state` shows the state that node answers with. */
function remoteControls(site, id, state) {
  const node = site.node;
  const verdict = h('p.remote-verdict', { role: 'status', 'aria-live': 'polite' });
  const input = h('input#remote-token', { type: 'password', name: 'remote-token', placeholder: 'plb_…', spellcheck: 'false', autocomplete: 'off' });
  const form = h('form.remote-login', { hidden: true, autocomplete: 'off' },
    h('label', { for: 'remote-token' }, `A token of ${node}`), input,
    h('button.primary', { type: 'submit' }, 'Send'));
  const buttons = [];
  let pending = null; // the command waiting for a token
  const say = (text, bad) => {
    verdict.textContent = text;
    verdict.classList.toggle('bad', bad);
    verdict.dataset.outcome = bad ? 'refused' : 'accepted';
  };

  async function send(op, label) {
    const token = api.siteToken(node);
    if (!token) {
      pending = { op, label };
      form.hidden = false;
      input.focus();
      verdict.textContent = `${label} goes to ${node}, which needs a token of its own.`;
      verdict.classList.remove('bad');
      delete verdict.dataset.outcome;
      return;
    }
    for (const b of buttons) b.disabled = true;
    try {
      const doc = await api.remote(site.url, 'POST', `/api/v1/sessions/${api.seg(id)}/${op}`, token, {});
      say(`${node} accepted ${label.toLowerCase()}${doc && doc.state ? `: the session is ${doc.state}` : ''}.`, false);
      if (doc && doc.state) {
        state.textContent = doc.state;
        state.className = `state state-${doc.state}`;
      }
    } catch (e) {
      if (e.status === 401) {
        // A token the owning node does not know (or no longer): asked again, not kept.
        api.setSiteToken(node, null);
        pending = { op, label };
        form.hidden = false;
        say(`${node} refused the token (401): ${e.message}`, true);
      } else if (e.status === 403) {
        // Known there, but not allowed this: another token of that node may be.
        pending = { op, label };
        form.hidden = false;
        say(`${node} refused ${label.toLowerCase()} (403): ${e.message}`, true);
      } else if (e.status) {
        say(`${node} answered ${e.status}: ${e.message}`, true);
      } else {
        say(e.message, true);
      }
    } finally {
      for (const b of buttons) b.disabled = false;
    }
  }

  form.addEventListener('submit', (ev) => {
    ev.preventDefault();
    const t = input.value.trim();
    if (!t) return;
    api.setSiteToken(node, t);
    input.value = '';
    form.hidden = true;
    const next = pending;
    pending = null;
    if (next) send(next.op, next.label);
  });
  for (const [op, label, cls] of [['start', 'Start', 'primary'], ['stop', 'Stop', null], ['estop', 'E-stop', 'danger']]) {
    buttons.push(h(`button${cls ? '.' + cls : ''}`, { type: 'button', dataset: { remoteAction: op }, onclick: () => send(op, label) }, label));
  }
  return h('div.remote-commands', h('div.controls', { role: 'group', 'aria-label': `Commands to ${node}` }, buttons), form, verdict);
}

/** The remote stream: the live view's socket, at the sites route. */
class RemoteStream extends Stream {
  constructor(node, id, on) {
    super(id, {}, on);
    this.node = node;
  }

  url() {
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    return `${proto}//${location.host}/api/v1/sites/${encodeURIComponent(this.node)}/sessions/${encodeURIComponent(this.id)}/stream`;
  }
}

async function renderRemote(main, ctx, node, id) {
  const { sites } = await api.get('/api/v1/sites');
  const site = sites.find((s) => s.node === node);
  const info = site && site.sessions.find((x) => x.id === id);
  const back = h('a', { href: '#/sites' }, '← all sites');
  if (!info) {
    mount(main, h('section.card', back, h('h1', 'Session not found'),
      h('p.error', site ? `${node} has no session ${id} (any more).` : `No node ${node} on the zenoh network now.`)));
    return;
  }
  const url = dashboardUrl(site, id);
  const state = h(`span.state.state-${info.state}`, { dataset: { remoteState: '' } }, info.state);
  const streamState = h('p.stream-state', { role: 'status' }, 'connecting…');
  const plotBox = h('div.plot-box');
  mount(main, h('section.card.remote-session', { dataset: { node, session: id } },
    back,
    h('h1', 'Session ', h('code', { title: id }, shortId(id)), ` on ${node} `, state),
    h('p.remote-note', 'This node relays the telemetry from zenoh; commands go to ', node, ' itself. ',
      url ? h('a.open-remote', { href: url, rel: 'noopener' }, `open on ${node}`) : `${node} did not say where its dashboard is.`),
    h('p', `owner ${info.owner} · ${info.plant}`),
    site.url ? remoteControls(site, id, state) : null,
    plotBox, streamState));

  const plots = threePanels(plotBox, { windowS: WINDOW_S, height: 165, label: `Live on ${node}` });
  plots.setData([0, WINDOW_S], [null, null], [null, null], [null, null], [null, null]);
  // The node puts every sample: keep one every `keep` steps for the display rate.
  const keep = Math.max(1, Math.round(1 / (info.config.loop.ts * DISPLAY_HZ)));
  const ring = new Ring(WINDOW_S * DISPLAY_HZ, 5);
  const row = new Float64Array(5);
  let lastK = -1;
  let received = 0;
  let dirty = false;
  let lastDraw = 0;
  let redraws = 0;
  const stream = new RemoteStream(node, id, {
    frames(m) {
      for (const s of m.samples) {
        if (s.k <= lastK) ring.clear();
        lastK = s.k;
        received++;
        if (s.k % keep !== 0) continue;
        row[0] = s.t; row[1] = s.x[0]; row[2] = s.r ? s.r[0] : NaN; row[3] = s.x[2]; row[4] = s.u;
        ring.push(row);
      }
      dirty = true;
    },
    event(m) {
      if (m.state) {
        state.textContent = m.state;
        state.className = `state state-${m.state}`;
      }
    },
    dropped(n) { streamState.dataset.dropped = String(n); },
    reply(m) { if (m.type === 'error') streamState.textContent = `stream: ${m.message}`; },
    status(text, ok) {
      streamState.textContent = text;
      streamState.classList.toggle('bad', !ok);
    },
  });
  stream.open();
  let raf = 0;
  const tick = (now) => {
    raf = requestAnimationFrame(tick);
    if (!dirty || now - lastDraw < 1000 / REDRAW_HZ) return;
    lastDraw = now;
    dirty = false;
    if (ring.len === 0) return;
    const [t, th1, r1, th2, u] = ring.ordered();
    plots.setData(t, th1, r1, th2, u);
    plotBox.dataset.received = String(received);
    plotBox.dataset.held = String(ring.len);
    plotBox.dataset.redraws = String(++redraws);
  };
  raf = requestAnimationFrame(tick);
  ctx.onLeave(() => {
    cancelAnimationFrame(raf);
    stream.close();
    plots.destroy();
  });
}
