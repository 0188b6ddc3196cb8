// The sessions list (state, plant, owner, live samples lost) and creation from a preset or
// from a configuration written in the form.

import * as api from '../api.js';
import { h, mount, shortId, when, labelCells } from '../dom.js';
import { ConfigForm } from '../forms.js';
import { rich } from '../markup.js';

const LIVE = new Set(['running', 'paused']);

export async function renderSessions(main, ctx) {
  const [list, presets, devices] = await Promise.all([
    api.get('/api/v1/sessions'),
    api.get('/api/v1/presets'),
    api.get('/api/v1/devices').catch(() => ({ devices: [] })),
  ]);
  const tbody = h('tbody');
  // queue_drops of GET …/stats: samples of the current or last run that the loop could not
  // hand to the live feeds; the recording is never short of one.
  const lostHelp = 'Samples of the current or last run that the control loop could not hand to the live feeds '
    + '(plots, zenoh, Foxglove) because their queue was full. The recording keeps every sample.';
  const table = h('table.sessions.stack', { 'aria-label': 'Sessions' },
    h('thead', h('tr', ['Session', 'State', 'Plant', 'Owner', 'Controller', 'Created', 'Live samples lost', ''].map((c) =>
      h('th', { scope: 'col', title: c === 'Live samples lost' ? lostHelp : null }, c)))),
    tbody);
  const empty = h('p.empty', 'No sessions yet.');
  const drops = new Map(); // id -> td

  function rows(sessions) {
    ctx.running = sessions.filter((s) => LIVE.has(s.state)).map((s) => s.id);
    empty.hidden = sessions.length > 0;
    drops.clear();
    mount(tbody, sessions.map((s) => {
      const dropCell = h('td.num', { dataset: { drops: s.id }, title: lostHelp }, '—');
      drops.set(s.id, dropCell);
      const actions = h('td.actions',
        h('a.button', { href: `#/s/${encodeURIComponent(s.id)}` }, 'Open'),
        ctx.canOperate ? h('button.danger', { type: 'button', dataset: { action: 'delete' }, 'aria-label': `Delete session ${shortId(s.id)}`, onclick: () => remove(s) }, 'Delete') : null);
      return h('tr', { dataset: { session: s.id, state: s.state } },
        h('td', h('a', { href: `#/s/${encodeURIComponent(s.id)}`, title: s.id }, h('code', shortId(s.id)))),
        h('td', h(`span.state.state-${s.state}`, s.state), s.reason ? h('span.reason', ` ${s.reason}`) : null),
        h('td', s.plant),
        h('td', s.owner || '—'),
        h('td', s.config.controller.kind),
        h('td', when(s.created_at_ms)),
        dropCell,
        actions);
    }));
    labelCells(table);
  }

  async function refresh() {
    const l = await api.get('/api/v1/sessions');
    rows(l.sessions);
    await statsOf(l.sessions);
  }

  // Each session's live samples lost (stats), refreshed while the list is open.
  async function statsOf(sessions) {
    await Promise.all(sessions.map(async (s) => {
      try {
        const st = await api.get(`/api/v1/sessions/${api.seg(s.id)}/stats`);
        const td = drops.get(s.id);
        if (td) td.textContent = String(st.queue_drops);
      } catch { /* the session may be gone between the two requests */ }
    }));
  }

  async function remove(s) {
    if (!confirm(`Delete session ${shortId(s.id)}? Its runs stay recorded.`)) return;
    try {
      await api.del(`/api/v1/sessions/${api.seg(s.id)}`);
      ctx.banner(`Session ${shortId(s.id)} deleted.`, 'info');
      await refresh();
    } catch (e) {
      ctx.banner(`Delete: ${e.message}`);
    }
  }

  rows(list.sessions);
  statsOf(list.sessions);
  const timer = setInterval(() => refresh().catch(() => {}), 2000);
  ctx.onLeave(() => clearInterval(timer));

  const createCard = ctx.canOperate ? createPanel(ctx, presets.presets, devices.devices) : null;
  mount(main,
    h('section.card', h('h1', 'Sessions'), table, empty),
    createCard);
}

function createPanel(ctx, presets, devices) {
  const presetSel = h('select#new-preset', { name: 'preset' }, presets.map((p) => h('option', { value: p.name }, p.name)));
  const presetHelp = h('p.help#new-preset-help');
  const syncHelp = () => { presetHelp.replaceChildren(...rich((presets.find((p) => p.name === presetSel.value) || {}).description || '')); };
  presetSel.addEventListener('change', () => { syncHelp(); if (!formBox.hidden) form.fill(presetConfig(), 1); });
  presetSel.setAttribute('aria-describedby', 'new-preset-help');
  syncHelp();
  const plantSel = h('select#new-plant', { name: 'plant' },
    h('option', { value: 'simulated' }, 'simulated'),
    devices.map((d) => h('option', { value: `device:${d.id}`, disabled: !!d.session || d.link !== 'up' }, `device ${d.name || d.id} (${d.link}${d.session ? ', busy' : ''})`)));
  const presetConfig = () => (presets.find((p) => p.name === presetSel.value) || presets[0]).config;
  const plant = () => (plantSel.value === 'simulated' ? undefined : { kind: 'device', device: plantSel.value.slice('device:'.length) });
  const errs = h('ul.form-errors', { role: 'alert' });

  async function create(body) {
    const info = await api.post('/api/v1/sessions', body);
    location.hash = `#/s/${encodeURIComponent(info.id)}`;
  }

  const form = new ConfigForm({
    submitLabel: 'Create with this configuration',
    idPrefix: 'new',
    truth: false,
    onSubmit: (doc) => create({ preset: presetSel.value, plant: plant(), ...doc }),
  });
  const formBox = h('div.scratch', { hidden: true }, form.el);
  const quick = h('button.primary#create', { type: 'button', onclick: async () => {
    errs.replaceChildren();
    try { await create({ preset: presetSel.value, plant: plant() }); } catch (e) { errs.append(h('li', e.message)); }
  } }, 'Create from preset');
  const toggle = h('button#scratch', { type: 'button', 'aria-expanded': 'false', onclick: () => {
    formBox.hidden = !formBox.hidden;
    toggle.setAttribute('aria-expanded', String(!formBox.hidden));
    if (!formBox.hidden) { form.fill(presetConfig(), 1); form.el.querySelector('input, select').focus(); }
  } }, 'Configure before creating…');
  return h('section.card.create', h('h2', 'New session'),
    h('div.row',
      h('div.field', h('label', { for: 'new-preset' }, 'Preset'), presetSel, presetHelp),
      h('div.field', h('label', { for: 'new-plant' }, 'Plant'), plantSel)),
    h('div.form-actions', quick, toggle), errs, formBox);
}
