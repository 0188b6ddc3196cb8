// The live view of a session: the three panels fed by the WebSocket stream, the design
// model's one-step prediction error (the residual: how far the plant departs from the
// model the controller was designed on), the drawing of the links, the run's progress,
// and the loop's statistics. On opening, the recorded
// samples of the session's current or last run fill the plots, so coming back to the view
// shows that run rather than empty axes (the stream only carries what happens from then on).
//
// Bounded by construction: the server decimates to about DISPLAY_HZ samples per simulated
// second, each sample goes into preallocated rings of WINDOW_S × DISPLAY_HZ rows, and the
// plots are redrawn at most REDRAW_HZ times a second from the rings — however long the
// run, the page holds the same arrays.

import * as api from '../api.js';
import { h, fmt } from '../dom.js';
import { Ring } from '../ring.js';
import { Stream } from '../stream.js';
import { threePanels, linePlot } from '../plots.js';
import { PendulumDrawing } from '../drawing.js';
import { parseNumber } from '../forms.js';

/** Seconds of simulated time the live plots show. */
export const WINDOW_S = 30;
/** Samples per simulated second kept for display (the server decimates to this). */
export const DISPLAY_HZ = 100;
/** Plot redraws per wall second, at most. */
const REDRAW_HZ = 20;
/** Messages per second the server batches the stream into. */
const BATCH_HZ = 25;
/** Longest run whose recording is fetched to fill the window on opening (2 min at 1 kHz,
 *  about 32 MB of CSV: the samples route has no time range, so the whole run comes). */
const MAX_RECORDED_SAMPLES = 120_000;

const T = 0;
const TH1 = 1;
const R1 = 2;
const TH2 = 3;
const U = 4;
/** The step index k, to merge recorded samples with streamed ones. */
const K = 5;
const COLUMNS = 6;
/** The residual ring's columns: t and the speed components of e_k (the angles' are a
 *  period's worth smaller, Δθ ≈ Δω·Tₛ/2). */
const RES_COLUMNS = 3;

/** The loop's counters (GET …/stats) as a student reads them: label, unit, what it counts. */
const STATS = [
  ['steps', 'control steps', '', 'Control periods the loop has run in this run.'],
  ['misses', 'late steps', '', 'Steps that ended after their period was over, plus periods skipped when the loop fell too far behind.'],
  ['p99', 'step period, p99', 'µs', '99 % of the times between two step starts are at most this; the target is Tₛ divided by the real-time factor.'],
  ['late', 'start delay, p99', 'µs', '99 % of the steps started at most this long after their deadline.'],
  ['drops', 'live samples lost', '', 'Samples the control loop could not hand to the live feeds (these plots, zenoh, Foxglove) because their queue was full. The recording keeps every sample.'],
  ['stream', 'plot updates skipped', '', 'Updates the server skipped for this page because the page (or its network) did not read them fast enough: the plots have a gap there; the recording has none.'],
  ['backlog', 'waiting to be saved', '', 'Batches of samples the recorder has still to write to disk; none is ever dropped.'],
];

export class LivePanel {
  constructor(ctx, info, { onEvent }) {
    this.ctx = ctx;
    this.info = info;
    this.onEvent = onEvent;
    this.ring = new Ring(WINDOW_S * DISPLAY_HZ, COLUMNS);
    this.row = new Float64Array(COLUMNS);
    this.resRing = new Ring(WINDOW_S * DISPLAY_HZ, RES_COLUMNS);
    this.resRow = new Float64Array(RES_COLUMNS);
    this.residuals = 0;
    this.dirty = false;
    this.lastDraw = 0;
    this.raf = 0;
    this.frames = 0;
    this.samples = 0;
    this.lastK = -1;
    this.lastResK = -1;
    this.redraws = 0;
    this.el = h('section.live-col', { 'aria-label': 'Live run' });
    this.plotBox = h('div.plot-box');
    this.residualBox = h('div.plot-box.residual-plot');
    this.drawing = new PendulumDrawing(250, info.config.params.l1, info.config.params.l2);
    this.readout = {};
    const cell = (key, label, unit) => {
      this.readout[key] = h('dd', { dataset: { live: key } }, '—');
      return [h('dt', label, unit ? h('span.unit', ` (${unit})`) : null), this.readout[key]];
    };
    this.streamState = h('p.stream-state', { role: 'status' }, 'connecting…');
    this.stats = {};
    const stat = ([key, label, unit, what]) => {
      this.stats[key] = h('dd', { dataset: { stat: key }, title: what }, '—');
      return [h('dt', { title: what }, label, unit ? h('span.unit', ` (${unit})`) : null), this.stats[key]];
    };
    const refControl = ctx.canOperate ? this.referenceControl() : null;
    this.progress = h('progress.run-progress', { max: info.config.maneuver.duration_s, value: 0, 'aria-label': 'Run time' });
    this.progressText = h('span.progress-text', { dataset: { progress: '' } });
    this.el.append(
      h('div.progress-row', h('span.progress-label', 'Run time'), this.progress, this.progressText),
      this.plotBox,
      this.residualBox,
      h('div.side',
        h('figure.drawing', this.drawing.canvas, h('figcaption', 'Links 1 (blue) and 2 (orange); dashed: reference θ₁')),
        h('div.numbers',
          h('dl.readout', cell('t', 't', 's'), cell('theta1', 'θ₁', 'rad'), cell('r1', 'r₁', 'rad'), cell('theta2', 'θ₂', 'rad'), cell('u', 'u', 'N·m'), cell('residual', 'residual ω₂', 'rad/s')),
          refControl,
          h('h3', 'Loop'),
          h('dl.stats', STATS.map(stat)),
          // A tooltip needs a mouse; on a touch screen this is where the words are.
          h('details.stats-help', h('summary', 'What do these count?'),
            h('dl', STATS.map(([, label, , what]) => [h('dt', label), h('dd', what)]))),
          this.streamState)));
    this.showProgress(NaN);
    this.drawing.draw(info.config.maneuver.initial[0], info.config.maneuver.initial[2], info.config.maneuver.final[0], 0);
  }

  /** Moves the final reference of the running controller (WebSocket `set_reference`). */
  referenceControl() {
    const input = h('input#live-ref', { type: 'text', inputmode: 'decimal', name: 'theta1', 'aria-describedby': 'live-ref-help', autocomplete: 'off' });
    const help = h('p.help#live-ref-help', 'New final θ₁ (rad) for the running controller');
    const btn = h('button', { type: 'submit' }, 'Set reference');
    const f = h('form.ref-form', { 'aria-label': 'Set reference' }, h('label', { for: 'live-ref' }, 'final θ₁ (rad)'), input, btn, help);
    f.addEventListener('submit', (e) => {
      e.preventDefault();
      const v = parseNumber(input.value);
      if (typeof v !== 'number' || !Number.isFinite(v)) { help.textContent = 'must be a number (pi allowed: 3*pi/4)'; return; }
      help.textContent = 'New final θ₁ (rad) for the running controller';
      if (!this.stream || !this.stream.send({ type: 'set_reference', theta1: v })) help.textContent = 'the stream is not connected';
    });
    this.refForm = f;
    return f;
  }

  configure(info) {
    this.info = info;
    this.drawing.setLengths(info.config.params.l1, info.config.params.l2);
    this.progress.max = info.config.maneuver.duration_s;
    this.showProgress(this.ring.last(T));
  }

  /** Simulated time against the maneuver's duration (NaN: no sample yet). */
  showProgress(t) {
    const duration = this.info.config.maneuver.duration_s;
    const now = Number.isFinite(t) ? t : 0;
    this.progress.max = duration;
    this.progress.value = Math.min(now, duration);
    this.progressText.textContent = `${now.toFixed(1)} / ${fmt(duration, 4)} s`;
  }

  state(info) {
    this.info = info;
    if (this.refForm) this.refForm.hidden = !(info.state === 'running' || info.state === 'paused');
  }

  start() {
    this.plots = threePanels(this.plotBox, { windowS: WINDOW_S, height: 165, label: 'Live' });
    this.residualPlot = linePlot(this.residualBox, {
      title: 'Residual: measured − design model\'s one-step prediction',
      y: 'e (rad/s)',
      series: [['ω₁', '#1f4fb4', null], ['ω₂', '#d62728', null]],
      height: 150,
      windowS: WINDOW_S,
      label: 'Live residual of the design model (speeds; 0 when the plant is the design)',
    });
    const ts = this.info.config.loop.ts;
    const decimation = Math.max(1, Math.round(1 / (ts * DISPLAY_HZ)));
    this.decimation = decimation;
    this.stream = new Stream(this.info.id, { batchHz: BATCH_HZ, decimation, fields: 'k,t,x,r,u,residual' }, {
      frames: (m) => this.frames_(m),
      event: (m) => {
        if (m.event === 'run_started') {
          this.runId = m.run || null;
          this.reset();
        }
        this.onEvent(m);
      },
      dropped: (n) => { this.stats.stream.textContent = String(n); },
      reply: (m) => {
        if (m.type === 'error') this.streamState.textContent = `stream: ${m.message}`;
        if (m.type === 'ack' && m.command === 'set_reference' && this.refForm) {
          this.refForm.querySelector('.help').textContent = 'Reference moved.';
        }
      },
      status: (text, ok) => {
        this.streamState.textContent = text;
        this.streamState.classList.toggle('bad', !ok);
      },
    });
    this.empty();
    this.stream.open();
    this.state(this.info);
    const tick = (now) => {
      this.raf = requestAnimationFrame(tick);
      if (!this.dirty || now - this.lastDraw < 1000 / REDRAW_HZ) return;
      this.lastDraw = now;
      this.dirty = false;
      this.redraw();
    };
    this.raf = requestAnimationFrame(tick);
    this.statsTimer = setInterval(() => this.pollStats(), 1000);
    this.pollStats();
    this.online = () => { if (this.stream) this.stream.reconnectNow(); };
    window.addEventListener('pendulab:online', this.online);
    this.runId = this.info.run_id || null;
    if (this.runId) this.loadRecorded(this.runId);
  }

  /** Fills the window with the last WINDOW_S seconds recorded of run `runId`, before what
   *  the stream has brought meanwhile. */
  async loadRecorded(runId) {
    let text;
    try {
      const run = await api.get(`/api/v1/runs/${api.seg(runId)}`);
      if (run.samples > MAX_RECORDED_SAMPLES) {
        this.drawLastFrame();
        return;
      }
      const resp = await api.raw('GET', `/api/v1/runs/${api.seg(runId)}/samples?format=csv`, { accept: 'text/csv' });
      text = await resp.text();
    } catch {
      return; // no recording (yet): the stream fills the plots as before
    }
    if (this.runId !== runId || !this.plots) return; // another run started, or the view left
    const recorded = recordedWindow(text, this.decimation, WINDOW_S);
    if (recorded.length === 0) return;
    const ring = this.ring;
    const streamed = ring.len ? ring.ordered() : null;
    const firstStreamedK = streamed ? streamed[K][0] : Infinity;
    ring.clear();
    for (const row of recorded) if (row[K] < firstStreamedK) ring.push(row);
    if (streamed) {
      for (let i = 0; i < streamed[0].length; i++) {
        for (let c = 0; c < COLUMNS; c++) this.row[c] = streamed[c][i];
        ring.push(this.row);
      }
    }
    this.lastK = ring.last(K);
    this.dirty = true;
  }

  /** Only where the run was last: the drawing, from GET …/state. */
  drawLastFrame() {
    api.get(`/api/v1/sessions/${api.seg(this.info.id)}/state`).then((f) => {
      if (f.x && this.ring.len === 0) {
        this.drawing.draw(f.x[0], f.x[2], f.r ? f.r[0] : NaN, f.u || 0);
        this.drawing.canvas.dataset.draws = String(this.drawing.draws);
      }
    }).catch(() => {});
  }

  /** No samples yet: the axes of the whole window, so the page reads as a plot. */
  empty() {
    const t = [0, WINDOW_S];
    const none = [null, null];
    this.plots.setData(t, none, none, none, none);
    if (this.residualPlot) this.residualPlot.setData(t, none, none);
  }

  reset() {
    this.ring.clear();
    this.resRing.clear();
    this.lastK = -1;
    this.lastResK = -1;
    this.dirty = true;
  }

  frames_(m) {
    this.frames++;
    const ring = this.ring;
    const row = this.row;
    for (const s of m.samples) {
      // A new run (or a reset) starts k again: the old window goes.
      if (s.k !== undefined && s.k <= this.lastK) ring.clear();
      this.lastK = s.k === undefined ? this.lastK : s.k;
      row[T] = s.t;
      row[TH1] = s.x[0];
      row[R1] = s.r ? s.r[0] : NaN;
      row[TH2] = s.x[2];
      row[U] = s.u;
      row[K] = s.k === undefined ? NaN : s.k;
      ring.push(row);
      this.samples++;
      if (s.residual) {
        if (s.k !== undefined && s.k <= this.lastResK) this.resRing.clear();
        this.lastResK = s.k;
        this.resRow[0] = s.t;
        this.resRow[1] = s.residual[1];
        this.resRow[2] = s.residual[3];
        this.resRing.push(this.resRow);
        this.residuals++;
      }
    }
    this.dirty = true;
  }

  redraw() {
    const ring = this.ring;
    if (ring.len > 0) {
      const [t, th1, r1, th2, u] = ring.ordered();
      this.plots.setData(t, th1, r1, th2, u);
      const lt = ring.last(T);
      this.drawing.draw(ring.last(TH1), ring.last(TH2), ring.last(R1), ring.last(U));
      this.drawing.canvas.dataset.draws = String(this.drawing.draws);
      this.readout.t.textContent = lt.toFixed(2);
      // For tests and the curious: how much has streamed in, against what is held.
      this.plotBox.dataset.received = String(this.samples);
      this.plotBox.dataset.held = String(ring.len);
      this.plotBox.dataset.redraws = String(++this.redraws);
      this.readout.theta1.textContent = ring.last(TH1).toFixed(4);
      this.readout.r1.textContent = ring.last(R1).toFixed(4);
      this.readout.theta2.textContent = ring.last(TH2).toFixed(4);
      this.readout.u.textContent = ring.last(U).toFixed(4);
      this.showProgress(lt);
      if (this.resRing.len > 0) {
        const [rt, e1, e2] = this.resRing.ordered();
        this.residualPlot.setData(rt, e1, e2);
        this.readout.residual.textContent = this.resRing.last(2).toPrecision(3);
        this.residualBox.dataset.residuals = String(this.residuals);
        this.residualBox.dataset.lastOmega2 = String(this.resRing.last(2));
      }
    } else {
      this.empty();
      this.showProgress(NaN);
    }
  }

  async pollStats() {
    try {
      const st = await api.get(`/api/v1/sessions/${api.seg(this.info.id)}/stats`);
      this.stats.steps.textContent = String(st.steps);
      this.stats.misses.textContent = String(st.deadline_misses + (st.skipped_periods || 0));
      this.stats.misses.title = `${st.deadline_misses} late steps, ${st.skipped_periods || 0} skipped periods`;
      this.stats.p99.textContent = fmt(st.period_us.p99, 4);
      this.stats.p99.title = `target ${fmt(st.target_period_us, 4)} µs, p50 ${fmt(st.period_us.p50, 4)}, max ${fmt(st.period_us.max, 4)}`;
      this.stats.late.textContent = fmt(st.lateness_us.p99, 4);
      this.stats.drops.textContent = String(st.queue_drops);
      this.stats.backlog.textContent = String(st.recorder_backlog);
      if (this.stats.stream.textContent === '—') this.stats.stream.textContent = '0';
    } catch { /* the next poll tries again */ }
  }

  stop() {
    window.removeEventListener('pendulab:online', this.online);
    cancelAnimationFrame(this.raf);
    clearInterval(this.statsTimer);
    if (this.stream) this.stream.close();
    if (this.plots) this.plots.destroy();
    if (this.residualPlot) this.residualPlot.destroy();
    this.plots = null;
    this.residualPlot = null;
  }
}

/**
 * The rows [t, θ1, r1, θ2, u, k] of a run's CSV (`k,t,theta1,…,r_theta1,…,u`) that the live
 * window shows: the last `windowS` seconds, every `decimation`-th step, oldest first.
 */
export function recordedWindow(csv, decimation, windowS) {
  const lines = csv.split('\n');
  const head = lines[0].split(',');
  const col = (name) => head.indexOf(name);
  const at = { k: col('k'), t: col('t'), th1: col('theta1'), r1: col('r_theta1'), th2: col('theta2'), u: col('u') };
  if (Object.values(at).some((i) => i < 0)) return [];
  let end = lines.length - 1;
  while (end > 0 && lines[end].trim() === '') end--;
  if (end < 1) return [];
  const tEnd = Number(lines[end].split(',')[at.t]);
  const rows = [];
  for (let i = end; i >= 1; i--) {
    const f = lines[i].split(',');
    const t = Number(f[at.t]);
    if (t < tEnd - windowS) break;
    const k = Number(f[at.k]);
    if (k % decimation !== 0) continue;
    const row = new Float64Array(COLUMNS);
    row[T] = t;
    row[TH1] = Number(f[at.th1]);
    row[R1] = Number(f[at.r1]);
    row[TH2] = Number(f[at.th2]);
    row[U] = Number(f[at.u]);
    row[K] = k;
    rows.push(row);
  }
  return rows.reverse();
}
