// The page's pure modules under node: the rings, the display decimation, number entry.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { Ring } from '../assets/js/ring.js';
import { decimateMinMax } from '../assets/js/decimate.js';
import { parseNumber, piForm } from '../assets/js/forms.js';

test('a ring keeps the newest rows, oldest first, in arrays allocated once', () => {
  const r = new Ring(4, 2);
  const view = r.view[0];
  for (let i = 0; i < 10; i++) r.push([i, -i]);
  const [a, b] = r.ordered();
  assert.deepEqual([...a], [6, 7, 8, 9]);
  assert.deepEqual([...b], [-6, -7, -8, -9]);
  assert.equal(r.last(0), 9);
  assert.equal(a.buffer, view.buffer, 'the ordered copy reuses its buffer');
  r.clear();
  assert.equal(r.ordered()[0].length, 0);
  assert.ok(Number.isNaN(r.last(0)));
  r.push([1, 2]);
  assert.deepEqual([...r.ordered()[1]], [2]);
});

test('min/max decimation keeps a one-sample spike at full height', () => {
  const n = 100_000;
  const t = Float64Array.from({ length: n }, (_, i) => i * 1e-3);
  const u = new Float64Array(n).fill(0.5);
  u[54_321] = 1.6956; // the paper's Fig. 6 peak, in one sample
  u[12_345] = -2;
  const [dt, du] = decimateMinMax(t, [u], 1000);
  assert.equal(dt.length, 2000);
  assert.equal(Math.max(...du), 1.6956);
  assert.equal(Math.min(...du), -2);
  for (let i = 1; i < dt.length; i++) assert.ok(dt[i] >= dt[i - 1], 'time stays ordered');
  const [st] = decimateMinMax([0, 1, 2], [[1, 2, 3]], 1000);
  assert.deepEqual([...st], [0, 1, 2], 'short runs pass through');
});

test('numbers are entered as people write angles, and shown back exactly', () => {
  assert.equal(parseNumber('3*pi/4'), 3 * Math.PI / 4);
  assert.equal(parseNumber('3π/4'), 3 * Math.PI / 4);
  assert.equal(parseNumber(' -1e-3 '), -0.001);
  assert.equal(parseNumber('(1+1)*pi'), 2 * Math.PI);
  assert.equal(parseNumber(''), null);
  for (const bad of ['abc', '1..2', 'pi pi', '2(3)', '1/']) assert.equal(parseNumber(bad), undefined, bad);
  for (const v of [Math.PI / 4, 3 * Math.PI / 4, Math.PI / 36, Math.PI / 1620, -Math.PI / 2, 0.3, 1e-5]) {
    assert.equal(parseNumber(piForm(v)), v, `${v} → ${piForm(v)}`);
  }
  assert.equal(piForm(3 * Math.PI / 4), '3π/4');
  assert.equal(piForm(0.3), '0.3');
});
