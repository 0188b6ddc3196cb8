// A session's runs: the history with each run's summary (the numbers a rig builder needs:
// the largest |u|, its RMS, saturation, settling), the downloads, and the paper's three
// panels of one finished run drawn from its recorded samples.

import * as api from '../api.js';
import { h, mount, fmt, shortId, when, labelCells } from '../dom.js';
import { threePanels } from '../plots.js';
import { decimateMinMax } from '../decimate.js';

/** Runs longer than this are not drawn in the page (download them instead). */
const MAX_PLOT_SAMPLES = 2_000_000;
/** Time slices of the min/max decimation (two points each). */
const PLOT_BUCKETS = 1500;

export async function renderRuns(body, ctx, info, runId, base) {
  const list = await api.get(`/api/v1/runs?session=${api.seg(info.id)}&limit=100`);
  const detail = h('div.run-detail');
  const simulate = ctx.canOperate
    ? h('button#simulate', { type: 'button', onclick: async () => {
      try {
        const r = await api.post('/api/v1/runs/simulate', { session: info.id });
        location.hash = `${base}/runs/${encodeURIComponent(r.run_id)}`;
      } catch (e) {
        ctx.banner(`Simulate: ${e.message}`);
      }
    } }, 'Simulate this configuration (batch, as fast as possible)')
    : null;
  const rows = list.runs.map((r) => {
    const s = r.summary;
    return h('tr', { dataset: { run: r.id }, 'aria-current': r.id === runId ? 'true' : false },
      h('td', h('a', { href: `${base}/runs/${encodeURIComponent(r.id)}`, title: r.id }, h('code', shortId(r.id)))),
      h('td', r.kind === 'batch' ? 'batch' : 'real time'),
      h('td', h(`span.state.state-${r.state}`, r.state), r.reason ? ` ${r.reason}` : ''),
      h('td', when(r.started_at_ms)),
      h('td.num', String(r.samples)),
      h('td.num', s ? fmt(s.max_abs_u, 4) : '—'),
      h('td.num', s ? fmt(s.rms_u, 4) : '—'),
      h('td.num', s ? String(s.saturated_steps) : '—'),
      h('td.num', s ? (s.settling_time_s == null ? 'never' : fmt(s.settling_time_s, 4)) : '—'),
      h('td.num', s ? fmt(s.max_theta2_dev, 4) : '—'),
      h('td', s ? (s.diverged ? `yes: ${s.divergence || ''}` : 'no') : '—'));
  });
  const table = list.runs.length
    ? h('table.runs.stack', { 'aria-label': 'Runs of this session' },
      h('thead', h('tr', ['Run', 'Kind', 'State', 'Started', 'Samples', 'max |u| (N·m)', 'RMS u (N·m)', 'Saturated steps', 'Settling (s)', 'max |θ₂−π/2| (rad)', 'Diverged']
        .map((c) => h('th', { scope: 'col' }, c)))),
      h('tbody', rows))
    : null;
  if (table) labelCells(table);
  mount(body,
    h('section.card.runs',
      h('h2', `Runs (${list.total})`),
      simulate,
      table
        ? h('div.table-scroll', table)
        : h('p.empty', 'No runs yet: start the session, or simulate its configuration.')),
    detail);
  const chosen = runId || (list.runs.find((r) => r.state !== 'running' && r.state !== 'paused') || {}).id;
  if (chosen) await renderRun(detail, ctx, chosen);
}

async function renderRun(box, ctx, id) {
  const run = await api.get(`/api/v1/runs/${api.seg(id)}`);
  const s = run.summary;
  const dl = (format) => h('button', { type: 'button', dataset: { download: format }, onclick: async () => {
    try {
      await api.download(`/api/v1/runs/${api.seg(id)}/samples?format=${format}`, `run-${id}.${format}`);
    } catch (e) {
      ctx.banner(`Download: ${e.message}`);
    }
  } }, `Download ${format.toUpperCase()}`);
  const plotBox = h('div.plot-box.run-plot');
  const p = run.config.params;
  const c = run.config.controller;
  mount(box, h('section.card.run', { dataset: { run: id } },
    h('h2', 'Run ', h('code', { title: id }, shortId(id)), ' ', h(`span.state.state-${run.state}`, run.state), run.reason ? ` (${run.reason})` : ''),
    h('p.help', `l₁ = ${p.l1} m, l₂ = ${p.l2} m, m₁ = ${p.m1} kg, m₂ = ${p.m2} kg, ${c.kind}${c.rho !== undefined ? `, ρ = ${c.rho}, η = ${c.eta}` : ''}; `
      + `θ₁ from ${fmt(run.config.maneuver.initial[0], 4)} to ${fmt(run.config.maneuver.final[0], 4)} rad; ${run.samples} samples.`),
    s ? h('dl.facts',
      h('dt', 'max |u|'), h('dd', { dataset: { summary: 'max_abs_u' } }, `${fmt(s.max_abs_u, 5)} N·m`),
      h('dt', 'RMS u'), h('dd', `${fmt(s.rms_u, 5)} N·m`),
      h('dt', 'settling time'), h('dd', s.settling_time_s == null ? 'never within 1°' : `${fmt(s.settling_time_s, 4)} s`),
      h('dt', 'saturated steps'), h('dd', String(s.saturated_steps)),
      h('dt', 'max |θ₂ − π/2|'), h('dd', `${fmt(s.max_theta2_dev, 4)} rad`),
      h('dt', 'final state'), h('dd', s.final_state.map((v) => fmt(v, 4)).join(', ')),
      h('dt', 'steps'), h('dd', String(s.steps))) : h('p', 'No summary yet (the run has not ended).'),
    h('div.downloads', { role: 'group', 'aria-label': 'Downloads' }, dl('csv'), dl('json'), dl('mcap')),
    plotBox));
  if (run.samples === 0) {
    plotBox.append(h('p.empty', 'No samples recorded.'));
    return;
  }
  if (run.samples > MAX_PLOT_SAMPLES) {
    plotBox.append(h('p.empty', `${run.samples} samples: too many to draw here; download the run.`));
    return;
  }
  const samples = await api.get(`/api/v1/runs/${api.seg(id)}/samples?format=json`);
  const n = samples.length;
  const t = new Float64Array(n);
  const th1 = new Float64Array(n);
  const r1 = new Float64Array(n);
  const th2 = new Float64Array(n);
  const u = new Float64Array(n);
  for (let i = 0; i < n; i++) {
    const x = samples[i];
    t[i] = x.t;
    th1[i] = x.x[0];
    r1[i] = x.r[0];
    th2[i] = x.x[2];
    u[i] = x.u;
  }
  const [dt, d1, dr, d2, du] = decimateMinMax(t, [th1, r1, th2, u], PLOT_BUCKETS);
  const plots = threePanels(plotBox, { windowS: null, height: 200, label: `Run ${shortId(id)}` });
  plots.setData(dt, d1, dr, d2, du);
  plotBox.dataset.points = String(dt.length);
  plotBox.dataset.samples = String(n);
  ctx.onLeave(() => plots.destroy());
}
