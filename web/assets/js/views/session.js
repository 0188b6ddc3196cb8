// One session: its header and run controls, how its last run ended, and three tabs — Run
// (configure, live plots, the drawing, loop statistics), Analysis, Runs.

import * as api from '../api.js';
import { h, mount, shortId } from '../dom.js';
import { ConfigForm, describeDifference, plantDifferences } from '../forms.js';
import { outcome } from '../outcome.js';
import { renderAnalysis } from './analysis.js';
import { renderRuns } from './runs.js';
import { LivePanel } from './live.js';

const LIVE = new Set(['running', 'paused']);
const ENDED = new Set(['finished', 'stopped', 'faulted']);
/** A run's summary is written as it ends; asked again this often until it is there. */
const SUMMARY_RETRY_MS = 500;
const SUMMARY_TRIES = 10;

export async function renderSession(main, ctx, id, tab, runId) {
  let info = await api.get(`/api/v1/sessions/${api.seg(id)}`);
  ctx.setEstopTarget(id);
  const base = `#/s/${encodeURIComponent(id)}`;

  const stateEl = h('span.state', { role: 'status', 'aria-live': 'polite' });
  const reasonEl = h('span.reason');
  const runEl = h('span.run-id');
  // The simulated truth apart from the design model, when it is.
  const truthEl = h('span.truth-differs', { hidden: true });
  const controls = h('div.controls', { role: 'group', 'aria-label': 'Run controls' });
  const buttons = {};
  const act = (name, label, fn, cls) => {
    buttons[name] = h(`button${cls ? '.' + cls : ''}`, { type: 'button', dataset: { action: name }, onclick: async () => {
      ctx.banner(null);
      for (const b of Object.values(buttons)) b.disabled = true;
      try {
        await fn();
      } catch (e) {
        ctx.banner(`${label}: ${e.message}`);
      }
      await refresh();
    } }, label);
    controls.append(buttons[name]);
  };
  const path = (op) => `/api/v1/sessions/${api.seg(id)}/${op}`;
  if (ctx.canOperate) {
    act('start', 'Start', () => api.post(path('start')), 'primary');
    act('pause', 'Pause', () => api.post(path('pause')));
    act('resume', 'Resume', () => api.post(path('resume')), 'primary');
    act('stop', 'Stop', () => api.post(path('stop')));
    act('again', 'Run again', async () => { await api.post(path('reset')); await api.post(path('start')); }, 'primary');
    act('reset', 'Reset', () => api.post(path('reset')));
    act('delete', 'Delete', async () => {
      if (!confirm(`Delete session ${shortId(id)}? Its runs stay recorded.`)) return;
      await api.del(`/api/v1/sessions/${api.seg(id)}`);
      location.hash = '#/sessions';
    }, 'danger');
  }

  // How the last run ended, with the way to look into it; hidden while none has ended.
  const outcomeEl = h('section.outcome', { role: 'status', 'aria-live': 'polite', hidden: true });
  let outcomeOf = null; // the run id the banner is about (or being fetched for)
  async function showOutcome(i) {
    if (!ENDED.has(i.state) || !i.run_id) {
      outcomeOf = null;
      outcomeEl.hidden = true;
      return;
    }
    if (outcomeOf === i.run_id) return;
    const runId = i.run_id;
    outcomeOf = runId;
    let run = null;
    for (let tries = 0; tries < SUMMARY_TRIES; tries++) {
      try {
        run = await api.get(`/api/v1/runs/${api.seg(runId)}`);
      } catch {
        run = null;
      }
      if (outcomeOf !== runId) return;
      if (run && ENDED.has(run.state) && run.summary) break;
      await new Promise((r) => setTimeout(r, SUMMARY_RETRY_MS));
    }
    if (outcomeOf !== runId) return;
    const o = outcome(run || { state: i.state, reason: i.reason, summary: null });
    if (!o) return;
    outcomeEl.className = `outcome outcome-${o.kind}`;
    outcomeEl.dataset.outcome = o.kind;
    mount(outcomeEl,
      h('p.outcome-text', h('strong', `Run ${shortId(runId)}: ${o.title}.`), ' ', o.detail),
      h('p.outcome-links',
        h('a.button.to-analysis', { href: `${base}/analysis` }, 'Analysis of this configuration'),
        h('a.button.to-run', { href: `${base}/runs/${encodeURIComponent(runId)}` }, `Run ${shortId(runId)} in Runs`)));
    outcomeEl.hidden = false;
  }

  const listeners = new Set();
  function show(i) {
    info = i;
    stateEl.className = `state state-${i.state}`;
    stateEl.textContent = i.state;
    reasonEl.textContent = i.reason ? `reason: ${i.reason}` : '';
    runEl.textContent = i.run_id ? `run ${shortId(i.run_id)}` : '';
    runEl.title = i.run_id || '';
    const diff = plantDifferences(i.config);
    truthEl.hidden = diff.length === 0;
    truthEl.textContent = diff.length ? `simulated truth ≠ design (${diff.length})` : '';
    truthEl.title = diff.map(describeDifference).join(', ');
    document.body.dataset.sessionState = i.state;
    const vis = {
      start: i.state === 'idle',
      pause: i.state === 'running' && i.plant !== 'device',
      resume: i.state === 'paused',
      stop: LIVE.has(i.state),
      again: ['finished', 'stopped', 'faulted'].includes(i.state),
      reset: ['finished', 'stopped', 'faulted'].includes(i.state),
      delete: true,
    };
    for (const [k, b] of Object.entries(buttons)) {
      b.hidden = !vis[k];
      b.disabled = false;
    }
    showOutcome(i);
    for (const fn of listeners) fn(i);
  }

  async function refresh() {
    try {
      show(await api.get(`/api/v1/sessions/${api.seg(id)}`));
    } catch (e) {
      if (e.status === 404) { ctx.banner('This session no longer exists.'); location.hash = '#/sessions'; }
    }
  }

  const tabs = h('nav.tabs', { 'aria-label': 'Session views' },
    [['run', 'Configure & run'], ['analysis', 'Analysis'], ['runs', 'Runs']].map(([t, label]) =>
      h('a', { href: t === 'run' ? base : `${base}/${t}`, 'aria-current': t === tab ? 'page' : false }, label)));
  const head = h('section.session-head',
    h('div.title', h('h1', 'Session ', h('code', { title: id }, shortId(id))), stateEl, reasonEl,
      h('span.plant', info.plant), truthEl, info.owner ? h('span.owner', `owner: ${info.owner}`) : null, runEl),
    controls, tabs);
  const body = h('div.session-body');
  mount(main, head, outcomeEl, body);
  show(info);
  // Back from an outage: the state may have moved on, and the buttons wait for it.
  window.addEventListener('pendulab:online', refresh);
  ctx.onLeave(() => window.removeEventListener('pendulab:online', refresh));

  if (tab === 'analysis') {
    await renderAnalysis(body, ctx, info);
    return;
  }
  if (tab === 'runs') {
    await renderRuns(body, ctx, info, runId, base);
    return;
  }

  // Configure & run: the form beside the live view, as in the paper's Fig. 7.
  const form = new ConfigForm({
    submitLabel: 'Apply configuration',
    readOnly: !ctx.canOperate,
    idPrefix: 'cfg',
    onSubmit: async (doc) => {
      const next = await api.patch(`/api/v1/sessions/${api.seg(id)}`, doc);
      show(next);
      form.fill(next.config, next.real_time_factor, next.commands);
      live.configure(next);
    },
  });
  form.fill(info.config, info.real_time_factor, info.commands);
  form.setRunning(LIVE.has(info.state));
  const live = new LivePanel(ctx, info, { onEvent: () => refresh() });
  listeners.add((i) => { form.setRunning(LIVE.has(i.state)); live.state(i); });
  mount(body, h('div.run-layout',
    h('aside.config-col', { 'aria-label': 'Configuration' }, form.el),
    live.el));
  live.start();
  ctx.onLeave(() => live.stop());
  window.addEventListener('pendulab:estop', refresh);
  ctx.onLeave(() => window.removeEventListener('pendulab:estop', refresh));
}

