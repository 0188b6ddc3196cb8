// The linear analysis of a session's configuration (GET …/analysis, at the maneuver's
// initial θ1): K, the closed-loop poles on the unit circle, controllability and
// observability; and u0 and K along the path, from POST /api/v1/analysis at each point of
// the gain schedule's grid (the same points the controller re-linearizes at).

import * as api from '../api.js';
import uPlot from '../../vendor/uplot/uPlot.esm.js';
import { h, mount, fmt, labelCells } from '../dom.js';
import { polePlot } from '../poles.js';

/** At most this many schedule points are analysed for the path plots. */
const MAX_PATH_POINTS = 40;

function matrix(rows, label) {
  return h('table.matrix', { 'aria-label': label },
    h('tbody', rows.map((r) => h('tr', (Array.isArray(r) ? r : [r]).map((v) => h('td.num', fmt(v, 5)))))));
}

function complex([re, im]) {
  if (Math.abs(im) < 1e-12) return fmt(re, 6);
  return `${fmt(re, 6)} ${im < 0 ? '−' : '+'} ${fmt(Math.abs(im), 4)}i`;
}

/** The grid of linearization points from the initial to the final θ1. */
export function pathGrid(config) {
  const a = config.maneuver.initial[0];
  const b = config.maneuver.final[0];
  const step = config.maneuver.schedule.step_rad;
  const n = Math.max(1, Math.ceil(Math.abs(b - a) / step - 1e-9));
  const every = Math.max(1, Math.ceil((n + 1) / MAX_PATH_POINTS));
  const pts = [];
  for (let i = 0; i <= n; i += every) pts.push(i === n ? b : a + Math.sign(b - a) * i * step);
  if (pts[pts.length - 1] !== b) pts.push(b);
  return pts;
}

export async function renderAnalysis(body, ctx, info) {
  const box = h('div.analysis');
  mount(body, box);
  let an;
  try {
    an = await api.get(`/api/v1/sessions/${api.seg(info.id)}/analysis`);
  } catch (e) {
    mount(box, h('section.card', h('h2', 'Analysis'), h('p.error', e.message)));
    return;
  }
  const kNames = ['θ₁', 'ω₁', 'θ₂', 'ω₂'];
  const pathCard = h('section.card.path', h('h2', 'Along the path'), h('p.help', 'Analysing each point of the gain schedule…'));
  const polesBox = h('div.poles-box');
  mount(box,
    h('section.card.summary',
      h('h2', `At θ₁ = ${fmt(an.theta1, 5)} rad (${fmt(an.theta1 * 180 / Math.PI, 4)}°), controller ${an.controller}`),
      h('dl.facts',
        h('dt', 'u₀ (equilibrium torque)'), h('dd', { dataset: { an: 'u0' } }, `${fmt(an.u0, 5)} N·m`),
        h('dt', 'Tₛ'), h('dd', `${fmt(an.ts, 4)} s`),
        h('dt', 'controllability'), h('dd', { dataset: { an: 'ctrb' } }, `rank ${an.controllability_rank} of 4, condition ${fmt(an.controllability_condition, 4)}`),
        h('dt', 'observability'), h('dd', { dataset: { an: 'obsv' } }, `rank ${an.observability_rank} of 4, condition ${fmt(an.observability_condition, 4)}`),
        an.riccati_residual !== undefined ? [h('dt', 'Riccati residual'), h('dd', fmt(an.riccati_residual, 3))] : null),
      h('h3', 'Gain K (u = u₀ − K(x̂ − r))'),
      an.K.length
        ? h('table.matrix.gain', { 'aria-label': 'Gain K' },
          h('thead', h('tr', kNames.map((n) => h('th', { scope: 'col' }, `K ${n}`)))),
          h('tbody', h('tr', an.K.map((v) => h('td.num', { dataset: { an: 'K' } }, fmt(v, 5))))))
        : h('p', 'Open loop: no gain.'),
      h('h3', 'Closed-loop poles'),
      h('table.poles-table', { 'aria-label': 'Closed-loop poles' },
        h('thead', h('tr', h('th', 'z (eig Φ − ΓK)'), h('th', '|z|'), h('th', 's = ln z / Tₛ (1/s)'))),
        h('tbody', an.closed_loop_poles.map((z, i) => h('tr',
          h('td.num', complex(z)), h('td.num', fmt(Math.hypot(z[0], z[1]), 6)), h('td.num', complex(an.closed_loop_poles_s[i] || [NaN, 0])))))),
      h('p.help', `Open-loop poles of F (1/s): ${an.open_loop_poles_s.map(complex).join(', ')}`)),
    h('section.card', h('h2', 'Poles on the unit circle'), polesBox,
      h('p.help', 'Crosses: the poles at the initial θ₁; dots: at every other schedule point. Stable inside the circle.')),
    h('section.card.matrices', h('h2', 'Model at this point'),
      h('div.mats',
        h('div', h('h3', 'Φ'), matrix(an.Phi, 'Phi')), h('div', h('h3', 'Γ'), matrix(an.Gamma, 'Gamma')),
        h('div', h('h3', 'Kalman gain L'), matrix(an.kalman_gain, 'Kalman gain')))),
    pathCard);
  polesBox.append(polePlot([{ poles: an.closed_loop_poles, cls: 'now' }]));

  // Along the path: one analysis per schedule point.
  const grid = pathGrid(info.config);
  const results = [];
  try {
    for (const th of grid) {
      results.push(await api.post('/api/v1/analysis', { config: info.config, theta1: th }));
    }
  } catch (e) {
    mount(pathCard, h('h2', 'Along the path'),
      h('p.error', e.status === 401 || e.status === 403
        ? `Analysing the path needs a role that may POST /api/v1/analysis (${e.message}).`
        : e.message));
    return;
  }
  mount(polesBox, polePlot([
    { poles: results.slice(1).flatMap((r) => r.closed_loop_poles), cls: 'path' },
    { poles: an.closed_loop_poles, cls: 'now' },
  ]));
  const plotBox = h('div.path-plot');
  const table = h('table.path-table.stack', { 'aria-label': 'u0 and K along the path' },
    h('thead', h('tr', h('th', 'θ₁ (rad)'), h('th', 'u₀ (N·m)'), kNames.map((n) => h('th', `K ${n}`)), h('th', 'ctrb cond.'))),
    h('tbody', results.map((r) => h('tr', { dataset: { theta1: r.theta1 } }, h('td.num', fmt(r.theta1, 5)), h('td.num', fmt(r.u0, 5)),
      r.K.map((v) => h('td.num', fmt(v, 4))), h('td.num', fmt(r.controllability_condition, 3))))));
  labelCells(table);
  mount(pathCard, h('h2', `u₀ along the path (${results.length} schedule points)`), plotBox, h('details', h('summary', 'Values'), table));
  const width = Math.max(320, plotBox.clientWidth || 600);
  const xs = results.map((r) => r.theta1);
  const plot = new uPlot({
    title: 'Equilibrium torque u₀ along the path',
    width,
    height: 220,
    scales: { x: { time: false } },
    axes: [{ label: 'θ₁ (rad)' }, { label: 'u₀ (N·m)', size: 60 }],
    series: [{ label: 'θ₁' }, { label: 'u₀', stroke: '#1f4fb4', width: 2, points: { show: true, size: 5 } }],
  }, [xs, results.map((r) => r.u0)], plotBox);
  ctx.onLeave(() => plot.destroy());
}
