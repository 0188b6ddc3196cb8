// The registered rigs (GET /api/v1/devices): link state, what the device said about
// itself, the link's counters, and the lease: who holds the rig until when, and who waits.
// Operators lease (or queue for) a rig and give it back here. Refreshed every two seconds.

import * as api from '../api.js';
import { h, mount, fmt, shortId, when, labelCells } from '../dom.js';

export async function renderDevices(main, ctx) {
  const box = h('section.card', h('h1', 'Devices'));
  const tbody = h('tbody');
  const empty = h('p.empty', 'No rigs are registered (', h('code', 'POST /api/v1/devices'), ', or ', h('code', 'pendulab device add'), ').');
  const devicesTable = h('table.devices.stack', { 'aria-label': 'Devices' },
    h('thead', h('tr', ['Device', 'URL', 'Link', 'Session', 'Lease', 'Queue', ...(ctx.canOperate ? ['Booking'] : []), 'Firmware', 'Counts/rev', 'Torque limit (N·m)', 'Meas. rate (Hz)', 'Heartbeat RTT (µs)', 'CRC errors', 'Last seen (ms)']
      .map((c) => h('th', { scope: 'col' }, c)))),
    tbody);
  box.append(h('div.table-scroll', devicesTable), empty, h('p.help', 'A rig is leased to one operator at a time (15 minutes, renewable); only the holder may create or start a session on it. Others queue; the rig passes to the next when the lease ends, and a run still going then is stopped with zero torque.'));
  mount(main, box);

  async function refresh() {
    const { devices } = await api.get('/api/v1/devices');
    empty.hidden = devices.length > 0;
    mount(tbody, devices.map((d) => {
      const hello = d.hello;
      const fw = hello ? `${hello.firmware_version >> 16}.${(hello.firmware_version >> 8) & 255}.${hello.firmware_version & 255}` : '—';
      return h('tr', { dataset: { device: d.id, link: d.link } },
        h('td', d.name ? `${d.name} ` : '', h('code', { title: d.id }, shortId(d.id))),
        h('td', h('code', d.url)),
        h('td', h(`span.link.link-${d.link}`, d.link), d.link_detail ? h('span.reason', ` ${d.link_detail}`) : null, d.fault ? h('span.reason', ` fault: ${d.fault}`) : null),
        h('td', d.session ? h('a', { href: `#/s/${encodeURIComponent(d.session)}` }, h('code', shortId(d.session))) : '—'),
        h('td', d.lease.holder ? [h('span.holder', d.lease.holder), h('span.reason', ` until ${when(d.lease.expires_at_ms)}`)] : 'free'),
        h('td', d.lease.queue.length ? d.lease.queue.join(', ') : '—'),
        ctx.canOperate ? h('td', booking(d)) : null,
        h('td', fw),
        h('td', hello ? hello.counts_per_rev.join(' / ') : '—'),
        h('td.num', hello ? fmt(hello.torque_limit_nm, 4) : '—'),
        h('td.num', fmt(d.stats.measurement_rate_hz, 4)),
        h('td.num', d.stats.heartbeat_rtt_us == null ? '—' : String(d.stats.heartbeat_rtt_us)),
        h('td.num', String(d.stats.crc_errors)),
        h('td.num', d.last_seen_ms == null ? '—' : fmt(d.last_seen_ms, 4)));
    }));
    labelCells(devicesTable);
  }
  function booking(d) {
    const path = `/api/v1/devices/${encodeURIComponent(d.id)}/lease`;
    const mine = d.lease.holder === ctx.who?.name || d.lease.queue.includes(ctx.who?.name);
    const act = async (method) => {
      try {
        const info = await api.json(method, path, method === 'POST' ? {} : undefined);
        const msg = info.position === 0 ? `You hold ${shortId(d.id)} until ${when(info.expires_at_ms)}.`
          : info.position ? `Queued for ${shortId(d.id)}: place ${info.position}, expected ${when(info.estimate_at_ms)}.`
            : `Lease of ${shortId(d.id)} given back.`;
        ctx.banner(msg, 'info');
      } catch (e) {
        ctx.banner(`Lease: ${e.message}`);
      }
      await refresh();
    };
    return [
      h('button', { type: 'button', dataset: { action: 'lease' }, 'aria-label': `Lease device ${shortId(d.id)}`, onclick: () => act('POST') }, d.lease.holder === ctx.who?.name ? 'Renew' : 'Lease'),
      mine ? h('button', { type: 'button', dataset: { action: 'release' }, 'aria-label': `Release device ${shortId(d.id)}`, onclick: () => act('DELETE') }, 'Release') : null,
    ];
  }
  await refresh();
  const timer = setInterval(() => refresh().catch((e) => ctx.banner(`devices: ${e.message}`)), 2000);
  ctx.onLeave(() => clearInterval(timer));
}
