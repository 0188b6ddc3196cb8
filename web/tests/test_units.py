"""The page's pure modules, imported in chromium from the server that serves them: the
rings, the display decimation, number entry, the help texts' markup, a run's outcome and
the recorded window of the live plots. The browser is the modules' only runtime, so
no node is needed; each test runs its module in the page and hands back plain values."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from playwright.sync_api import Page, Playwright

from harness import Server, browser, object_is


@pytest.fixture(scope="module")
def page(pw: Playwright) -> Iterator[Page]:
    """The served dashboard, whose origin the modules are imported from."""
    server = Server.start()
    try:
        with browser(pw) as b:
            b.page.goto(f"{server.base}/")
            b.page.wait_for_selector('body[data-ready="true"]')
            yield b.page
    finally:
        server.stop()


def test_ring_keeps_newest_rows_oldest_first_in_arrays_allocated_once(page: Page) -> None:
    """A ring keeps the newest rows, oldest first, in arrays allocated once."""
    got = page.evaluate(
        """async () => {
          const { Ring } = await import('/assets/js/ring.js');
          const r = new Ring(4, 2);
          const view = r.view[0];
          for (let i = 0; i < 10; i++) r.push([i, -i]);
          const [a, b] = r.ordered();
          const out = { a: [...a], b: [...b], last: r.last(0), reusesBuffer: a.buffer === view.buffer };
          r.clear();
          out.clearedLength = r.ordered()[0].length;
          out.clearedLastIsNaN = Number.isNaN(r.last(0));
          r.push([1, 2]);
          out.afterPush = [...r.ordered()[1]];
          return out;
        }"""
    )
    assert got["a"] == [6, 7, 8, 9]
    assert got["b"] == [-6, -7, -8, -9]
    assert object_is(got["last"], 9), got["last"]
    assert got["reusesBuffer"] is True, "the ordered copy reuses its buffer"
    assert got["clearedLength"] == 0
    assert got["clearedLastIsNaN"] is True
    assert got["afterPush"] == [2]


def test_min_max_decimation_keeps_a_one_sample_spike_at_full_height(page: Page) -> None:
    """Min/max decimation keeps a one-sample spike at full height."""
    got = page.evaluate(
        """async () => {
          const { decimateMinMax } = await import('/assets/js/decimate.js');
          const n = 100_000;
          const t = Float64Array.from({ length: n }, (_, i) => i * 1e-3);
          const u = new Float64Array(n).fill(0.5);
          u[54_321] = 1.6956; // the paper's Fig. 6 peak, in one sample
          u[12_345] = -2;
          const [dt, du] = decimateMinMax(t, [u], 1000);
          const [st] = decimateMinMax([0, 1, 2], [[1, 2, 3]], 1000);
          return { dtLength: dt.length, dt: [...dt], max: Math.max(...du), min: Math.min(...du), st: [...st] };
        }"""
    )
    assert got["dtLength"] == 2000
    assert len(got["dt"]) == 2000
    assert object_is(got["max"], 1.6956), got["max"]
    assert object_is(got["min"], -2), got["min"]
    dt = got["dt"]
    for i in range(1, len(dt)):
        assert dt[i] >= dt[i - 1], f"time stays ordered (at {i}: {dt[i - 1]} then {dt[i]})"
    assert got["st"] == [0, 1, 2], "short runs pass through"


def test_numbers_are_entered_as_people_write_angles_and_shown_back_exactly(page: Page) -> None:
    """Numbers are entered as people write angles, and shown back exactly."""
    got = page.evaluate(
        """async () => {
          const { parseNumber, piForm } = await import('/assets/js/forms.js');
          // What parseNumber gave, with null and undefined kept apart (both are None in Python).
          const kind = (x) => (x === undefined ? 'undefined' : x === null ? 'null' : typeof x);
          const parsed = (text) => {
            const v = parseNumber(text);
            return { kind: kind(v), value: typeof v === 'number' ? v : null };
          };
          const roundTrips = [Math.PI / 4, 3 * Math.PI / 4, Math.PI / 36, Math.PI / 1620, -Math.PI / 2, 0.3, 1e-5]
            .map((v) => ({
              v, form: piForm(v), back: parsed(piForm(v)), same: Object.is(parseNumber(piForm(v)), v),
            }));
          return {
            expressions: {
              '3*pi/4': [parsed('3*pi/4'), 3 * Math.PI / 4],
              '3π/4': [parsed('3π/4'), 3 * Math.PI / 4],
              ' -1e-3 ': [parsed(' -1e-3 '), -0.001],
              '(1+1)*pi': [parsed('(1+1)*pi'), 2 * Math.PI],
            },
            empty: parsed(''),
            bad: Object.fromEntries(['abc', '1..2', 'pi pi', '2(3)', '1/'].map((t) => [t, parsed(t)])),
            roundTrips,
            threeQuarters: piForm(3 * Math.PI / 4),
            pointThree: piForm(0.3),
          };
        }"""
    )
    for text, (parsed, expected) in got["expressions"].items():
        assert parsed["kind"] == "number", f"{text!r}: {parsed}"
        assert object_is(parsed["value"], expected), f"{text!r}: {parsed['value']} != {expected}"
    # The same numbers as Python computes them: the page's doubles crossed over unchanged.
    assert got["expressions"]["3*pi/4"][1] == 3 * math.pi / 4
    assert got["expressions"]["(1+1)*pi"][1] == 2 * math.pi
    assert got["empty"] == {"kind": "null", "value": None}
    assert len(got["bad"]) == 5
    for text, parsed in got["bad"].items():
        assert parsed["kind"] == "undefined", text
    assert len(got["roundTrips"]) == 7
    for r in got["roundTrips"]:
        assert r["back"]["kind"] == "number" and object_is(r["back"]["value"], r["v"]), (
            f"{r['v']} → {r['form']}"
        )
        assert r["same"] is True, f"{r['v']} → {r['form']} (in the page)"
    assert got["threeQuarters"] == "3π/4"
    assert got["pointThree"] == "0.3"


def test_help_markup_renders_code_and_scripts_and_reads_plainly_in_a_tooltip(page: Page) -> None:
    """The OpenAPI descriptions' markup: code spans become <code>, p_{j+1} and e^{s Ts} become
    <sub> and <sup>, a one-letter y_k a subscript (but not an identifier like i_g2); a
    tooltip gets plain text."""
    got = page.evaluate(
        """async () => {
          const { rich, plain } = await import('/assets/js/markup.js');
          const html = (text) => {
            const p = document.createElement('p');
            p.append(...rich(text));
            return p.innerHTML;
          };
          const cases = [
            'during stage j (`dwell_s` long) the model is linearized at p_j and the reference is p_{j+1}',
            'mapped to z = e^{s Ts}.',
            'default [`SwingUpSpec::EKF_P0`].',
            '0 < i_g2 <= 1e6; `None` means a uniform rod',
            'publishes y_k (and x̂_k) and waits',
          ];
          return { html: cases.map(html), plain: cases.map(plain) };
        }"""
    )
    assert got["html"] == [
        "during stage j (<code>dwell_s</code> long) the model is linearized at p<sub>j</sub> and the reference is p<sub>j+1</sub>",
        "mapped to z = e<sup>s Ts</sup>.",
        "default <code>SwingUpSpec::EKF_P0</code>.",
        "0 &lt; i_g2 &lt;= 1e6; <code>None</code> means a uniform rod",
        "publishes y<sub>k</sub> (and x̂<sub>k</sub>) and waits",
    ]
    assert got["plain"] == [
        "during stage j (dwell_s long) the model is linearized at pⱼ and the reference is pⱼ₊₁",
        "mapped to z = e^(s Ts).",
        "default SwingUpSpec::EKF_P0.",
        "0 < i_g2 <= 1e6; None means a uniform rod",
        "publishes yₖ (and x̂ₖ) and waits",
    ]


def test_a_runs_outcome_says_finished_settled_or_not_stopped_or_faulted_and_why(page: Page) -> None:
    """A run's outcome in words: finished and settled (from when), finished but not
    settled, stopped by whom, faulted and why; nothing while it goes on."""
    got = page.evaluate(
        """async () => {
          const { outcome } = await import('/assets/js/outcome.js');
          const summary = (settling) => ({ duration_s: 25, settling_time_s: settling });
          const lqg = { controller: { kind: 'lqg' } };
          return [
            outcome({ state: 'finished', summary: summary(17.75), config: lqg }),
            outcome({ state: 'finished', summary: summary(null), config: lqg }),
            outcome({ state: 'stopped', reason: 'e-stop', summary: summary(null), config: lqg }),
            outcome({ state: 'faulted', reason: 'theta2 left the safety envelope', summary: summary(null), config: lqg }),
            outcome({ state: 'running', summary: null, config: lqg }),
          ];
        }"""
    )
    settled, unsettled, stopped, faulted, running = got
    assert settled["kind"] == "settled" and "17.75 s" in settled["detail"], settled
    assert unsettled["kind"] == "unsettled" and "did not settle" in unsettled["title"], unsettled
    assert stopped["kind"] == "stopped" and stopped["title"] == "Stopped: e-stop", stopped
    assert faulted["kind"] == "faulted" and faulted["title"] == "Faulted: theta2 left the safety envelope", faulted
    assert running is None


def test_the_live_window_from_a_recording_is_its_last_30_s_at_the_display_rate(page: Page) -> None:
    """The rows a recording gives the live window: the last 30 s, every 10th step at 1 kHz,
    oldest first, in the ring's column order (t, θ1, r1, θ2, u, k)."""
    got = page.evaluate(
        """async () => {
          const { recordedWindow } = await import('/assets/js/views/live.js');
          const head = 'k,t,theta1,omega1,theta2,omega2,theta1_hat,omega1_hat,theta2_hat,omega2_hat,y1,y2,r_theta1,r_omega1,r_theta2,r_omega2,u';
          const lines = [head];
          for (let k = 0; k < 40000; k++) {
            lines.push([k, k / 1000, 1 + k, 0, 2 + k, 0, 0, 0, 0, 0, 0, 0, 3 + k, 0, 0, 0, 4 + k].join(','));
          }
          const rows = recordedWindow(lines.join('\\n') + '\\n', 10, 30);
          return { n: rows.length, first: [...rows[0]], last: [...rows[rows.length - 1]] };
        }"""
    )
    assert got["n"] == 3000, got["n"]
    assert got["first"] == [10.0, 10001, 10003, 10002, 10004, 10000], got["first"]
    assert got["last"] == [39.99, 39991, 39993, 39992, 39994, 39990], got["last"]
