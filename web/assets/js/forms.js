// The configuration form, built from the server's OpenAPI schema: each field's range,
// default, enum and help text come from the component that the server validates with; the
// table below only adds a symbol, a unit and the order. A schema property the table does
// not know still gets a field (generic label), and a table entry the schema lacks is
// reported (`data-schema-drift` on the form, and in the console) instead of guessed.
//
// The server is the judge: values are sent as typed (only unparseable text is held back),
// and its 422 answer is shown next to each field it names (`params.m1`,
// `maneuver.initial[0]`, `controller.poles[2]`).

import { h, fmt } from './dom.js';
import { rich, plain } from './markup.js';
import * as schema from './schema.js';

/** Labels, units and order; everything else comes from the schema. Symbols and texts are
 *  written as the server's descriptions are (`code`, x_{sub}) and rendered alike. */
const PARAMS = {
  m1: { sym: 'm₁', unit: 'kg', text: 'mass of link 1' },
  m2: { sym: 'm₂', unit: 'kg', text: 'mass of link 2' },
  l1: { sym: 'l₁', unit: 'm', text: 'length of link 1' },
  l2: { sym: 'l₂', unit: 'm', text: 'length of link 2' },
  d1: { sym: 'd₁', unit: 'N·m·s', text: 'damping at joint O' },
  d2: { sym: 'd₂', unit: 'N·m·s', text: 'damping at joint A' },
  g: { sym: 'g', unit: 'm/s²', text: 'gravity' },
  i_o1: { sym: 'I_{O1}', unit: 'kg·m²', text: 'inertia of link 1 about O', placeholder: 'uniform rod' },
  i_g2: { sym: 'I_{G2}', unit: 'kg·m²', text: 'inertia of link 2 about its centre', placeholder: 'uniform rod' },
  r1: { sym: 'r₁', unit: 'm', text: 'centre of mass of link 1 from O', placeholder: 'l₁/2' },
  r2: { sym: 'r₂', unit: 'm', text: 'centre of mass of link 2 from A', placeholder: 'l₂/2' },
  cf1: { sym: 'cf₁', unit: 'N·m', text: 'Coulomb friction at O, cf₁·atan(k ω₁)' },
  cf2: { sym: 'cf₂', unit: 'N·m', text: 'Coulomb friction at A, on ω₂ − ω₁' },
  cf_k: { sym: 'k', unit: 's/rad', text: 'sharpness of the friction’s atan' },
  ir: { sym: 'I_r', unit: 'kg·m²', text: 'rotor inertia of each motor' },
  gr: { sym: 'gr', text: 'gear ratio of the motors' },
};

const CONTROLLER = {
  rho: { sym: 'ρ', text: 'state weight, Q₁ = ρHᵀH (eq. 30)' },
  eta: { sym: 'η', text: 'input weight, Q₂ = η (eq. 42)' },
  use_true_state: { sym: 'true state', text: 'feed the controller the true state instead of the EKF estimate' },
  plane: { sym: 'plane', text: 'poles given in the s- or z-plane' },
  poles: { sym: 'poles', text: 'desired closed-loop poles' },
  deadline_us: { sym: 'deadline', unit: 'µs', text: 'wait for the external torque' },
  fallback: { sym: 'fallback', text: 'when the external torque is late' },
  send_estimate: { sym: 'send x̂', text: 'publish the EKF estimate with each measurement' },
  u: { sym: 'u', unit: 'N·m', text: 'constant torque' },
  k_e: { sym: 'kₑ', text: 'swing-up energy gain, u = −kₑ(E − E_{top})ω₁' },
  k_p: { sym: 'kₚ', unit: 'N·m/rad', text: 'weak spring of link 1 toward upright' },
  k_v: { sym: 'kᵥ', unit: 'N·m·s/rad', text: 'damping on ω₁ while pumping' },
  speed_weight: { sym: 'w', text: 'speed weight added to the balance LQR’s Q₁' },
  catch_level: { sym: 'c_{in}', text: 'catch when the LQR cost-to-go falls below this' },
  release_level: { sym: 'c_{out}', text: 'swing up again above this (> c_{in})' },
  u_max_nm: { sym: 'u_{max}', unit: 'N·m', text: 'swing-up torque limit' },
  start: { sym: 'start', text: 'hanging at rest, or the maneuver’s initial state' },
  signal: { sym: 'signal', text: 'multisine or chirp around hanging, or a wide swing that separates friction from inertia' },
  amplitude_nm: { sym: 'u_{peak}', unit: 'N·m', text: 'peak excitation torque (the loop’s limit still applies)' },
  f_lo_hz: { sym: 'f_{lo}', unit: 'Hz', text: 'lowest excited frequency' },
  f_hi_hz: { sym: 'f_{hi}', unit: 'Hz', text: 'highest excited frequency (below a quarter of the sampling rate)' },
  level: { sym: 'level', text: 'swing: peak energy, as a fraction of the way from hanging to upright' },
  seed: { sym: 'seed', text: 'multisine phases from this seed (empty: Schroeder’s)' },
};

const KIND_LABELS = {
  lqr: 'LQR (true state)',
  lqg: 'LQG (EKF estimate)',
  pole_placement: 'Pole placement',
  open_loop: 'Open loop',
  external: 'External (your client)',
  swing_up: 'Swing-up (energy, then LQR catch)',
  trajectory_swing_up: 'Swing-up (optimised plan, TVLQR, LQR catch)',
  excitation: 'Excitation (for identification: multisine, chirp or wide swing)',
};

const MANEUVER = {
  initial: { sym: 'x(0)', items: [['θ₁(0)', 'rad'], ['ω₁(0)', 'rad/s'], ['θ₂(0)', 'rad'], ['ω₂(0)', 'rad/s']], text: 'initial state' },
  // The final state is an equilibrium: only θ1 is free (ω1 = 0, θ2 = π/2, ω2 = 0).
  final: { sym: 'θ₁ final', items: [['θ₁ final', 'rad']], only: [0], text: 'final reference (an equilibrium)' },
  duration_s: { sym: 'duration', unit: 's', text: 'length of the run' },
  schedule: {
    nested: {
      rule: { sym: 'schedule', text: 'how the reference moves along the path' },
      step_rad: { sym: 'step', unit: 'rad', text: 'grid step of the linearizations (≤ π/36)' },
      dwell_s: { sym: 'dwell', unit: 's', text: 'stage length' },
      rate_rad_s: { sym: 'ramp rate', unit: 'rad/s', text: 'reference speed of the ramp rule', placeholder: 'step / dwell' },
      settle_tol_rad: { sym: 'settle tol.', unit: 'rad', text: 'settle rule tolerance' },
    },
  },
};

const SENSOR = {
  noise_std_rad: { sym: 'σ', items: [['σ θ₁', 'rad'], ['σ θ₂', 'rad']], text: 'noise standard deviation' },
  seed: { sym: 'seed', text: 'noise seed (same seed, same run)' },
  velocity_noise_std_rad_s: { sym: 'σ ω', unit: 'rad/s', text: 'speed noise on the true state a true-state controller reads' },
  delay_steps: { sym: 'delay', unit: 'periods', text: 'measurement delay' },
};

const LOOP = {
  ts: { sym: 'Tₛ', unit: 's', text: 'sampling period' },
  substeps: { sym: 'sub-steps', text: 'RK4 steps per period' },
  u_max: { sym: 'u_{max}', unit: 'N·m', text: 'torque limit (saturation)', placeholder: 'none' },
  theta2_limit_rad: { sym: '|θ₂−π/2| max', unit: 'rad', text: 'safety envelope' },
  theta1_min_rad: { sym: 'θ₁ min', unit: 'rad', text: 'safety envelope: θ₁ range', placeholder: 'none' },
  theta1_max_rad: { sym: 'θ₁ max', unit: 'rad', text: 'safety envelope: θ₁ range', placeholder: 'none' },
  omega1_limit_rad_s: { sym: '|ω₁| max', unit: 'rad/s', text: 'safety envelope: speed limit', placeholder: 'none' },
  omega2_limit_rad_s: { sym: '|ω₂| max', unit: 'rad/s', text: 'safety envelope: speed limit', placeholder: 'none' },
};

const ACTUATOR = {
  response: { sym: 'k', text: 'first-order torque response, u ← u + k·(u_{cmd} − u) each period (1 = ideal)' },
  noise_std_nm: { sym: 'σ_u', unit: 'N·m', text: 'torque noise, added before the limit' },
};

const SECTIONS = [
  { key: 'params', title: 'Pendulum', component: 'PendulumParams', meta: PARAMS },
  { key: 'plant', title: 'Simulated truth', component: 'PlantParams', meta: PARAMS, apart: true },
  { key: 'controller', title: 'Controller', meta: CONTROLLER },
  { key: 'maneuver', title: 'Maneuver', component: 'Maneuver', meta: MANEUVER },
  { key: 'sensor', title: 'Sensors', component: 'SensorSpec', meta: SENSOR },
  { key: 'actuator', title: 'Motor', component: 'ActuatorSpec', meta: ACTUATOR },
  { key: 'loop', title: 'Loop', component: 'LoopSpec', meta: LOOP },
];

/** The parameters in which a configuration's simulated truth differs from its design
 *  model: `[name, design, truth]`, in the table's order; empty when they are the same (or
 *  there is no separate truth). */
export function plantDifferences(config) {
  if (!config || !config.plant) return [];
  // A member at its default is left out of the server's document: compare the defaults.
  let props = {};
  try { props = schema.component('PendulumParams').properties || {}; } catch { /* no schema yet */ }
  const value = (obj, n) => obj[n] ?? (props[n] && 'default' in schema.deref(props[n]) ? schema.deref(props[n]).default : null) ?? null;
  const names = [...new Set([...Object.keys(PARAMS), ...Object.keys(config.params), ...Object.keys(config.plant)])];
  return names
    .filter((n) => value(config.params, n) !== value(config.plant, n))
    .map((n) => [n, value(config.params, n), value(config.plant, n)]);
}

/** How a difference reads: `m₂ 0.5 → 0.55 kg`. */
export function describeDifference([name, design, truth]) {
  const m = PARAMS[name] || { sym: name };
  const v = (x) => (x === null ? 'default' : String(x));
  return `${plain(m.sym)} ${v(design)} → ${v(truth)}${m.unit ? ' ' + m.unit : ''}`;
}

/** Parses a number as people write angles: `0.3`, `-1e-3`, `pi/4`, `3π/4`, `3*pi/4`. */
export function parseNumber(text) {
  const src = String(text).trim().replace(/π/g, 'pi');
  if (src === '') return null;
  let i = 0;
  const peek = () => src[i];
  const ws = () => { while (src[i] === ' ') i++; };
  function atom() {
    ws();
    if (peek() === '(') { i++; const v = sum(); ws(); if (src[i++] !== ')') throw new Error(); return v; }
    if (peek() === '-') { i++; return -atom(); }
    if (peek() === '+') { i++; return atom(); }
    if (src.startsWith('pi', i)) { i += 2; return Math.PI; }
    const m = /^(\d+\.?\d*|\.\d+)(e[+-]?\d+)?/i.exec(src.slice(i));
    if (!m) throw new Error();
    i += m[0].length;
    let v = Number(m[0]);
    ws();
    if (src.startsWith('pi', i)) { i += 2; v *= Math.PI; } // 3pi
    return v;
  }
  function product() {
    let v = atom();
    for (;;) {
      ws();
      if (peek() === '*') { i++; v *= atom(); } else if (peek() === '/') { i++; v /= atom(); } else return v;
    }
  }
  function sum() {
    let v = product();
    for (;;) {
      ws();
      if (peek() === '+') { i++; v += product(); } else if (peek() === '-') { i++; v -= product(); } else return v;
    }
  }
  try {
    const v = sum();
    ws();
    if (i !== src.length || Number.isNaN(v)) return undefined;
    return v;
  } catch {
    return undefined;
  }
}

/** `3π/4` for 2.356194490192345 when that text parses back to the very same double (so
 *  an untouched field sends exactly what the server holds); the decimal otherwise. */
export function piForm(v) {
  if (typeof v !== 'number' || !Number.isFinite(v) || v === 0) return String(v);
  for (const d of [1, 2, 3, 4, 6, 8, 12, 18, 36, 180, 1620]) {
    const k = Math.round((v * d) / Math.PI);
    if (k === 0 || Math.abs(k) > 4 * d) continue;
    const text = `${k === 1 ? '' : k === -1 ? '-' : k}π${d === 1 ? '' : '/' + d}`;
    if (parseNumber(text) === v) return text;
  }
  return String(v);
}

let uid = 0;

/** The configuration form of a session (or of a session to be created). */
export class ConfigForm {
  /**
   * @param {object} o
   * @param {string} o.submitLabel  the button's text
   * @param {(patch: object) => Promise<void>} o.onSubmit  sends the document; throws ApiError
   * @param {boolean} o.readOnly  observers: every input disabled, no button
   */
  /** `truth: false` leaves out the simulated truth (a creation body's `plant` names the
   *  rig instead; the truth is set on the session afterwards). */
  constructor({ submitLabel, onSubmit, readOnly, idPrefix, truth = true }) {
    this.onSubmit = onSubmit;
    this.truth = truth;
    this.readOnly = !!readOnly;
    this.prefix = idPrefix || `cf${++uid}`;
    this.fields = new Map(); // path -> {input(s), get(), set(v), wrap, errEl}
    this.drift = [];
    this.config = null;
    this.kind = null;
    /** What was last in each controller field (`controller.rho`, `controller.poles[0].re`),
     *  across controller switches: a kind with the same field shows it again, and one
     *  without it keeps it for the way back. */
    this.typed = new Map();
    this.errorList = h('ul.form-errors', { role: 'alert', 'aria-live': 'assertive' });
    this.status = h('p.form-status', { role: 'status', 'aria-live': 'polite' });
    this.controllerBox = h('div.controller-fields');
    this.kindSelect = null;
    this.el = h('form.config', { novalidate: true, 'aria-label': 'Session configuration' });
    this.el.addEventListener('submit', (e) => { e.preventDefault(); this.submit(); });
    this.build(submitLabel);
  }

  build(submitLabel) {
    for (const sec of SECTIONS) {
      if (sec.apart && !this.truth) continue;
      const fs = h('fieldset.section', { dataset: { section: sec.key } }, h('legend', sec.title));
      if (sec.key === 'controller') {
        fs.append(this.buildKindSelect(), this.controllerBox);
      } else if (sec.apart) {
        this.buildPlant(fs, sec);
      } else {
        this.addProperties(fs, sec.key, schema.component(sec.component), sec.meta);
      }
      this.el.append(fs);
    }
    const pacing = h('fieldset.section', { dataset: { section: 'pacing' } }, h('legend', 'Pacing'));
    const rtf = schema.component('SessionConfig').properties.real_time_factor;
    pacing.append(this.scalarField('real_time_factor', rtf, { sym: 'real-time factor', unit: '×', text: '1 = real time, 2 = twice as fast' }));
    const commands = schema.component('SessionConfig').properties.commands;
    if (commands) {
      this.addProperties(pacing, 'commands', schema.deref(commands), {
        zenoh: { sym: 'zenoh', text: 'accept e-stop, torque and reference over zenoh (its puts carry no token)' },
      });
    }
    this.el.append(pacing);
    if (this.drift.length) {
      this.el.dataset.schemaDrift = this.drift.join(' ');
      console.error('form fields the server schema does not have:', this.drift);
    }
    this.submitBtn = h('button.primary', { type: 'submit' }, submitLabel);
    this.el.append(this.errorList, this.status);
    if (!this.readOnly) this.el.append(h('div.form-actions', this.submitBtn));
  }

  /** The simulated truth: off, the plant is the design model itself; on, its own
   *  parameters, first a copy of the design's. The controller and the EKF never see it. */
  buildPlant(fs, sec) {
    const id = `${this.prefix}-plant-apart`;
    const box = h('input', { id, type: 'checkbox', name: 'plant', dataset: { field: 'plant' }, 'aria-describedby': `${id}-help` });
    const inner = h('div.plant-fields');
    this.plantDiff = h('p.plant-diff', { role: 'status' });
    const err = h('p.field-error', { id: `${id}-err` });
    fs.append(
      h('div.field.field-bool', h('label', { for: id }, box, ' the simulated pendulum differs from the design model')),
      h('p.help', { id: `${id}-help` }, 'The controller and the estimator are designed on “Pendulum”; the simulator integrates these. A rig is its own truth and ignores them.'),
      this.plantDiff, inner, err);
    this.addProperties(inner, sec.key, schema.component(sec.component), sec.meta);
    const sync = () => { inner.hidden = !box.checked; };
    box.addEventListener('change', () => {
      // Ticked, the truth starts as the design as it stands in the form.
      if (box.checked) {
        for (const name of Object.keys(PARAMS)) {
          const from = this.fields.get(`params.${name}`);
          const to = this.fields.get(`plant.${name}`);
          if (from && to && from.input && to.input) to.input.value = from.input.value;
        }
      }
      sync();
    });
    this.plantBox = box;
    this.syncPlant = sync;
    this.fields.set('plant', { input: box, errEl: err, wrap: fs, composite: true, skipFill: true, get: () => LEAVE_OUT, set: () => {} });
    sync();
  }

  buildKindSelect() {
    const id = `${this.prefix}-controller-kind`;
    const variants = schema.controllerVariants();
    this.variants = new Map(variants.map((v) => [v.kind, v]));
    for (const k of Object.keys(CONTROLLER)) {
      if (!variants.some((v) => k in v.schema.properties)) this.drift.push(`controller.${k}`);
    }
    for (const v of variants) if (!(v.kind in KIND_LABELS)) this.drift.push(`controller.kind=${v.kind}`);
    const help = h('p.help', { id: `${id}-help` });
    const sel = h('select', { id, name: 'controller.kind', 'aria-describedby': `${id}-help ${id}-err` },
      variants.map((v) => h('option', { value: v.kind }, KIND_LABELS[v.kind] || v.kind)));
    sel.addEventListener('change', () => {
      this.renderController(sel.value, null);
      help.replaceChildren(...rich(this.variants.get(sel.value).description));
    });
    this.kindSelect = sel;
    this.kindHelp = help;
    const err = h('p.field-error', { id: `${id}-err` });
    this.fields.set('controller.kind', { input: sel, errEl: err, wrap: null, get: () => sel.value, set: (v) => { sel.value = v; } });
    return h('div.field.field-kind', h('label', { for: id }, 'Controller'), sel, help, err);
  }

  /** The fields of the chosen controller variant, filled from `spec`, else from what was
   *  typed in a field of the same name before, else from the schema defaults. */
  renderController(kind, spec) {
    for (const [p, f] of [...this.fields]) {
      if (!p.startsWith('controller.') || p === 'controller.kind') continue;
      if (f.input) this.typed.set(p, f.input.type === 'checkbox' ? f.input.checked : f.input.value);
      this.fields.delete(p);
    }
    this.kind = kind;
    this.controllerBox.replaceChildren();
    const v = this.variants.get(kind);
    if (!v) return;
    const props = { ...v.schema.properties };
    delete props.kind;
    this.addProperties(this.controllerBox, 'controller', { properties: props }, CONTROLLER, spec || {});
    if (!spec) {
      for (const [p, f] of this.fields) {
        if (!f.input || !this.typed.has(p)) continue;
        const v = this.typed.get(p);
        if (f.input.type === 'checkbox') f.input.checked = v;
        else f.input.value = v;
        // The field's own listeners redo its hint (degrees, range) or its help.
        f.input.dispatchEvent(new Event(f.input.tagName === 'SELECT' ? 'change' : 'input'));
      }
    }
    this.applyDisabled();
  }

  /** One field per property of `s` under `prefix`; matrices are left to the API. */
  addProperties(parent, prefix, s, meta, values) {
    const props = s.properties || {};
    const order = [...Object.keys(meta).filter((k) => {
      if (meta[k] && !(k in props) && prefix !== 'controller') this.drift.push(`${prefix}.${k}`);
      return k in props;
    }), ...Object.keys(props).filter((k) => !(k in meta))];
    const skipped = [];
    for (const name of order) {
      const ps = props[name];
      const m = meta[name] || { sym: name, text: (ps.description || '').split('\n')[0] };
      const path = `${prefix}.${name}`;
      const t = schema.baseType(ps);
      const d = schema.deref(ps);
      if (m.nested) {
        const sub = h('div.nested');
        this.addProperties(sub, path, d, m.nested, values && values[name]);
        parent.append(sub);
      } else if (name === 'poles') {
        parent.append(this.polesField(path, d, m));
      } else if (t === 'array' && d.items && schema.baseType(d.items) === 'array') {
        skipped.push(name);
      } else if (t === 'array') {
        parent.append(this.arrayField(path, d, m));
      } else if (t === 'boolean') {
        parent.append(this.boolField(path, d, m));
      } else if (t === 'enum' || t === 'string') {
        parent.append(this.enumField(path, d, m));
      } else if (t === 'number' || t === 'integer') {
        parent.append(this.scalarField(path, ps, m));
      } else {
        skipped.push(name);
      }
      if (values && name in values && this.fields.has(path)) this.fields.get(path).set(values[name]);
      else if (values && 'default' in d && this.fields.has(path)) this.fields.get(path).set(d.default);
    }
    if (skipped.length) {
      parent.append(h('p.help.skipped', `${skipped.join(', ')}: the paper's defaults (eqs. 43–44) unless set through the API.`));
    }
  }

  fieldId(path) {
    return `${this.prefix}-${path.replace(/[^a-zA-Z0-9_]+/g, '-')}`;
  }

  /** A number (or null when the schema allows it) with its unit and range. */
  scalarField(path, ps, m) {
    const d = schema.deref(ps);
    const id = this.fieldId(path);
    const r = schema.range(d);
    const rangeText = schema.describeRange(r, m.sym);
    const integer = schema.baseType(d) === 'integer';
    const input = h('input', {
      id, name: path, type: 'text', inputmode: integer ? 'numeric' : 'decimal', autocomplete: 'off',
      spellcheck: 'false', placeholder: m.placeholder || (schema.nullable(d) ? 'none' : ''),
      'aria-describedby': `${id}-help ${id}-err`, dataset: { field: path },
    });
    const err = h('p.field-error', { id: `${id}-err` });
    const hint = h('span.hint');
    const help = h('p.help', { id: `${id}-help`, title: plain(d.description || '') },
      rich([m.text, rangeText && ` · ${rangeText}${m.unit ? ' ' + m.unit : ''}`].filter(Boolean).join('')), ' ', hint);
    const nullOk = schema.nullable(d);
    // A member the configuration leaves out holds its default on the server; left empty
    // here it stays out of the document, so the merge keeps it. Emptied after a value was
    // shown, it is an error: a value is needed.
    let shown = false;
    const get = () => {
      const v = parseNumber(input.value);
      if (v === null) {
        if (nullOk) return null;
        if (!shown) return LEAVE_OUT;
        throw new FieldParseError(path, 'a value is needed');
      }
      if (v === undefined) throw new FieldParseError(path, 'must be a number (pi and π allowed: 3*pi/4)');
      if (integer && !Number.isInteger(v)) throw new FieldParseError(path, 'must be a whole number');
      return v;
    };
    const update = () => {
      const v = parseNumber(input.value);
      const angle = m.unit === 'rad' && typeof v === 'number' && Number.isFinite(v);
      const out = typeof v === 'number' && !schema.inRange(v, r);
      hint.textContent = (angle ? `= ${fmt(v * 180 / Math.PI, 4)}°` : '') + (out ? ' (outside the range)' : '');
      hint.classList.toggle('warn', out);
    };
    input.addEventListener('input', update);
    const angular = m.unit === 'rad' || m.unit === 'rad/s';
    const set = (v) => {
      shown = v !== null && v !== undefined;
      input.value = shown ? (angular ? piForm(v) : String(v)) : '';
      update();
    };
    this.fields.set(path, { input, errEl: err, get, set, wrap: null });
    const wrap = h('div.field', { dataset: { path } },
      h('label', { for: id }, h('span.sym', rich(m.sym)), m.unit ? h('span.unit', ` (${m.unit})`) : null),
      input, help, err);
    this.fields.get(path).wrap = wrap;
    return wrap;
  }

  /** A fixed-length array of numbers; `m.only` shows a subset (the rest is kept as it was). */
  arrayField(path, d, m) {
    const n = d.minItems || (m.items ? m.items.length : 0);
    const shown = m.only || [...Array(n).keys()];
    const group = h('fieldset.field.array', { dataset: { path } }, h('legend', rich(m.text || m.sym)));
    const parts = [];
    for (const i of shown) {
      const [sym, unit] = (m.items && m.items[m.only ? m.only.indexOf(i) : i]) || [`${m.sym}[${i}]`, ''];
      const sub = this.scalarField(`${path}[${i}]`, d.items || { type: 'number' }, { sym, unit, text: '' });
      parts.push([i, this.fields.get(`${path}[${i}]`)]);
      group.append(sub);
    }
    let current = Array(n).fill(0);
    const err = h('p.field-error', { id: `${this.fieldId(path)}-err` });
    group.append(err);
    this.fields.set(path, {
      errEl: err, wrap: group, composite: true,
      get: () => {
        const out = current.slice();
        for (const [i, f] of parts) out[i] = f.get();
        return out;
      },
      set: (arr) => {
        if (!Array.isArray(arr)) return;
        current = arr.slice();
        for (const [i, f] of parts) f.set(arr[i]);
      },
    });
    return group;
  }

  boolField(path, d, m) {
    const id = this.fieldId(path);
    const input = h('input', { id, name: path, type: 'checkbox', 'aria-describedby': `${id}-err`, dataset: { field: path } });
    const err = h('p.field-error', { id: `${id}-err` });
    const wrap = h('div.field.field-bool', { dataset: { path } },
      h('label', { for: id }, input, ' ', rich(m.text || m.sym)), err);
    this.fields.set(path, { input, errEl: err, wrap, get: () => input.checked, set: (v) => { input.checked = !!v; } });
    return wrap;
  }

  enumField(path, d, m) {
    const id = this.fieldId(path);
    const values = schema.enumValues(d);
    const help = h('p.help', { id: `${id}-help` });
    const input = h('select', { id, name: path, 'aria-describedby': `${id}-help ${id}-err`, dataset: { field: path } },
      values.map((v) => h('option', { value: v.value, title: plain(v.description.split('\n').join(' ')) }, v.value)));
    const sync = () => {
      const v = values.find((x) => x.value === input.value);
      help.replaceChildren(...(v ? rich(v.description.split('\n').join(' ')) : []));
    };
    input.addEventListener('change', sync);
    const err = h('p.field-error', { id: `${id}-err` });
    const wrap = h('div.field', { dataset: { path } }, h('label', { for: id }, rich(m.sym)), input, help, err);
    this.fields.set(path, { input, errEl: err, wrap, get: () => input.value, set: (v) => { input.value = v; sync(); } });
    return wrap;
  }

  /** Pole placement: four poles, re and im each. */
  polesField(path, d, m) {
    const group = h('fieldset.field.poles', { dataset: { path } }, h('legend', rich(m.text)));
    const rows = [];
    const poleSchema = schema.deref(d.items);
    for (let i = 0; i < 4; i++) {
      const re = this.scalarField(`${path}[${i}].re`, poleSchema.properties.re, { sym: `p${i + 1} re`, unit: '', text: '' });
      const im = this.scalarField(`${path}[${i}].im`, poleSchema.properties.im, { sym: `p${i + 1} im`, unit: '', text: '' });
      const err = h('p.field-error', { id: `${this.fieldId(path)}-${i}-err` });
      const row = h('div.pole-row', { dataset: { path: `${path}[${i}]` } }, re, im, err);
      this.fields.set(`${path}[${i}]`, { errEl: err, wrap: row, composite: true, get: () => null, set: () => {} });
      rows.push(i);
      group.append(row);
    }
    const err = h('p.field-error', { id: `${this.fieldId(path)}-err` });
    group.append(err);
    this.fields.set(path, {
      errEl: err, wrap: group, composite: true,
      get: () => rows.map((i) => ({ re: this.fields.get(`${path}[${i}].re`).get(), im: this.fields.get(`${path}[${i}].im`).get() ?? 0 })),
      set: (poles) => {
        if (!Array.isArray(poles)) return;
        rows.forEach((i) => {
          this.fields.get(`${path}[${i}].re`).set(poles[i] ? poles[i].re : '');
          this.fields.get(`${path}[${i}].im`).set(poles[i] ? poles[i].im : '');
        });
      },
    });
    return group;
  }

  /** Fills every field from a session's `config`, `real_time_factor` and `commands`. */
  fill(config, realTimeFactor, commands) {
    this.config = structuredClone(config);
    this.clearErrors();
    this.kindSelect.value = config.controller.kind;
    this.kindHelp.replaceChildren(...rich((this.variants.get(config.controller.kind) || {}).description || ''));
    this.renderController(config.controller.kind, config.controller);
    // Without a truth of its own, the plant's fields hold the design's, ready to differ.
    const doc = { ...config, plant: config.plant || config.params, real_time_factor: realTimeFactor, commands: commands || {} };
    for (const [path, f] of this.fields) {
      if (path.startsWith('controller.') || f.skipFill) continue;
      const v = lookup(doc, path);
      if (v !== undefined && (f.composite || !/\[\d+\]$/.test(path))) f.set(v);
    }
    if (!this.plantBox) return;
    this.plantBox.checked = !!config.plant;
    this.syncPlant();
    const diff = plantDifferences(config);
    this.plantDiff.textContent = !config.plant
      ? 'The simulator integrates the design model itself.'
      : diff.length
        ? `Differs from the design in ${diff.map(describeDifference).join(', ')}.`
        : 'A truth of its own, equal to the design model.';
    this.plantDiff.dataset.differences = String(diff.length);
  }

  /** The document the form describes: every part whole (a merge patch replaces each field). */
  document() {
    const errors = [];
    const out = {};
    const skipIndexed = (p) => /\[\d+\]/.test(p); // parts of an array or pole: read by their parent
    const apart = !!this.plantBox && this.plantBox.checked;
    for (const [path, f] of this.fields) {
      if (skipIndexed(path)) continue;
      if (!apart && path.startsWith('plant.')) continue;
      try {
        const v = f.get();
        if (v !== LEAVE_OUT) assign(out, path, v);
      } catch (e) {
        if (e instanceof FieldParseError) errors.push(e);
        else throw e;
      }
    }
    if (errors.length) throw new FormParseError(errors);
    // A merge patch's null removes the truth: the plant is the design again.
    if (this.plantBox && !apart) out.plant = null;
    return out;
  }

  /** Only what may change while a run goes on: the final θ1. */
  finalOnly() {
    const f = this.fields.get('maneuver.final');
    try {
      return { maneuver: { final: f.get() } };
    } catch (e) {
      throw new FormParseError([e]);
    }
  }

  async submit() {
    if (this.readOnly) return;
    this.clearErrors();
    let doc;
    try {
      doc = this.running ? this.finalOnly() : this.document();
    } catch (e) {
      if (e instanceof FormParseError) { this.showFieldErrors(e.errors); return; }
      throw e;
    }
    this.submitBtn.disabled = true;
    this.status.textContent = 'Sending…';
    try {
      await this.onSubmit(doc);
      this.status.textContent = 'Saved.';
    } catch (e) {
      this.status.textContent = '';
      this.showApiError(e);
    } finally {
      this.submitBtn.disabled = false;
    }
  }

  clearErrors() {
    this.errorList.replaceChildren();
    for (const f of this.fields.values()) {
      f.errEl.textContent = '';
      if (f.input) f.input.removeAttribute('aria-invalid');
      if (f.wrap) f.wrap.classList.remove('invalid');
    }
  }

  /** Shows each broken rule next to the field it names; rules for fields the form does not
   *  show (or a problem without fields) go to the list under the form. */
  showApiError(e) {
    const errs = e && e.fieldErrors && e.fieldErrors.length ? e.fieldErrors : null;
    if (!errs) {
      this.errorList.append(h('li', e && e.message ? e.message : String(e)));
      return;
    }
    this.showFieldErrors(errs.map((x) => ({ field: x.field, message: x.message })));
    if (e.problem && e.problem.status !== 422 && e.problem.detail) this.errorList.append(h('li', e.problem.detail));
  }

  showFieldErrors(errs) {
    let first = null;
    for (const { field, message } of errs) {
      const f = this.fields.get(field);
      if (!f) {
        this.errorList.append(h('li', h('code', field), `: ${message}`));
        continue;
      }
      f.errEl.textContent = message;
      if (f.input) f.input.setAttribute('aria-invalid', 'true');
      if (f.wrap) f.wrap.classList.add('invalid');
      first = first || f.input || (f.wrap && f.wrap.querySelector('input'));
    }
    if (first) first.focus();
  }

  /** Locks the form while a run goes on (only the final θ1 stays editable). */
  setRunning(running) {
    this.running = running;
    this.applyDisabled();
    this.submitBtn.textContent = running ? 'Move the final θ₁' : this.submitBtn.dataset.label || this.submitBtn.textContent;
  }

  applyDisabled() {
    if (!this.submitBtn.dataset.label) this.submitBtn.dataset.label = this.submitBtn.textContent;
    for (const el of this.el.querySelectorAll('input, select')) {
      const free = el.dataset.field === 'maneuver.final[0]';
      el.disabled = this.readOnly || (this.running && !free);
    }
  }
}

/** What a field left empty at its default gives: not part of the document. */
const LEAVE_OUT = Symbol('leave out');

class FieldParseError extends Error {
  constructor(field, message) { super(message); this.field = field; }
}

class FormParseError extends Error {
  constructor(errors) { super('form has errors'); this.errors = errors.map((e) => ({ field: e.field, message: e.message })); }
}

function lookup(obj, path) {
  let cur = obj;
  for (const part of path.split('.')) {
    if (cur === null || cur === undefined) return undefined;
    cur = cur[part];
  }
  return cur;
}

function assign(obj, path, value) {
  const parts = path.split('.');
  let cur = obj;
  for (const p of parts.slice(0, -1)) {
    if (typeof cur[p] !== 'object' || cur[p] === null) cur[p] = {};
    cur = cur[p];
  }
  cur[parts[parts.length - 1]] = value;
}
