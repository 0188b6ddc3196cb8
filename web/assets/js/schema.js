// The server's own OpenAPI document (GET /api/v1/openapi.json) as the source of every
// form's ranges, defaults, enums and help texts, so the page cannot drift from the API.

import { get } from './api.js';

let doc = null;

/** Loads the document once. */
export async function load() {
  if (!doc) doc = await get('/api/v1/openapi.json');
  return doc;
}

/** The document (after load()). */
export function document_() {
  return doc;
}

/** A component schema by name, e.g. `PendulumParams`. */
export function component(name) {
  const s = doc && doc.components && doc.components.schemas && doc.components.schemas[name];
  if (!s) throw new Error(`the server's OpenAPI document has no component ${name}`);
  return s;
}

/** Follows a `$ref` (local to the document). */
export function deref(s) {
  let seen = 0;
  while (s && s.$ref && seen++ < 16) {
    const name = s.$ref.replace('#/components/schemas/', '');
    s = { ...component(name), ...withoutRef(s) };
  }
  return s;
}

function withoutRef(s) {
  const { $ref, ...rest } = s;
  return rest;
}

/** The controller variants: [{kind, description, schema}] from ControllerSpec's oneOf. */
export function controllerVariants() {
  return (component('ControllerSpec').oneOf || []).map((v) => ({
    kind: v.properties.kind.const,
    description: v.description || '',
    schema: v,
  }));
}

/** The values of a string enum (a `oneOf` of consts or an `enum`), with descriptions. */
export function enumValues(s) {
  s = deref(s);
  if (Array.isArray(s.enum)) return s.enum.map((v) => ({ value: v, description: '' }));
  return (s.oneOf || []).filter((o) => 'const' in o).map((o) => ({ value: o.const, description: o.description || '' }));
}

/** Whether a property admits null (`type: ["number","null"]`). */
export function nullable(s) {
  return Array.isArray(s.type) && s.type.includes('null');
}

/** The base JSON type of a property (`number`, `integer`, `boolean`, `array`, …). */
export function baseType(s) {
  s = deref(s);
  if (Array.isArray(s.type)) return s.type.find((t) => t !== 'null');
  if (s.type) return s.type;
  if (s.oneOf || s.enum) return 'enum';
  return 'object';
}

/**
 * The range rule of a numeric property as the server states it: `{lo, loIncl, hi, hiIncl}`
 * (undefined bounds are open), and a checker.
 */
export function range(s) {
  const r = {};
  if (typeof s.exclusiveMinimum === 'number') { r.lo = s.exclusiveMinimum; r.loIncl = false; }
  if (typeof s.minimum === 'number') { r.lo = s.minimum; r.loIncl = true; }
  if (typeof s.exclusiveMaximum === 'number') { r.hi = s.exclusiveMaximum; r.hiIncl = false; }
  if (typeof s.maximum === 'number') { r.hi = s.maximum; r.hiIncl = true; }
  return r;
}

/** Whether `v` satisfies `r`. */
export function inRange(v, r) {
  if (!Number.isFinite(v)) return false;
  if (r.lo !== undefined && (r.loIncl ? v < r.lo : v <= r.lo)) return false;
  if (r.hi !== undefined && (r.hiIncl ? v > r.hi : v >= r.hi)) return false;
  return true;
}

/** `0 < m₁ ≤ 1000` for a range and a symbol. */
export function describeRange(r, sym) {
  const lo = r.lo === undefined ? '' : `${num(r.lo)} ${r.loIncl ? '≤' : '<'} `;
  const hi = r.hi === undefined ? '' : ` ${r.hiIncl ? '≤' : '<'} ${num(r.hi)}`;
  if (!lo && !hi) return '';
  return `${lo}${sym}${hi}`;
}

function num(v) {
  const pis = v / Math.PI;
  for (const d of [1, 2, 4, 36]) {
    const n = pis * d;
    if (Math.abs(n - Math.round(n)) < 1e-9 && Math.round(n) !== 0 && Math.abs(v) > 0.05) {
      const k = Math.round(n);
      return `${k === 1 ? '' : k}π${d === 1 ? '' : '/' + d}`;
    }
  }
  if (Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-3 && v !== 0)) return v.toExponential().replace('e+', 'e');
  return String(v);
}
