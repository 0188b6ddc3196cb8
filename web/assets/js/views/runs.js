// A session's runs: the history with each run's summary (the numbers a rig builder needs:
// the largest |u|, its RMS, saturation, settling), the downloads, the paper's three
// panels of one finished run drawn from its recorded samples, and its identification:
// the base parameters fitted to the run (a job on the server), with their standard errors,
// the predicted-versus-measured torque, and the block applied to the design model.

import * as api from '../api.js';
import { h, mount, fmt, shortId, when, labelCells } from '../dom.js';
import { threePanels, linePlot } from '../plots.js';
import { decimateMinMax } from '../decimate.js';

/** Runs longer than this are not drawn in the page (download them instead). */
const MAX_PLOT_SAMPLES = 2_000_000;
/** Time slices of the min/max decimation (two points each). */
const PLOT_BUCKETS = 1500;
/** How often a running identification is looked at (ms). */
const IDENTIFY_POLL_MS = 200;
/** How long an identification may run before the page stops waiting (ms). */
const IDENTIFY_WAIT_MS = 60_000;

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
      h('td', r.kind === 'batch' ? 'batch' : r.kind === 'imported' ? 'imported' : 'real time'),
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
  const ended = run.state !== 'running' && run.state !== 'paused';
  const identifyBox = h('div.identify', { dataset: { identify: '' } });
  const identify = ctx.canOperate && ended
    ? h('button#identify', { type: 'button', onclick: () => runIdentify(identifyBox, identify, ctx, run) },
      'Identify the model from this run')
    : null;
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
    h('div.downloads', { role: 'group', 'aria-label': 'Downloads' }, dl('csv'), dl('json'), dl('mcap'), identify),
    identifyBox,
    plotBox));
  ctx.onLeave(() => { identifyBox.dataset.left = 'true'; });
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

/** Starts identifying `run` on the server, follows the job, then shows its result. */
async function runIdentify(box, button, ctx, run) {
  button.disabled = true;
  const progress = h('progress.identify-progress', { max: 1, value: 0, 'aria-label': 'Identification progress' });
  const status = h('p.identify-status', { role: 'status' }, 'Starting the fit…');
  mount(box, h('section.card.identification', h('h3', 'Identification'), progress, status));
  let job;
  try {
    job = await api.post(`/api/v1/runs/${api.seg(run.id)}/identify`, {});
    const started = Date.now();
    while (job.state === 'running') {
      progress.value = job.progress;
      status.textContent = `Fitting… ${Math.round(job.progress * 100)} %`;
      if (box.dataset.left || Date.now() - started > IDENTIFY_WAIT_MS) {
        if (!box.dataset.left) status.textContent = 'The fit is taking too long; its job is still on the server.';
        return;
      }
      await new Promise((r) => setTimeout(r, IDENTIFY_POLL_MS));
      job = await api.get(`/api/v1/identify/${api.seg(job.id)}`);
    }
  } catch (e) {
    status.textContent = `Identify: ${e.message}`;
    status.classList.add('bad');
    button.disabled = false;
    return;
  } finally {
    progress.value = job ? job.progress : 0;
  }
  box.dataset.job = job.id;
  box.dataset.state = job.state;
  if (job.state !== 'done') {
    status.textContent = job.state === 'cancelled'
      ? 'The fit was cancelled.'
      : `The run cannot be identified: ${job.error || ''}`;
    status.classList.add('bad');
    if (job.refused && job.refused.length) {
      box.querySelector('section').append(h('ul.refused', job.refused.map((r) => h('li', h('code', r.field), `: ${r.message}`))));
    }
    button.disabled = false;
    return;
  }
  showIdentification(box, ctx, run, job);
  button.disabled = false;
}

function showIdentification(box, ctx, run, job) {
  const r = job.result;
  const rows = r.base.map((b) => h('tr', { dataset: { param: b.name } },
    h('th', { scope: 'row' }, h('code', b.name)),
    h('td', b.meaning),
    h('td.num', fmt(b.prior, 5)),
    h('td.num', { dataset: { value: b.name } }, fmt(b.value, 5)),
    h('td.num', b.std_err == null ? '—' : fmt(b.std_err, 3)),
    h('td', b.identified ? 'yes' : `no: ${b.reason || ''}`)));
  const table = h('table.base.stack', { 'aria-label': 'Identified base parameters' },
    h('thead', h('tr', ['Parameter', 'Meaning', 'Prior', 'Estimate', 'Std. error', 'Identified'].map((c) => h('th', { scope: 'col' }, c)))),
    h('tbody', rows));
  labelCells(table);
  const applyStatus = h('p.apply-status', { role: 'status' });
  const apply = run.session_id && ctx.canOperate
    ? h('button#apply-identified', { type: 'button', onclick: async () => {
      apply.disabled = true;
      try {
        await api.patch(`/api/v1/sessions/${api.seg(run.session_id)}`, { params: r.params });
        applyStatus.textContent = `Applied to the design model of session ${shortId(run.session_id)}.`;
        applyStatus.dataset.applied = 'true';
      } catch (e) {
        applyStatus.textContent = `Apply: ${e.message}`;
        applyStatus.classList.add('bad');
      } finally {
        apply.disabled = false;
      }
    } }, 'Apply to the design model')
    : h('p.help', 'This run belongs to no session: import it with a session to apply the result.');
  const fitBox = h('div.plot-box.fit-plot');
  mount(box, h('section.card.identification',
    h('h3', 'Identification'),
    h('dl.facts',
      h('dt', 'condition number'), h('dd', fmt(r.condition_number, 4)),
      h('dt', 'RMS torque residual'), h('dd', `${fmt(r.rms_residual_nm[0], 3)}, ${fmt(r.rms_residual_nm[1], 3)} N·m (of ${fmt(r.rms_torque_nm[0], 3)}, ${fmt(r.rms_torque_nm[1], 3)})`),
      h('dt', 'delay'), h('dd', `${fmt(r.delay_s * 1000, 3)} ms`),
      h('dt', 'torque at A'), h('dd', r.joint2_torque_recorded ? 'recorded' : 'passive joint'),
      h('dt', 'rows fitted'), h('dd', String(r.rows))),
    h('div.table-scroll', table),
    r.held_at_prior.length ? h('p.help', `Held at the prior (not separable): ${r.held_at_prior.join(', ')}.`) : null,
    apply,
    applyStatus,
    fitBox));
  const n = r.series.length;
  const t = new Float64Array(n);
  const cols = [new Float64Array(n), new Float64Array(n), new Float64Array(n), new Float64Array(n)];
  r.series.forEach((p, i) => {
    t[i] = p.t;
    cols[0][i] = p.u1;
    cols[1][i] = p.u1_fit;
    cols[2][i] = p.u2;
    cols[3][i] = p.u2_fit;
  });
  const series = [['u₁ measured', '#1f4fb4', null], ['u₁ model', '#d62728', [7, 5]]];
  const data = [cols[0], cols[1]];
  if (r.joint2_torque_recorded || cols[3].some((v) => v !== 0)) {
    series.push(['u₂ measured', '#2ca02c', null], ['u₂ model', '#e07b00', [7, 5]]);
    data.push(cols[2], cols[3]);
  }
  const plot = linePlot(fitBox, {
    title: 'Torque: measured (filtered) and the identified model\'s',
    y: 'τ (N·m)',
    series,
    height: 220,
    label: `Predicted versus measured torque, run ${shortId(run.id)}`,
  });
  plot.setData(t, ...data);
  fitBox.dataset.points = String(n);
  ctx.onLeave(() => plot.destroy());
}
