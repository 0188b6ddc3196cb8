// The paper's three panels (Figs. 5 and 6): (a) θ1 with its reference, (b) θ2, (c) u,
// against time, drawn with uPlot. Used live (a fixed window that fills, then scrolls) and
// for a finished run (the whole run, min/max-decimated so no peak of u is lost).

import uPlot from '../vendor/uplot/uPlot.esm.js';

const BLUE = '#1f4fb4';
const RED = '#d62728';
const AXIS = '#222';
const GRID = '#e2e2e2';

const PANELS = [
  { key: 'a', title: '(a) θ₁ (blue) and its reference (red, dashed)', y: 'θ₁ (rad)', series: [['θ₁', BLUE, null], ['reference r₁', RED, [7, 5]]] },
  { key: 'b', title: '(b) θ₂', y: 'θ₂ (rad)', series: [['θ₂', BLUE, null]] },
  { key: 'c', title: '(c) u', y: 'u (N·m)', series: [['u', BLUE, null]] },
];

let syncId = 0;

/**
 * Three stacked plots in `container`.
 * @param {object} o  {windowS: live window in s (null: fit the data), height: px per panel}
 */
export function threePanels(container, { windowS = null, height = 170, label = 'Run', legend = !windowS } = {}) {
  const sync = uPlot.sync(`plots-${++syncId}`);
  const plots = [];
  const width = Math.max(320, container.clientWidth || 600);
  const figure = document.createElement('figure');
  figure.className = 'three-panels';
  const caption = document.createElement('figcaption');
  caption.textContent = `${label}: (a) θ₁ and reference, (b) θ₂, (c) u, against time`;
  figure.append(caption);
  container.append(figure);
  for (const p of PANELS) {
    const box = document.createElement('div');
    box.className = `panel panel-${p.key}`;
    box.setAttribute('role', 'img');
    box.setAttribute('aria-label', `${p.title} against time (s)`);
    figure.append(box);
    const opts = {
      title: p.title,
      width,
      height,
      pxAlign: 0,
      cursor: { sync: { key: sync.key }, drag: { x: !windowS, y: false } },
      // Live: the key is in the title (a legend of cursor values says nothing while it moves).
      legend: { show: legend },
      scales: {
        x: {
          time: false,
          range: windowS
            ? (u, min, max) => (max - min >= windowS ? [max - windowS, max] : [min, min + windowS])
            : (u, min, max) => [min, max > min ? max : min + 1],
        },
        y: { range: (u, min, max) => pad(min, max) },
      },
      axes: [
        { label: 'Time (s)', labelSize: 16, size: 36, stroke: AXIS, grid: { stroke: GRID, width: 1 }, ticks: { stroke: GRID } },
        { label: p.y, labelSize: 18, stroke: AXIS, grid: { stroke: GRID, width: 1 }, ticks: { stroke: GRID }, size: 56, space: 22 },
      ],
      series: [
        { label: 't (s)', value: (u, v) => (v == null ? '—' : v.toFixed(3)) },
        ...p.series.map(([name, stroke, dash]) => ({
          label: name,
          stroke,
          width: 1.5,
          dash: dash || undefined,
          points: { show: false },
          value: (u, v) => (v == null ? '—' : v.toFixed(4)),
        })),
      ],
    };
    const plot = new uPlot(opts, [[], ...p.series.map(() => [])], box);
    plots.push(plot);
  }
  const resize = new ResizeObserver(() => {
    const w = Math.max(320, figure.clientWidth);
    for (const pl of plots) if (Math.abs(pl.width - w) > 2) pl.setSize({ width: w, height });
  });
  resize.observe(figure);
  return {
    el: figure,
    /** t, θ1, r1, θ2, u: arrays (or typed arrays) of one length. */
    setData(t, th1, r1, th2, u) {
      plots[0].setData([t, th1, r1]);
      plots[1].setData([t, th2]);
      plots[2].setData([t, u]);
    },
    destroy() {
      resize.disconnect();
      for (const pl of plots) pl.destroy();
      figure.remove();
    },
  };
}

/**
 * One plot of several series against time in `container`: the live residual, an
 * identification's predicted-versus-measured torque.
 * @param {object} o  {title, y: axis label, series: [[name, colour, dash|null]], height,
 *                    windowS: live window in s (null: fit the data), label: for the caption}
 */
export function linePlot(container, { title, y, series, height = 170, windowS = null, label = title }) {
  const width = Math.max(320, container.clientWidth || 600);
  const figure = document.createElement('figure');
  figure.className = 'line-plot';
  const caption = document.createElement('figcaption');
  caption.textContent = label;
  figure.append(caption);
  const box = document.createElement('div');
  box.className = 'panel';
  box.setAttribute('role', 'img');
  box.setAttribute('aria-label', `${title} against time (s)`);
  figure.append(box);
  container.append(figure);
  const plot = new uPlot({
    title,
    width,
    height,
    pxAlign: 0,
    cursor: { drag: { x: !windowS, y: false } },
    legend: { show: true },
    scales: {
      x: {
        time: false,
        range: windowS
          ? (u, min, max) => (max - min >= windowS ? [max - windowS, max] : [min, min + windowS])
          : (u, min, max) => [min, max > min ? max : min + 1],
      },
      y: { range: (u, min, max) => pad(min, max) },
    },
    axes: [
      { label: 'Time (s)', labelSize: 16, size: 36, stroke: AXIS, grid: { stroke: GRID, width: 1 }, ticks: { stroke: GRID } },
      { label: y, labelSize: 18, stroke: AXIS, grid: { stroke: GRID, width: 1 }, ticks: { stroke: GRID }, size: 64, space: 22 },
    ],
    series: [
      { label: 't (s)', value: (u, v) => (v == null ? '—' : v.toFixed(3)) },
      ...series.map(([name, stroke, dash]) => ({
        label: name,
        stroke,
        width: 1.5,
        dash: dash || undefined,
        points: { show: false },
        value: (u, v) => (v == null ? '—' : v.toPrecision(4)),
      })),
    ],
  }, [[], ...series.map(() => [])], box);
  const resize = new ResizeObserver(() => {
    const w = Math.max(320, figure.clientWidth);
    if (Math.abs(plot.width - w) > 2) plot.setSize({ width: w, height });
  });
  resize.observe(figure);
  return {
    el: figure,
    /** t and one array per series, all of one length. */
    setData(t, ...ys) {
      plot.setData([t, ...ys]);
    },
    destroy() {
      resize.disconnect();
      plot.destroy();
      figure.remove();
    },
  };
}

function pad(min, max) {
  if (!Number.isFinite(min) || !Number.isFinite(max)) return [-1, 1];
  const span = max - min;
  const p = span > 1e-9 ? span * 0.08 : Math.max(Math.abs(max) * 0.05, 0.01);
  return [min - p, max + p];
}
