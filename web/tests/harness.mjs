// The browser tests' harness: the real pendulab-server on 127.0.0.1:0 with a fresh data
// directory, Debian's chromium (never a downloaded browser) driven by playwright-core, and
// a small REST client that carries the server's admin token when it wrote one.

import { spawn } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync, existsSync, mkdirSync } from 'node:fs';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = path.dirname(fileURLToPath(import.meta.url));
/** The repository root. */
export const ROOT = path.resolve(here, '../..');
/** Screenshots and other artifacts of the run. */
export const ARTIFACTS = path.join(ROOT, 'target', 'web-artifacts');

/** Every wait in these tests ends; a hang is a failure with a message. */
export async function within(ms, what, promise) {
  let timer;
  const timeout = new Promise((_, reject) => {
    timer = setTimeout(() => reject(new Error(`timed out after ${ms} ms: ${what}`)), ms);
  });
  try {
    return await Promise.race([promise, timeout]);
  } finally {
    clearTimeout(timer);
  }
}

function serverBinary() {
  if (process.env.PENDULAB_SERVER_BIN) return process.env.PENDULAB_SERVER_BIN;
  const target = process.env.CARGO_TARGET_DIR || path.join(ROOT, 'target');
  return path.join(target, 'debug', 'pendulab-server');
}

/** One running server. */
export class Server {
  static async start(extra = []) {
    const bin = serverBinary();
    if (!existsSync(bin)) throw new Error(`no server binary at ${bin}: cargo build -p pendulab-server, or set PENDULAB_SERVER_BIN`);
    const dataDir = mkdtempSync(path.join(tmpdir(), 'pendulab-web-'));
    const child = spawn(bin, ['--listen', '127.0.0.1:0', '--data-dir', dataDir, '--zenoh-listen', 'tcp/127.0.0.1:0', ...extra], {
      env: { ...process.env, PENDULAB_LOG: 'warn' },
      stdio: ['ignore', 'pipe', 'inherit'],
    });
    const base = await within(60_000, 'the server printing its address', new Promise((resolve, reject) => {
      let buf = '';
      child.stdout.on('data', (d) => {
        buf += d;
        const m = /listening on (http:\/\/\S+)/.exec(buf);
        if (m) resolve(m[1]);
      });
      child.on('exit', (code) => reject(new Error(`the server exited with ${code} before listening`)));
    }));
    // The server writes its admin token before it prints its address (auth on).
    const tokenFile = path.join(dataDir, 'admin.token');
    const token = existsSync(tokenFile) ? readFileSync(tokenFile, 'utf8').trim() : null;
    return new Server(child, base, dataDir, token || null);
  }

  constructor(child, base, dataDir, token) {
    this.child = child;
    this.base = base;
    this.dataDir = dataDir;
    this.token = token;
  }

  /** A REST call as the admin; resolves to {status, body}. */
  async api(method, p, body, token = this.token) {
    const headers = {};
    if (token) headers.Authorization = `Bearer ${token}`;
    if (body !== undefined) headers['Content-Type'] = method === 'PATCH' ? 'application/merge-patch+json' : 'application/json';
    const resp = await within(30_000, `${method} ${p}`, fetch(this.base + p, {
      method, headers, body: body === undefined ? undefined : JSON.stringify(body),
    }));
    const text = await resp.text();
    let parsed = text;
    try { parsed = JSON.parse(text); } catch { /* not JSON (CSV, 204) */ }
    return { status: resp.status, body: parsed, headers: resp.headers };
  }

  async stop() {
    if (this.child.exitCode === null) {
      const exited = new Promise((r) => this.child.once('exit', r));
      this.child.kill('SIGTERM');
      await within(30_000, 'the server stopping', exited).catch(() => this.child.kill('SIGKILL'));
    }
    rmSync(this.dataDir, { recursive: true, force: true });
  }
}

/** The flags every browser starts with: headless, offline, nothing phoned home. */
export const CHROMIUM_FLAGS = [
  '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--disable-background-networking',
  '--disable-component-update', '--disable-sync', '--no-first-run',
];

/** Debian's chromium with a fresh profile; `close()` removes the profile. */
export async function browser({ width = 1280, height = 800 } = {}) {
  const exe = process.env.CHROMIUM || '/usr/bin/chromium';
  if (!existsSync(exe)) throw new Error(`${exe} is missing: apt-get install -y chromium`);
  const profile = mkdtempSync(path.join(tmpdir(), 'pendulab-chromium-'));
  const context = await within(60_000, 'chromium starting', chromium.launchPersistentContext(profile, {
    executablePath: exe,
    headless: true,
    args: CHROMIUM_FLAGS,
    viewport: { width, height },
    acceptDownloads: true,
  }));
  const page = context.pages()[0] || await context.newPage();
  page.setDefaultTimeout(20_000);
  const problems = [];
  // A CSP violation or an uncaught error in the page fails the test that saw it.
  page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
  page.on('console', (m) => {
    if (m.type() === 'error' && !/Failed to load resource/.test(m.text())) problems.push(`console: ${m.text()}`);
  });
  return {
    context,
    page,
    problems,
    async close() {
      await context.close().catch(() => {});
      rmSync(profile, { recursive: true, force: true });
    },
  };
}

/** Opens the dashboard, logs in with `token` when there is one, and waits until it is ready. */
export async function openDashboard(page, server, token = server.token, hash = '#/sessions') {
  await page.goto(`${server.base}/${hash}`);
  await page.waitForSelector('body[data-ready="true"]');
  // A tab that logged in before keeps its token (session storage): no second login.
  if (token && await page.isVisible('#token')) {
    await page.fill('#token', token);
    await page.click('#login button[type="submit"]');
    await page.waitForFunction(() => document.body.dataset.role && document.body.dataset.role !== 'none');
  }
}

/** Saves a screenshot under target/web-artifacts/. */
export async function screenshot(page, name, opts = {}) {
  mkdirSync(ARTIFACTS, { recursive: true });
  const file = path.join(ARTIFACTS, `${name}.png`);
  await page.screenshot({ path: file, ...opts });
  return file;
}

/** Polls `fn` until it returns a truthy value (every 100 ms, at most `ms`). */
export async function until(ms, what, fn) {
  const end = Date.now() + ms;
  let last;
  while (Date.now() < end) {
    last = await fn();
    if (last) return last;
    await new Promise((r) => setTimeout(r, 100));
  }
  throw new Error(`timed out after ${ms} ms: ${what} (last: ${JSON.stringify(last)})`);
}
