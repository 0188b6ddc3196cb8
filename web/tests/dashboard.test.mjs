// The dashboard in a real browser against the real server: the five tests of issue 10,
// plus the paper's figures drawn from finished runs and the page at a tablet's width.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync, writeFileSync, mkdirSync } from 'node:fs';
import path from 'node:path';
import { Server, browser, openDashboard, screenshot, until, within, ARTIFACTS } from './harness.mjs';

/** The JS heap a 60 s, 1 kHz live run may use after a garbage collection (test 5). */
const HEAP_BOUND_BYTES = 12 * 1024 * 1024;

/** Starts a server and a browser, runs `fn`, and always cleans both up. */
async function withLab(fn, opts) {
  const server = await Server.start();
  const b = await browser(opts);
  try {
    await fn(server, b);
    assert.deepEqual(b.problems, [], 'the page logged errors (a CSP violation shows here too)');
  } finally {
    await b.close();
    await server.stop();
  }
}

async function createSession(server, body = { preset: 'table1' }) {
  const r = await server.api('POST', '/api/v1/sessions', body);
  assert.equal(r.status, 201, JSON.stringify(r.body));
  return r.body;
}

function liveNumber(page, key) {
  return page.$eval(`[data-live="${key}"]`, (el) => Number(el.textContent));
}

test('1: create from the page, start, the plots and the drawing move, stop, open the run, its CSV has every sample', async () => {
  await withLab(async (server, { page }) => {
    await openDashboard(page, server);
    await page.selectOption('#new-preset', 'table1');
    await page.click('#create');
    await page.waitForSelector('.run-layout');
    const id = decodeURIComponent(page.url().split('#/s/')[1]);
    assert.equal((await server.api('GET', `/api/v1/sessions/${id}`)).body.state, 'idle');

    await page.click('button[data-action="start"]');
    await page.waitForSelector('body[data-session-state="running"]');
    await page.waitForFunction(() => Number(document.querySelector('[data-live="t"]').textContent) > 1.0);
    const before = {
      t: await liveNumber(page, 't'),
      theta1: await liveNumber(page, 'theta1'),
      draws: Number(await page.getAttribute('canvas.pendulum', 'data-draws')),
      plot: await page.locator('.panel-a canvas').screenshot(),
    };
    await page.waitForFunction((t0) => Number(document.querySelector('[data-live="t"]').textContent) > t0 + 1.5, before.t);
    const after = {
      t: await liveNumber(page, 't'),
      theta1: await liveNumber(page, 'theta1'),
      draws: Number(await page.getAttribute('canvas.pendulum', 'data-draws')),
      plot: await page.locator('.panel-a canvas').screenshot(),
    };
    assert.ok(after.t > before.t, 'simulated time advances');
    assert.notEqual(after.theta1, before.theta1, 'θ1 changes as the reference moves');
    assert.ok(after.draws > before.draws + 5, `the drawing is redrawn (${before.draws} → ${after.draws})`);
    assert.ok(!after.plot.equals(before.plot), 'the θ1 plot changes');
    await page.waitForFunction(() => document.querySelector('[data-stat="steps"]').textContent !== '—');
    await screenshot(page, 'dashboard-running');

    await page.click('button[data-action="stop"]');
    await page.waitForSelector('body[data-session-state="stopped"]');
    const info = (await server.api('GET', `/api/v1/sessions/${id}`)).body;
    assert.equal(info.state, 'stopped');

    await page.click('nav.tabs a[href$="/runs"]');
    await page.waitForSelector('.run-plot[data-samples]');
    const run = (await server.api('GET', `/api/v1/runs/${info.run_id}`)).body;
    assert.ok(run.samples > 1000, `a run of more than a second (${run.samples} samples)`);
    assert.equal(Number(await page.getAttribute('.run-plot', 'data-samples')), run.samples, 'the plot drew every sample');
    await screenshot(page, 'run-stopped');

    const [download] = await Promise.all([
      page.waitForEvent('download'),
      page.click('button[data-download="csv"]'),
    ]);
    const csv = readFileSync(await download.path(), 'utf8').trimEnd().split('\n');
    assert.match(csv[0], /^k,t,theta1,/);
    assert.equal(csv.length - 1, run.samples, 'one CSV row per recorded sample');
    assert.equal(download.suggestedFilename(), `run-${run.id}.csv`);
  });
});

test('2: an invalid parameter shows the server\'s message next to its field, and nothing changes', async () => {
  await withLab(async (server, { page }) => {
    const s = await createSession(server);
    const expected = await server.api('PATCH', `/api/v1/sessions/${s.id}`, { params: { m1: -1 } });
    assert.equal(expected.status, 422);
    const message = expected.body.errors.find((e) => e.field === 'params.m1').message;

    await openDashboard(page, server, server.token, `#/s/${s.id}`);
    await page.waitForSelector('#cfg-params-m1');
    await page.fill('#cfg-params-m1', '-1');
    await page.fill('#cfg-params-l2', '0.25'); // a valid change in the same request: refused with it
    await page.click('form.config button[type="submit"]');
    await page.waitForFunction(() => document.querySelector('#cfg-params-m1-err').textContent !== '');
    assert.equal(await page.textContent('#cfg-params-m1-err'), message);
    assert.equal(await page.getAttribute('#cfg-params-m1', 'aria-invalid'), 'true');
    // Next to its field: in the same field box, and named by the input's description.
    const sameBox = await page.$eval('#cfg-params-m1', (el) => el.closest('.field').contains(document.querySelector('#cfg-params-m1-err')));
    assert.ok(sameBox, 'the message sits in the field\'s own box');
    assert.match(await page.getAttribute('#cfg-params-m1', 'aria-describedby'), /cfg-params-m1-err/);
    assert.equal(await page.textContent('#cfg-params-l2-err'), '', 'no message on a valid field');

    const now = (await server.api('GET', `/api/v1/sessions/${s.id}`)).body;
    assert.deepEqual(now.config, s.config, 'the configuration did not change');
    assert.equal(now.state, 'idle');
    await screenshot(page, 'invalid-parameter');

    // Fixing it applies both changes.
    await page.fill('#cfg-params-m1', '0.35');
    await page.click('form.config button[type="submit"]');
    await page.waitForFunction(() => document.querySelector('.form-status').textContent === 'Saved.');
    const fixed = (await server.api('GET', `/api/v1/sessions/${s.id}`)).body;
    assert.equal(fixed.config.params.m1, 0.35);
    assert.equal(fixed.config.params.l2, 0.25);
    assert.equal(await page.textContent('#cfg-params-m1-err'), '');
  });
});

test('3: an observer sees no control buttons and cannot act through the page', async (t) => {
  const server = await Server.start();
  try {
    const who = await server.api('GET', '/api/v1/whoami');
    if (who.status === 404 || (who.body && who.body.auth === false)) {
      t.skip('the server runs without auth (whoami: ' + (who.status === 404 ? '404, no auth routes yet' : 'auth:false') + '): there are no observers to test');
      return;
    }
    const minted = await server.api('POST', '/api/v1/tokens', { name: 'watcher', role: 'observer' });
    assert.equal(minted.status, 201, JSON.stringify(minted.body));
    const observer = minted.body.token;
    const s = await createSession(server);
    assert.equal((await server.api('POST', `/api/v1/sessions/${s.id}/start`)).status, 200);

    const b = await browser();
    try {
      const { page } = b;
      await openDashboard(page, server, observer);
      assert.equal(await page.getAttribute('body', 'data-role'), 'observer');
      await page.waitForSelector(`tr[data-session="${s.id}"]`);
      assert.equal(await page.$('#create'), null, 'no create panel');
      assert.equal(await page.$('button[data-action="delete"]'), null, 'no delete button');
      assert.ok(await page.isHidden('#estop'), 'no e-stop');
      await page.goto(`${server.base}/#/s/${s.id}`);
      await page.waitForSelector('.run-layout');
      assert.equal(await page.$$eval('button[data-action]', (bs) => bs.length), 0, 'no run controls');
      assert.equal(await page.$('form.config button[type="submit"]'), null, 'no apply button');
      assert.equal(await page.$('#live-ref'), null, 'no reference control');
      assert.ok(await page.$eval('#cfg-params-m1', (el) => el.disabled), 'inputs are read-only');
      await page.waitForFunction(() => Number(document.querySelector('[data-live="t"]').textContent) > 0.2);
      await screenshot(page, 'observer-view');
      // The shortcut does nothing for an observer, and the page's own client is refused.
      await page.keyboard.press('Control+Shift+Space');
      const refused = await page.evaluate(async (id) => {
        const { post } = await import('/assets/js/api.js');
        try { await post(`/api/v1/sessions/${id}/stop`); return 'accepted'; } catch (e) { return e.status; }
      }, s.id);
      assert.equal(refused, 403);
      assert.equal((await server.api('GET', `/api/v1/sessions/${s.id}`)).body.state, 'running');
      assert.deepEqual(b.problems.filter((p) => !/403|401/.test(p)), []);
    } finally {
      await b.close();
    }
    await server.api('POST', `/api/v1/sessions/${s.id}/stop`);
  } finally {
    await server.stop();
  }
});

test('the observer view offers no control (whoami answered as an observer by the test; the server\'s refusal is test 3)', async () => {
  await withLab(async (server, { page }) => {
    const s = await createSession(server);
    // With auth on, the page still carries the admin's token so its reads succeed: only
    // what the page offers is under test here. The answer is replaced once the page is up.
    await page.goto(`${server.base}/#/sessions`);
    await page.waitForSelector('body[data-ready="true"]');
    await page.route('**/api/v1/whoami', (route) => route.fulfill({ json: { name: 'watcher', role: 'observer', auth: true } }));
    if (server.token) {
      await page.fill('#token', server.token);
      await page.click('#login button[type="submit"]');
    } else {
      await page.reload();
    }
    await page.waitForFunction(() => document.body.dataset.role === 'observer');
    assert.equal(await page.getAttribute('body', 'data-role'), 'observer');
    await page.waitForSelector(`tr[data-session="${s.id}"]`);
    assert.equal(await page.$('#create'), null, 'no create panel');
    assert.equal(await page.$('button[data-action="delete"]'), null, 'no delete button');
    assert.ok(await page.isHidden('#estop'), 'no e-stop');
    for (const tab of ['', '/runs', '/analysis']) {
      await page.goto(`${server.base}/#/s/${s.id}${tab}`);
      await page.waitForSelector('.session-body > *');
      assert.equal(await page.$$eval('button[data-action]', (bs) => bs.length), 0, `no run controls on ${tab || 'run'}`);
      assert.equal(await page.$('#simulate'), null);
    }
    await page.goto(`${server.base}/#/s/${s.id}`);
    await page.waitForSelector('.run-layout');
    assert.equal(await page.$('form.config button[type="submit"]'), null, 'no apply button');
    assert.equal(await page.$('#live-ref'), null, 'no reference control');
    const enabled = await page.$$eval('form.config input, form.config select', (els) => els.filter((e) => !e.disabled).length);
    assert.equal(enabled, 0, 'every configuration field is read-only');
    await page.keyboard.press('Control+Shift+Space');
    await page.waitForTimeout(300);
    assert.equal((await server.api('GET', `/api/v1/sessions/${s.id}`)).body.state, 'idle');
    await screenshot(page, 'observer-view-mocked');
  });
});

test('4: the e-stop (keyboard shortcut, from inside a field) ends a running session with reason e-stop', async () => {
  await withLab(async (server, { page }) => {
    const s = await createSession(server);
    await openDashboard(page, server, server.token, `#/s/${s.id}`);
    await page.waitForSelector('.run-layout');
    // The e-stop is the first stop of the keyboard's tab order (on a fresh load: the token
    // stays in the tab's session storage).
    await page.reload();
    await page.waitForSelector('#estop:visible');
    await page.waitForSelector('.run-layout');
    await page.keyboard.press('Tab');
    assert.equal(await page.evaluate(() => document.activeElement.id), 'estop');

    await page.click('button[data-action="start"]');
    await page.waitForFunction(() => Number(document.querySelector('[data-live="t"]').textContent) > 0.5);
    // The stream's own command first: a new final θ1, typed as people write angles.
    await page.fill('#live-ref', '5*pi/8');
    await page.press('#live-ref', 'Enter');
    await page.waitForFunction(() => document.querySelector('#live-ref-help').textContent === 'Reference moved.');
    assert.equal((await server.api('GET', `/api/v1/sessions/${s.id}`)).body.config.maneuver.final[0], 5 * Math.PI / 8);
    await page.focus('#live-ref');
    await page.keyboard.press('Control+Shift+Space');
    await page.waitForSelector('body[data-session-state="stopped"]');
    const info = (await server.api('GET', `/api/v1/sessions/${s.id}`)).body;
    assert.equal(info.state, 'stopped');
    assert.equal(info.reason, 'e-stop');
    const run = (await server.api('GET', `/api/v1/runs/${info.run_id}`)).body;
    assert.equal(run.reason, 'e-stop');
    assert.match(await page.textContent('.session-head .reason'), /e-stop/);
  });
});

test('5: a 60 s run at 1 kHz keeps the page\'s JS heap bounded', async () => {
  await withLab(async (server, { page, context }) => {
    const s = await createSession(server, { preset: 'table1', maneuver: { duration_s: 60 } });
    assert.equal(s.config.loop.ts, 0.001);
    await openDashboard(page, server, server.token, `#/s/${s.id}`);
    await page.waitForSelector('.run-layout');
    const cdp = await context.newCDPSession(page);
    const heap = async () => {
      await cdp.send('HeapProfiler.collectGarbage');
      return (await cdp.send('Runtime.getHeapUsage')).usedSize;
    };
    const idle = await heap();
    // Long tasks (> 50 ms on the main thread) are reported, not asserted: the host's load
    // reaches them too.
    await page.evaluate(() => {
      window.longTasks = [];
      new PerformanceObserver((l) => { for (const e of l.getEntries()) window.longTasks.push(e.duration); }).observe({ type: 'longtask' });
    });
    await page.click('button[data-action="start"]');
    await page.waitForSelector('body[data-session-state="running"]');
    const samples = [];
    let shot = null;
    const started = Date.now();
    await within(120_000, 'the 60 s run finishing', (async () => {
      while ((await server.api('GET', `/api/v1/sessions/${s.id}`)).body.state === 'running') {
        await new Promise((r) => setTimeout(r, 5000));
        const t = Number(await page.textContent('[data-live="t"]'));
        if (t > 24 && !shot) shot = await screenshot(page, 'dashboard-running-25s');
        samples.push({ wall_s: (Date.now() - started) / 1000, t, used: await heap() });
      }
    })());
    const info = (await server.api('GET', `/api/v1/sessions/${s.id}`)).body;
    assert.equal(info.state, 'finished', `the run ended: ${info.reason || ''}`);
    const received = Number(await page.getAttribute('.plot-box', 'data-received'));
    const held = Number(await page.getAttribute('.plot-box', 'data-held'));
    assert.ok(received >= 5500, `the page received the run (${received} display samples of 6000)`);
    assert.equal(held, 3000, 'the rings hold the 30 s window, not the run');
    const redraws = Number(await page.getAttribute('.plot-box', 'data-redraws'));
    const longTasks = await page.evaluate(() => window.longTasks);
    const wall = (Date.now() - started) / 1000;
    // The plots kept moving through the whole run (a stalled redraw loop gives a handful).
    assert.ok(redraws > 2 * wall, `${redraws} redraws in ${wall.toFixed(0)} s`);
    const peak = Math.max(...samples.map((x) => x.used));
    const late = samples.filter((x) => x.t > 35).map((x) => x.used);
    const report = {
      bound_bytes: HEAP_BOUND_BYTES, idle_bytes: idle, peak_bytes: peak, received, held,
      redraws, wall_s: wall, long_tasks: longTasks.length, longest_task_ms: Math.max(0, ...longTasks), samples,
    };
    mkdirSync(ARTIFACTS, { recursive: true });
    writeFileSync(path.join(ARTIFACTS, 'heap-60s.json'), JSON.stringify(report, null, 2));
    console.log(`heap after GC: idle ${(idle / 1048576).toFixed(2)} MiB, peak during the run ${(peak / 1048576).toFixed(2)} MiB (bound ${HEAP_BOUND_BYTES / 1048576} MiB); `
      + `${redraws} redraws in ${wall.toFixed(1)} s, ${longTasks.length} long tasks (longest ${Math.max(0, ...longTasks).toFixed(0)} ms)`);
    assert.ok(peak < HEAP_BOUND_BYTES, `peak heap ${peak} B over the bound ${HEAP_BOUND_BYTES} B`);
    // Once the window is full, the heap does not grow with the run.
    assert.ok(late.length >= 2, 'samples after the window filled');
    assert.ok(Math.max(...late) - Math.min(...late) < 2 * 1024 * 1024, `the heap grows after the window is full: ${late}`);
  });
});

test('the paper\'s Figs. 5 and 6 drawn from finished runs, and the analysis of Table 1', async () => {
  await withLab(async (server, { page }) => {
    for (const [preset, name] of [['table1', 'figure5'], ['figure6', 'figure6']]) {
      const s = await createSession(server, { preset });
      await openDashboard(page, server, server.token, `#/s/${s.id}/runs`);
      await page.click('#simulate');
      await page.waitForSelector('.run-plot[data-samples]', { timeout: 60_000 });
      const runId = await page.getAttribute('section.run', 'data-run');
      const run = (await server.api('GET', `/api/v1/runs/${runId}`)).body;
      assert.equal(Number(await page.getAttribute('.run-plot', 'data-samples')), run.samples);
      assert.match(await page.textContent('[data-summary="max_abs_u"]'), new RegExp(`^${String(run.summary.max_abs_u).slice(0, 4)}`));
      // The fixed e-stop would sit over the figure's corner in an element screenshot.
      await page.evaluate(() => { document.getElementById('estop-bar').hidden = true; });
      await page.locator('section.run').screenshot({ path: path.join(ARTIFACTS, `run-${name}.png`) });
      await page.evaluate(() => { document.getElementById('estop-bar').hidden = false; });
    }
    const s = await createSession(server);
    await page.goto(`${server.base}/#/s/${s.id}/analysis`);
    await page.waitForSelector('.path-plot canvas', { timeout: 60_000 });
    const an = (await server.api('GET', `/api/v1/sessions/${s.id}/analysis`)).body;
    assert.match(await page.textContent('[data-an="ctrb"]'), new RegExp(`rank ${an.controllability_rank} of 4`));
    assert.equal(await page.$$eval('.poles-panel', (p) => p.length), 2);
    assert.equal(await page.$$eval('.path-table tbody tr', (r) => r.length), 19, 'π/4 → 3π/4 in steps of π/36');
    await screenshot(page, 'analysis', { fullPage: true });
  });
});

test('the page fits a tablet and 1280×800 without sideways scrolling', async () => {
  for (const [w, hgt, name] of [[1280, 800, 'desktop'], [820, 1180, 'tablet']]) {
    await withLab(async (server, { page }) => {
      const s = await createSession(server);
      await openDashboard(page, server, server.token, `#/s/${s.id}`);
      await page.waitForSelector('.run-layout');
      await page.waitForTimeout(300);
      const overflow = await page.evaluate(() => document.documentElement.scrollWidth - window.innerWidth);
      assert.ok(overflow <= 0, `${name}: ${overflow}px wider than the window`);
      // Every input has a label the accessibility tree reads.
      const unlabeled = await page.$$eval('input, select', (els) => els.filter((el) => !el.labels || el.labels.length === 0).map((el) => el.id || el.name));
      assert.deepEqual(unlabeled, []);
      // The form's table of symbols and units names only fields the served schema has.
      assert.equal(await page.getAttribute('form.config', 'data-schema-drift'), null);
      await screenshot(page, `session-${name}`);
    }, { width: w, height: hgt });
  }
});
