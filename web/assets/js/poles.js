// Closed-loop poles on the unit circle (z-plane), as SVG built through the DOM. At
// Ts = 1 ms every pole sits near z = 1, so a second panel zooms onto them with the circle's
// arc still in view: inside the arc is stable.

const NS = 'http://www.w3.org/2000/svg';

function svg(tag, attrs, ...children) {
  const el = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) el.setAttribute(k, String(v));
  for (const c of children) el.append(c);
  return el;
}

function text(x, y, s, attrs) {
  const t = svg('text', { x, y, ...attrs });
  t.textContent = s;
  return t;
}

/**
 * One panel: the square [cx ± half] × [cy ± half] of the z-plane drawn in `size` px, with
 * the unit circle, the axes and `poles` ([[re, im]], optionally several sets: [{poles, cls}]).
 */
function panel(size, cx, cy, half, sets, title) {
  const sx = (x) => ((x - (cx - half)) / (2 * half)) * size;
  const sy = (y) => size - ((y - (cy - half)) / (2 * half)) * size;
  const g = svg('svg', { viewBox: `0 0 ${size} ${size + 18}`, width: size, height: size + 18, class: 'poles-panel' });
  g.append(svg('rect', { x: 0, y: 0, width: size, height: size, class: 'frame' }));
  // The unit circle: a polyline (it may be only an arc inside the zoomed square).
  const pts = [];
  for (let i = 0; i <= 720; i++) {
    const a = (i / 720) * 2 * Math.PI;
    pts.push(`${sx(Math.cos(a)).toFixed(2)},${sy(Math.sin(a)).toFixed(2)}`);
  }
  const clip = `clip-${Math.random().toString(36).slice(2)}`;
  g.append(svg('clipPath', { id: clip }, svg('rect', { x: 0, y: 0, width: size, height: size })));
  const inner = svg('g', { 'clip-path': `url(#${clip})` });
  inner.append(svg('line', { x1: 0, y1: sy(0), x2: size, y2: sy(0), class: 'axis' }));
  inner.append(svg('line', { x1: sx(0), y1: 0, x2: sx(0), y2: size, class: 'axis' }));
  inner.append(svg('polyline', { points: pts.join(' '), class: 'unit-circle' }));
  for (const set of sets) {
    for (const [re, im] of set.poles) {
      const x = sx(re);
      const y = sy(im);
      const r = 5;
      const mark = set.cls === 'path'
        ? [svg('circle', { cx: x, cy: y, r: 2.2 })]
        : [svg('line', { x1: x - r, y1: y - r, x2: x + r, y2: y + r }), svg('line', { x1: x - r, y1: y + r, x2: x + r, y2: y - r })];
      inner.append(svg('g', { class: `pole ${set.cls}` }, ...mark,
        svg('title', {}, document.createTextNode(`z = ${re.toFixed(6)} ${im < 0 ? '−' : '+'} ${Math.abs(im).toFixed(6)}i, |z| = ${Math.hypot(re, im).toFixed(6)}`))));
    }
  }
  g.append(inner);
  g.append(text(4, size + 14, title, { class: 'caption' }));
  g.append(text(size - 4, size - 4, `Re ${(cx - half).toPrecision(4)} … ${(cx + half).toPrecision(4)}`, { class: 'tick', 'text-anchor': 'end' }));
  return g;
}

/** The full unit circle and a zoom onto the poles. `sets`: [{poles, cls}] (cls `now`, `path`). */
export function polePlot(sets, size = 240) {
  const all = sets.flatMap((s) => s.poles);
  const wrap = document.createElement('div');
  wrap.className = 'poles';
  wrap.setAttribute('role', 'img');
  const now = (sets.find((s) => s.cls === 'now') || sets[0] || { poles: [] }).poles;
  wrap.setAttribute('aria-label', `Closed-loop poles in the z-plane: ${now.map(([re, im]) => `${re.toFixed(4)}${im < 0 ? '−' : '+'}${Math.abs(im).toFixed(4)}i`).join(', ')}`);
  wrap.append(panel(size, 0, 0, 1.15, sets, 'z-plane, unit circle'));
  if (all.length) {
    const res = all.map((p) => p[0]);
    const ims = all.map((p) => p[1]);
    const cx = (Math.min(...res) + Math.max(...res, 1)) / 2;
    const span = Math.max(Math.max(...res, 1) - Math.min(...res), 2 * Math.max(...ims.map(Math.abs)), 1e-4);
    wrap.append(panel(size, cx, 0, span * 0.6, sets, 'zoom onto the poles (arc: |z| = 1)'));
  }
  return wrap;
}
