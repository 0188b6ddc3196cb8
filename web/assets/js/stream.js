// A session's live telemetry over its WebSocket (`/api/v1/sessions/{id}/stream`, see
// server/src/http/ws.rs): options in the query string, the token as the first message
// (`{"type":"auth","token":…}`; never in the URL), then `frames`, `event` and `dropped`
// messages; commands go back on the same socket. A lost connection is retried with a
// growing delay; a close for policy (1008, unauthorized) is not.

import { token } from './api.js';

export class Stream {
  /**
   * @param {string} sessionId
   * @param {object} opts  {batchHz, decimation, fields}
   * @param {object} on    {frames(msg), event(msg), dropped(count), reply(msg), status(text, ok)}
   */
  constructor(sessionId, opts, on) {
    this.id = sessionId;
    this.opts = opts;
    this.on = on;
    this.ws = null;
    this.closed = false;
    this.retry = 0;
    this.timer = null;
    this.messages = 0;
    this.droppedMessages = 0;
    this.lastSeq = -1;
  }

  url() {
    const q = new URLSearchParams({
      batch_hz: String(this.opts.batchHz),
      decimation: String(this.opts.decimation),
      fields: this.opts.fields,
    });
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    return `${proto}//${location.host}/api/v1/sessions/${encodeURIComponent(this.id)}/stream?${q}`;
  }

  open() {
    this.closed = false;
    const ws = new WebSocket(this.url());
    this.ws = ws;
    this.lastSeq = -1;
    ws.addEventListener('open', () => {
      const t = token();
      if (t) ws.send(JSON.stringify({ type: 'auth', token: t }));
      this.retry = 0;
      this.on.status && this.on.status('live', true);
    });
    ws.addEventListener('message', (ev) => this.message(ev.data));
    ws.addEventListener('close', (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      if (this.closed) return;
      if (ev.code === 1008) {
        this.on.status && this.on.status(`stream refused: ${ev.reason || 'unauthorized'}`, false);
        return;
      }
      const delay = Math.min(5000, 500 * 2 ** this.retry++);
      this.on.status && this.on.status(`stream lost; retrying in ${(delay / 1000).toFixed(1)} s`, false);
      this.timer = setTimeout(() => this.open(), delay);
    });
  }

  message(text) {
    let m;
    try { m = JSON.parse(text); } catch { return; }
    this.messages++;
    switch (m.type) {
      case 'frames':
        this.lastSeq = m.seq;
        this.on.frames && this.on.frames(m);
        break;
      case 'event':
        this.lastSeq = m.seq;
        this.on.event && this.on.event(m);
        break;
      case 'dropped':
        this.droppedMessages += m.count;
        this.on.dropped && this.on.dropped(this.droppedMessages);
        break;
      default:
        this.on.reply && this.on.reply(m);
    }
  }

  /** Sends a command (`{type:'estop'}`, `{type:'set_reference', theta1}`); false if not open. */
  send(cmd) {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return false;
    this.ws.send(JSON.stringify(cmd));
    return true;
  }

  /** Skips the wait of a pending retry (the server answers again). */
  reconnectNow() {
    if (this.closed || this.ws) return;
    clearTimeout(this.timer);
    this.retry = 0;
    this.open();
  }

  close() {
    this.closed = true;
    clearTimeout(this.timer);
    if (this.ws) this.ws.close(1000);
    this.ws = null;
  }
}
