"""The dashboard in a real browser against the real server: a run driven from the page,
the server's validation shown per field, what an observer is offered and refused, the
e-stop, the page's memory over a long run, the paper's figures drawn from finished runs,
and the page at a tablet's width."""

from __future__ import annotations

import json
import math
import re
import time
import urllib.parse
from typing import Any

import pytest
from playwright.sync_api import Page, Playwright

from harness import (
    ARTIFACTS,
    Server,
    browser,
    js_number,
    lab,
    object_is,
    open_dashboard,
    screenshot,
    strict_json,
)

#: The JS heap a 60 s, 1 kHz live run may use after a garbage collection.
HEAP_BOUND_BYTES = 12 * 1024 * 1024
#: The 60 s run must end within this long (wall clock, from its start).
LONG_RUN_TIMEOUT_S = 120.0


def create_session(server: Server, body: dict[str, Any] | None = None) -> dict[str, Any]:
    r = server.api("POST", "/api/v1/sessions", body if body is not None else {"preset": "table1"})
    assert r.status == 201, json.dumps(r.body)
    return r.body


def live_number(page: Page, key: str) -> float:
    return page.eval_on_selector(f'[data-live="{key}"]', "el => Number(el.textContent)")


def js_string(page: Page, value: Any) -> str:
    """`String(value)` as the page writes numbers (1e-7, not Python's 1e-07)."""
    return page.evaluate("v => String(v)", value)


def test_create_start_plots_and_drawing_move_stop_open_run_csv_has_every_sample(pw: Playwright) -> None:
    """Create from the page, start, the plots and the drawing move, stop, open the run, its
    CSV has every sample."""
    with lab(pw) as (server, b):
        page = b.page
        open_dashboard(page, server)
        page.select_option("#new-preset", "table1")
        page.click("#create")
        page.wait_for_selector(".run-layout")
        sid = urllib.parse.unquote(page.url.split("#/s/")[1])
        assert server.api("GET", f"/api/v1/sessions/{sid}").body["state"] == "idle"

        page.click('button[data-action="start"]')
        page.wait_for_selector('body[data-session-state="running"]')
        page.wait_for_function("() => Number(document.querySelector('[data-live=\"t\"]').textContent) > 1.0")

        def snapshot() -> dict[str, Any]:
            return {
                "t": live_number(page, "t"),
                "theta1": live_number(page, "theta1"),
                "draws": js_number(page.get_attribute("canvas.pendulum", "data-draws")),
                "plot": page.locator(".panel-a canvas").screenshot(),
            }

        before = snapshot()
        page.wait_for_function(
            "t0 => Number(document.querySelector('[data-live=\"t\"]').textContent) > t0 + 1.5",
            arg=before["t"],
        )
        after = snapshot()
        assert after["t"] > before["t"], "simulated time advances"
        assert not object_is(after["theta1"], before["theta1"]), "θ1 changes as the reference moves"
        assert after["draws"] > before["draws"] + 5, (
            f"the drawing is redrawn ({before['draws']} → {after['draws']})"
        )
        assert after["plot"] != before["plot"], "the θ1 plot changes"
        page.wait_for_function("() => document.querySelector('[data-stat=\"steps\"]').textContent !== '—'")
        screenshot(page, "dashboard-running")

        page.click('button[data-action="stop"]')
        page.wait_for_selector('body[data-session-state="stopped"]')
        info = server.api("GET", f"/api/v1/sessions/{sid}").body
        assert info["state"] == "stopped"

        page.click('nav.tabs a[href$="/runs"]')
        page.wait_for_selector(".run-plot[data-samples]")
        run = server.api("GET", f"/api/v1/runs/{info['run_id']}").body
        assert run["samples"] > 1000, f"a run of more than a second ({run['samples']} samples)"
        assert js_number(page.get_attribute(".run-plot", "data-samples")) == run["samples"], (
            "the plot drew every sample"
        )
        screenshot(page, "run-stopped")

        with page.expect_download() as dl:
            page.click('button[data-download="csv"]')
        download = dl.value
        csv = download.path().read_text(encoding="utf-8").rstrip().split("\n")
        assert re.match(r"^k,t,theta1,", csv[0]), csv[0]
        assert len(csv) - 1 == run["samples"], "one CSV row per recorded sample"
        assert download.suggested_filename == f"run-{run['id']}.csv"


def test_invalid_parameter_shows_the_servers_message_next_to_its_field_and_nothing_changes(
    pw: Playwright,
) -> None:
    """An invalid parameter shows the server's message next to its field, and nothing changes."""
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server)
        expected = server.api("PATCH", f"/api/v1/sessions/{s['id']}", {"params": {"m1": -1}})
        assert expected.status == 422
        error = next((e for e in expected.body["errors"] if e["field"] == "params.m1"), None)
        assert error is not None, expected.body
        message = error["message"]

        open_dashboard(page, server, hash=f"#/s/{s['id']}")
        page.wait_for_selector("#cfg-params-m1")
        page.fill("#cfg-params-m1", "-1")
        page.fill("#cfg-params-l2", "0.25")  # a valid change in the same request: refused with it
        page.click('form.config button[type="submit"]')
        page.wait_for_function("() => document.querySelector('#cfg-params-m1-err').textContent !== ''")
        assert page.text_content("#cfg-params-m1-err") == message
        assert page.get_attribute("#cfg-params-m1", "aria-invalid") == "true"
        # Next to its field: in the same field box, and named by the input's description.
        same_box = page.eval_on_selector(
            "#cfg-params-m1",
            "el => el.closest('.field').contains(document.querySelector('#cfg-params-m1-err'))",
        )
        assert same_box is True, "the message sits in the field's own box"
        assert re.search(r"cfg-params-m1-err", page.get_attribute("#cfg-params-m1", "aria-describedby") or "")
        assert page.text_content("#cfg-params-l2-err") == "", "no message on a valid field"

        now = server.api("GET", f"/api/v1/sessions/{s['id']}").body
        assert strict_json(now["config"]) == strict_json(s["config"]), "the configuration did not change"
        assert now["state"] == "idle"
        screenshot(page, "invalid-parameter")

        # Fixing it applies both changes.
        page.fill("#cfg-params-m1", "0.35")
        page.click('form.config button[type="submit"]')
        page.wait_for_function("() => document.querySelector('.form-status').textContent === 'Saved.'")
        fixed = server.api("GET", f"/api/v1/sessions/{s['id']}").body
        assert object_is(fixed["config"]["params"]["m1"], 0.35)
        assert object_is(fixed["config"]["params"]["l2"], 0.25)
        assert page.text_content("#cfg-params-m1-err") == ""


def test_observer_sees_no_control_buttons_and_cannot_act_through_the_page(pw: Playwright) -> None:
    """An observer (a real observer token) sees no control buttons and cannot act through
    the page."""
    server = Server.start()
    try:
        who = server.api("GET", "/api/v1/whoami")
        if who.status == 404 or (isinstance(who.body, dict) and who.body.get("auth") is False):
            why = "404, no auth routes yet" if who.status == 404 else "auth:false"
            pytest.skip(f"the server runs without auth (whoami: {why}): there are no observers to test")
        minted = server.api("POST", "/api/v1/tokens", {"name": "watcher", "role": "observer"})
        assert minted.status == 201, json.dumps(minted.body)
        observer = minted.body["token"]
        s = create_session(server)
        assert server.api("POST", f"/api/v1/sessions/{s['id']}/start").status == 200

        with browser(pw) as b:
            page = b.page
            open_dashboard(page, server, observer)
            assert page.get_attribute("body", "data-role") == "observer"
            page.wait_for_selector(f'tr[data-session="{s["id"]}"]')
            assert page.query_selector("#create") is None, "no create panel"
            assert page.query_selector('button[data-action="delete"]') is None, "no delete button"
            assert page.is_hidden("#estop"), "no e-stop"
            page.goto(f"{server.base}/#/s/{s['id']}")
            page.wait_for_selector(".run-layout")
            assert page.eval_on_selector_all("button[data-action]", "bs => bs.length") == 0, "no run controls"
            assert page.query_selector('form.config button[type="submit"]') is None, "no apply button"
            assert page.query_selector("#live-ref") is None, "no reference control"
            assert page.eval_on_selector("#cfg-params-m1", "el => el.disabled") is True, (
                "inputs are read-only"
            )
            page.wait_for_function(
                "() => Number(document.querySelector('[data-live=\"t\"]').textContent) > 0.2"
            )
            screenshot(page, "observer-view")
            # The shortcut does nothing for an observer, and the page's own client is refused.
            page.keyboard.press("Control+Shift+Space")
            refused = page.evaluate(
                """async (id) => {
                  const { post } = await import('/assets/js/api.js');
                  try { await post(`/api/v1/sessions/${id}/stop`); return 'accepted'; } catch (e) { return e.status; }
                }""",
                s["id"],
            )
            assert object_is(refused, 403), refused
            assert server.api("GET", f"/api/v1/sessions/{s['id']}").body["state"] == "running"
            assert [p for p in b.problems if not re.search(r"403|401", p)] == []
        server.api("POST", f"/api/v1/sessions/{s['id']}/stop")
    finally:
        server.stop()


def test_observer_view_offers_no_control_with_whoami_answered_as_an_observer(pw: Playwright) -> None:
    """The observer view offers no control (whoami answered as an observer by the test; the
    server's refusal is the test with a real observer token)."""
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server)
        # With auth on, the page still carries the admin's token so its reads succeed: only
        # what the page offers is under test here. The answer is replaced once the page is up.
        page.goto(f"{server.base}/#/sessions")
        page.wait_for_selector('body[data-ready="true"]')
        page.route(
            "**/api/v1/whoami",
            lambda route: route.fulfill(json={"name": "watcher", "role": "observer", "auth": True}),
        )
        if server.token:
            page.fill("#token", server.token)
            page.click('#login button[type="submit"]')
        else:
            page.reload()
        page.wait_for_function("() => document.body.dataset.role === 'observer'")
        assert page.get_attribute("body", "data-role") == "observer"
        page.wait_for_selector(f'tr[data-session="{s["id"]}"]')
        assert page.query_selector("#create") is None, "no create panel"
        assert page.query_selector('button[data-action="delete"]') is None, "no delete button"
        assert page.is_hidden("#estop"), "no e-stop"
        for tab in ["", "/runs", "/analysis"]:
            page.goto(f"{server.base}/#/s/{s['id']}{tab}")
            page.wait_for_selector(".session-body > *")
            assert page.eval_on_selector_all("button[data-action]", "bs => bs.length") == 0, (
                f"no run controls on {tab or 'run'}"
            )
            assert page.query_selector("#simulate") is None
        page.goto(f"{server.base}/#/s/{s['id']}")
        page.wait_for_selector(".run-layout")
        assert page.query_selector('form.config button[type="submit"]') is None, "no apply button"
        assert page.query_selector("#live-ref") is None, "no reference control"
        enabled = page.eval_on_selector_all(
            "form.config input, form.config select", "els => els.filter((e) => !e.disabled).length"
        )
        assert enabled == 0, "every configuration field is read-only"
        page.keyboard.press("Control+Shift+Space")
        page.wait_for_timeout(300)
        assert server.api("GET", f"/api/v1/sessions/{s['id']}").body["state"] == "idle"
        screenshot(page, "observer-view-mocked")


def test_estop_shortcut_from_inside_a_field_ends_a_running_session_with_reason_estop(pw: Playwright) -> None:
    """The e-stop (keyboard shortcut, from inside a field) ends a running session with
    reason e-stop."""
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server)
        open_dashboard(page, server, hash=f"#/s/{s['id']}")
        page.wait_for_selector(".run-layout")
        # The e-stop is the first stop of the keyboard's tab order (on a fresh load: the token
        # stays in the tab's session storage).
        page.reload()
        page.wait_for_selector("#estop:visible")
        page.wait_for_selector(".run-layout")
        page.keyboard.press("Tab")
        assert page.evaluate("() => document.activeElement.id") == "estop"

        page.click('button[data-action="start"]')
        page.wait_for_function("() => Number(document.querySelector('[data-live=\"t\"]').textContent) > 0.5")
        # The stream's own command first: a new final θ1, typed as people write angles.
        page.fill("#live-ref", "5*pi/8")
        page.press("#live-ref", "Enter")
        page.wait_for_function(
            "() => document.querySelector('#live-ref-help').textContent === 'Reference moved.'"
        )
        final = server.api("GET", f"/api/v1/sessions/{s['id']}").body["config"]["maneuver"]["final"][0]
        assert object_is(final, 5 * math.pi / 8), final
        page.focus("#live-ref")
        page.keyboard.press("Control+Shift+Space")
        page.wait_for_selector('body[data-session-state="stopped"]')
        info = server.api("GET", f"/api/v1/sessions/{s['id']}").body
        assert info["state"] == "stopped"
        assert info["reason"] == "e-stop"
        run = server.api("GET", f"/api/v1/runs/{info['run_id']}").body
        assert run["reason"] == "e-stop"
        assert re.search(r"e-stop", page.text_content(".session-head .reason") or "")


def test_a_60s_run_at_1khz_keeps_the_pages_js_heap_bounded(
    pw: Playwright, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 60 s run at 1 kHz keeps the page's JS heap bounded."""
    with lab(pw) as (server, b):
        page, context = b.page, b.context
        s = create_session(server, {"preset": "table1", "maneuver": {"duration_s": 60}})
        assert object_is(s["config"]["loop"]["ts"], 0.001)
        open_dashboard(page, server, hash=f"#/s/{s['id']}")
        page.wait_for_selector(".run-layout")
        cdp = context.new_cdp_session(page)

        def heap() -> int:
            cdp.send("HeapProfiler.collectGarbage")
            return cdp.send("Runtime.getHeapUsage")["usedSize"]

        idle = heap()
        # Long tasks (> 50 ms on the main thread) are reported, not asserted: the host's load
        # reaches them too.
        page.evaluate(
            """() => {
              window.longTasks = [];
              new PerformanceObserver((l) => {
                for (const e of l.getEntries()) window.longTasks.push(e.duration);
              }).observe({ type: 'longtask' });
            }"""
        )
        page.click('button[data-action="start"]')
        page.wait_for_selector('body[data-session-state="running"]')
        samples: list[dict[str, float]] = []
        shot = None
        started = time.monotonic()
        while server.api("GET", f"/api/v1/sessions/{s['id']}").body["state"] == "running":
            if time.monotonic() - started > LONG_RUN_TIMEOUT_S:
                raise TimeoutError(f"timed out after {LONG_RUN_TIMEOUT_S} s: the 60 s run finishing")
            time.sleep(5)
            t = js_number(page.text_content('[data-live="t"]'))
            if t > 24 and not shot:
                shot = screenshot(page, "dashboard-running-25s")
            samples.append({"wall_s": time.monotonic() - started, "t": t, "used": heap()})
        info = server.api("GET", f"/api/v1/sessions/{s['id']}").body
        assert info["state"] == "finished", f"the run ended: {info.get('reason') or ''}"
        received = js_number(page.get_attribute(".plot-box", "data-received"))
        held = js_number(page.get_attribute(".plot-box", "data-held"))
        assert received >= 5500, f"the page received the run ({received} display samples of 6000)"
        assert held == 3000, "the rings hold the 30 s window, not the run"
        redraws = js_number(page.get_attribute(".plot-box", "data-redraws"))
        long_tasks = page.evaluate("() => window.longTasks")
        wall = time.monotonic() - started
        # The plots kept moving through the whole run (a stalled redraw loop gives a handful).
        assert redraws > 2 * wall, f"{redraws} redraws in {wall:.0f} s"
        peak = max((x["used"] for x in samples), default=-math.inf)
        late = [x["used"] for x in samples if x["t"] > 35]
        longest = max([0, *long_tasks])
        report = {
            "bound_bytes": HEAP_BOUND_BYTES,
            "idle_bytes": idle,
            "peak_bytes": peak,
            "received": received,
            "held": held,
            "redraws": redraws,
            "wall_s": wall,
            "long_tasks": len(long_tasks),
            "longest_task_ms": longest,
            "samples": samples,
        }
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        (ARTIFACTS / "heap-60s.json").write_text(json.dumps(report, indent=2))
        with capsys.disabled():
            print(
                f"\nheap after GC: idle {idle / 1048576:.2f} MiB, "
                f"peak during the run {peak / 1048576:.2f} MiB "
                f"(bound {HEAP_BOUND_BYTES / 1048576:g} MiB); {redraws:.0f} redraws in {wall:.1f} s, "
                f"{len(long_tasks)} long tasks (longest {longest:.0f} ms)"
            )
        assert peak < HEAP_BOUND_BYTES, f"peak heap {peak} B over the bound {HEAP_BOUND_BYTES} B"
        # Once the window is full, the heap does not grow with the run.
        assert len(late) >= 2, "samples after the window filled"
        assert max(late) - min(late) < 2 * 1024 * 1024, f"the heap grows after the window is full: {late}"


def test_the_papers_figs_5_and_6_drawn_from_finished_runs_and_the_analysis_of_table_1(pw: Playwright) -> None:
    """The paper's Figs. 5 and 6 drawn from finished runs, and the analysis of Table 1."""
    with lab(pw) as (server, b):
        page = b.page
        for preset, name in [("table1", "figure5"), ("figure6", "figure6")]:
            s = create_session(server, {"preset": preset})
            open_dashboard(page, server, hash=f"#/s/{s['id']}/runs")
            page.click("#simulate")
            page.wait_for_selector(".run-plot[data-samples]", timeout=60_000)
            run_id = page.get_attribute("section.run", "data-run")
            run = server.api("GET", f"/api/v1/runs/{run_id}").body
            assert js_number(page.get_attribute(".run-plot", "data-samples")) == run["samples"]
            prefix = js_string(page, run["summary"]["max_abs_u"])[:4]
            shown = page.text_content('[data-summary="max_abs_u"]') or ""
            assert re.search(f"^{prefix}", shown), f"{shown!r} does not start like {prefix!r}"
            # The fixed e-stop would sit over the figure's corner in an element screenshot.
            page.evaluate("() => { document.getElementById('estop-bar').hidden = true; }")
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            page.locator("section.run").screenshot(path=ARTIFACTS / f"run-{name}.png")
            page.evaluate("() => { document.getElementById('estop-bar').hidden = false; }")
        s = create_session(server)
        page.goto(f"{server.base}/#/s/{s['id']}/analysis")
        page.wait_for_selector(".path-plot canvas", timeout=60_000)
        an = server.api("GET", f"/api/v1/sessions/{s['id']}/analysis").body
        rank = js_string(page, an["controllability_rank"])
        assert re.search(f"rank {rank} of 4", page.text_content('[data-an="ctrb"]') or "")
        assert page.eval_on_selector_all(".poles-panel", "p => p.length") == 2
        assert page.eval_on_selector_all(".path-table tbody tr", "r => r.length") == 19, (
            "π/4 → 3π/4 in steps of π/36"
        )
        screenshot(page, "analysis", full_page=True)


def test_the_page_fits_a_tablet_and_1280x800_without_sideways_scrolling(pw: Playwright) -> None:
    """The page fits a tablet and 1280×800 without sideways scrolling."""
    for width, height, name in [(1280, 800, "desktop"), (820, 1180, "tablet")]:
        with lab(pw, width, height) as (server, b):
            page = b.page
            s = create_session(server)
            open_dashboard(page, server, hash=f"#/s/{s['id']}")
            page.wait_for_selector(".run-layout")
            page.wait_for_timeout(300)
            overflow = page.evaluate("() => document.documentElement.scrollWidth - window.innerWidth")
            assert overflow <= 0, f"{name}: {overflow}px wider than the window"
            # Every input has a label the accessibility tree reads.
            unlabeled = page.eval_on_selector_all(
                "input, select",
                "els => els.filter((el) => !el.labels || el.labels.length === 0).map((el) => el.id || el.name)",
            )
            assert unlabeled == [], name
            # The form's table of symbols and units names only fields the served schema has.
            assert page.get_attribute("form.config", "data-schema-drift") is None, name
            screenshot(page, f"session-{name}")


#: A phone in portrait (an iPhone 12–15's CSS viewport).
PHONE = (390, 844)
#: The smallest touch target (WCAG 2.5.5, Apple's HIG) in CSS px.
MIN_TOUCH_PX = 44

# Everything on screen must fit the viewport's width, and every control must be big enough
# to hit with a finger: buttons and inputs in both dimensions, a link used as a button and a
# disclosure in height; a checkbox is hit through its label, so the label is measured.
_LAYOUT_JS = """(minTouch) => {
  const vw = window.innerWidth;
  // Rendered: not inside a closed <details> (whose content keeps its boxes), not hidden.
  const shown = (el) => {
    const r = el.getBoundingClientRect();
    return r.width > 0 && r.height > 0 && el.checkVisibility({ contentVisibilityAuto: true, visibilityProperty: true });
  };
  const name = (el) => {
    const cls = typeof el.className === 'string' && el.className.trim() ? '.' + el.className.trim().split(/\\s+/).join('.') : '';
    const text = (el.getAttribute('aria-label') || el.textContent || el.value || '').trim().replace(/\\s+/g, ' ').slice(0, 40);
    return `${el.tagName.toLowerCase()}${el.id ? '#' + el.id : ''}${cls} "${text}"`;
  };
  const beyond = [];
  for (const el of document.body.querySelectorAll('*')) {
    if (!shown(el)) continue;
    const r = el.getBoundingClientRect();
    if (r.right > vw + 0.5) beyond.push(`${name(el)} ends at ${r.right.toFixed(0)} px`);
  }
  const small = [];
  const controls = 'button, input, select, textarea, a.button, nav a, summary';
  for (const el of document.querySelectorAll(controls)) {
    if (!shown(el)) continue;
    const check = el.type === 'checkbox' || el.type === 'radio';
    const target = check ? (el.closest('label') || el) : el;
    const r = target.getBoundingClientRect();
    const both = !check && ['BUTTON', 'INPUT', 'SELECT', 'TEXTAREA'].includes(el.tagName);
    if (r.height < minTouch - 0.5 || (both && r.width < minTouch - 0.5)) {
      small.push(`${name(el)} is ${r.width.toFixed(0)}×${r.height.toFixed(0)} px`);
    }
  }
  return { scrollWidth: document.scrollingElement.scrollWidth, innerWidth: vw, beyond, small };
}"""


def assert_fits_a_phone(page: Page, where: str) -> None:
    # Layout settles after the last data arrives (plots size themselves on a resize observer).
    page.wait_for_timeout(400)
    got = page.evaluate(_LAYOUT_JS, MIN_TOUCH_PX)
    problems = []
    if got["scrollWidth"] > got["innerWidth"]:
        problems.append(f"the page scrolls sideways: {got['scrollWidth']} px in {got['innerWidth']} px")
    problems += got["beyond"][:12]
    problems += got["small"][:12]
    assert problems == [], f"{where} on a {PHONE[0]} px phone:\n  " + "\n  ".join(problems)


def wait_for_state(server: Server, sid: str, states: set[str], timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        info = server.api("GET", f"/api/v1/sessions/{sid}").body
        if info["state"] in states:
            return info
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s} s: session {sid} reaching {states} (is {info['state']})")
        time.sleep(0.2)


def test_every_tab_fits_a_390px_phone_with_44px_touch_targets(pw: Playwright) -> None:
    """Every tab fits a 390 px phone: nothing beyond the right edge, no sideways scrolling,
    and every control at least 44 px to touch."""
    with lab(pw, *PHONE) as (server, b):
        page = b.page
        s = create_session(server)
        sid = s["id"]
        simulated = server.api("POST", "/api/v1/runs/simulate", {"session": sid})
        assert simulated.status in (200, 201), json.dumps(simulated.body)
        assert server.api("POST", "/api/v1/devices", {"url": "udp://127.0.0.1:9", "name": "rig-a"}).status == 201

        open_dashboard(page, server)
        page.wait_for_selector(f'tr[data-session="{sid}"]')
        assert_fits_a_phone(page, "sessions")
        screenshot(page, "phone-sessions", full_page=True)
        page.click("#scratch")
        page.wait_for_selector(".scratch form.config")
        assert_fits_a_phone(page, "sessions, configuring a new one")

        page.goto(f"{server.base}/#/s/{sid}")
        page.wait_for_selector(".run-layout")
        assert_fits_a_phone(page, "configure & run")
        screenshot(page, "phone-configure", full_page=True)

        # Live: a run going on, with the reference control shown.
        assert server.api("PATCH", f"/api/v1/sessions/{sid}", {"maneuver": {"duration_s": 3}}).status == 200
        page.reload()
        page.wait_for_selector(".run-layout")
        page.click('button[data-action="start"]')
        page.wait_for_selector("#live-ref:visible")
        page.wait_for_function("() => Number(document.querySelector('[data-live=\"t\"]').textContent) > 0.5")
        page.click("details.stats-help summary")
        assert_fits_a_phone(page, "live, with the counters explained")
        screenshot(page, "phone-live", full_page=True)
        wait_for_state(server, sid, {"finished", "stopped", "faulted"})
        page.wait_for_selector('body[data-session-state="finished"]')
        assert_fits_a_phone(page, "configure & run after the run")
        screenshot(page, "phone-ended", full_page=True)

        page.goto(f"{server.base}/#/s/{sid}/analysis")
        page.wait_for_selector(".path-plot canvas", timeout=60_000)
        page.click(".path details summary")
        assert_fits_a_phone(page, "analysis, with the values along the path")
        screenshot(page, "phone-analysis", full_page=True)

        page.goto(f"{server.base}/#/s/{sid}/runs")
        page.wait_for_selector(".run-plot[data-samples]", timeout=60_000)
        assert_fits_a_phone(page, "runs")
        screenshot(page, "phone-runs", full_page=True)

        page.goto(f"{server.base}/#/devices")
        page.wait_for_selector("tr[data-device]")
        assert_fits_a_phone(page, "devices")
        screenshot(page, "phone-devices", full_page=True)


def login_state(page: Page) -> dict[str, Any]:
    return page.evaluate(
        """() => ({
          tokenShown: !!document.querySelector('#token') && document.querySelector('#token').offsetParent !== null,
          logoutShown: document.querySelector('#logout').offsetParent !== null,
          who: document.querySelector('#who').textContent.trim(),
          role: document.body.dataset.role,
          banner: document.querySelector('#banner').hidden ? '' : document.querySelector('#banner').textContent,
        })"""
    )


def test_a_refused_token_shows_the_login_form_with_the_servers_message_and_no_logout(pw: Playwright) -> None:
    """A bad token, a stored token that was revoked, and a token revoked while the page is
    open: each ends on the login form with the server's own message, no "Log out", no role."""
    with lab(pw) as (server, b):
        page = b.page
        who = server.api("GET", "/api/v1/whoami")
        if who.status == 404 or (isinstance(who.body, dict) and who.body.get("auth") is False):
            pytest.skip("the server runs without auth: no token is ever refused")
        bad = server.api("GET", "/api/v1/whoami", token="plb_not-a-token")
        assert bad.status == 401
        refused_detail = bad.body["detail"]

        page.goto(f"{server.base}/#/sessions")
        page.wait_for_selector('body[data-ready="true"]')
        page.fill("#token", "plb_not-a-token")
        page.click('#login button[type="submit"]')
        page.wait_for_function("() => !document.querySelector('#banner').hidden")
        state = login_state(page)
        assert state["tokenShown"], f"the login form is offered again: {state}"
        assert not state["logoutShown"], f"no Log out for a refused token: {state}"
        assert state["who"] == "" and state["role"] == "none", state
        assert refused_detail in state["banner"], f"the server's message {refused_detail!r}: {state}"

        minted = server.api("POST", "/api/v1/tokens", {"name": "student", "role": "operator"})
        assert minted.status == 201, json.dumps(minted.body)
        open_dashboard(page, server, minted.body["token"])
        assert page.get_attribute("body", "data-role") == "operator"
        assert server.api("DELETE", f"/api/v1/tokens/{minted.body['id']}").status in (200, 204)
        # Revoked under an open page: its next request is refused (the list refreshes).
        page.wait_for_function("() => document.body.dataset.role === 'none'", timeout=10_000)
        state = login_state(page)
        assert state["tokenShown"] and not state["logoutShown"] and state["who"] == "", state
        assert "revoked" in state["banner"] or refused_detail in state["banner"], state
        # And a fresh load of the tab that still held it.
        page.evaluate(f"() => sessionStorage.setItem('pendulab.token', {json.dumps(minted.body['token'])})")
        page.reload()
        page.wait_for_selector('body[data-ready="true"]')
        state = login_state(page)
        assert state["tokenShown"] and not state["logoutShown"], state
        assert state["who"] == "" and state["role"] == "none", state
        assert refused_detail in state["banner"], state
        screenshot(page, "token-refused")


def test_values_typed_for_rho_and_eta_survive_switching_the_controller_and_back(pw: Playwright) -> None:
    """ρ and η typed for LQG are kept through LQR and back, and through a controller that
    has no such fields (open loop) and back; pole-placement poles likewise."""
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server)
        assert s["config"]["controller"]["kind"] == "lqg"
        open_dashboard(page, server, hash=f"#/s/{s['id']}")
        page.wait_for_selector("#cfg-controller-rho")
        page.fill("#cfg-controller-rho", "3")
        page.fill("#cfg-controller-eta", "7")
        for kind in ["lqr", "lqg", "open_loop", "lqg", "lqr"]:
            page.select_option("#cfg-controller-kind", kind)
            if kind == "open_loop":
                assert page.query_selector("#cfg-controller-rho") is None
                continue
            got = (page.input_value("#cfg-controller-rho"), page.input_value("#cfg-controller-eta"))
            assert got == ("3", "7"), f"after switching to {kind}: ρ, η = {got}"
        page.select_option("#cfg-controller-kind", "pole_placement")
        page.fill("#cfg-controller-poles-0-re", "-7")
        page.select_option("#cfg-controller-kind", "lqr")
        page.select_option("#cfg-controller-kind", "pole_placement")
        assert page.input_value("#cfg-controller-poles-0-re") == "-7"
        # What is sent is what is shown.
        page.select_option("#cfg-controller-kind", "lqr")
        page.click('form.config button[type="submit"]')
        page.wait_for_function("() => document.querySelector('.form-status').textContent === 'Saved.'")
        ctrl = server.api("GET", f"/api/v1/sessions/{s['id']}").body["config"]["controller"]
        assert ctrl["kind"] == "lqr" and object_is(ctrl["rho"], 3) and object_is(ctrl["eta"], 7), ctrl


def test_configure_and_run_shows_the_last_runs_plots_on_return(pw: Playwright) -> None:
    """Back on "Configure & run" after a run (from another tab, or on a fresh load), the
    plots show the last run, not empty axes."""
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server, {"preset": "table1", "maneuver": {"duration_s": 2}})
        open_dashboard(page, server, hash=f"#/s/{s['id']}")
        page.wait_for_selector(".run-layout")
        page.click('button[data-action="start"]')
        page.wait_for_selector('body[data-session-state="finished"]', timeout=30_000)
        page.click('nav.tabs a[href$="/analysis"]')
        page.wait_for_selector(".analysis")
        page.click('nav.tabs a:has-text("Configure")')
        page.wait_for_selector(".run-layout")
        page.wait_for_function("() => Number(document.querySelector('.plot-box').dataset.held || 0) > 100", timeout=15_000)
        t = live_number(page, "t")
        assert 1.9 <= t <= 2.0, f"the readout shows the run's end (t = {t})"
        page.reload()
        page.wait_for_selector(".run-layout")
        page.wait_for_function("() => Number(document.querySelector('.plot-box').dataset.held || 0) > 100", timeout=15_000)
        held = js_number(page.get_attribute(".plot-box", "data-held"))
        # 2 s at the display's 100 samples per second.
        assert 190 <= held <= 201, held
        screenshot(page, "configure-after-run")


def test_a_lost_server_is_said_plainly_and_the_page_recovers_when_it_is_back(pw: Playwright) -> None:
    """With the server gone the page says so ("cannot reach the server at …, retrying") and
    the disabled buttons say why; a new server on the same port and data directory brings
    the page back by itself."""
    server = Server.start()
    successor: Server | None = None
    try:
        s = create_session(server)
        with browser(pw) as b:
            page = b.page
            open_dashboard(page, server, hash=f"#/s/{s['id']}")
            page.wait_for_selector('button[data-action="start"]:enabled')
            server.halt()
            page.wait_for_selector("#offline:visible", timeout=15_000)
            text = page.text_content("#offline") or ""
            assert re.search(rf"cannot reach the server at {re.escape(server.base)}", text, re.I), text
            assert re.search(r"retrying", text, re.I), text
            start = page.locator('button[data-action="start"]')
            assert start.is_disabled(), "the run controls cannot act on a server that is gone"
            assert re.search(r"cannot reach the server", start.get_attribute("title") or "", re.I)
            screenshot(page, "server-lost")

            successor = Server.start(listen=server.listen, data_dir=server.data_dir)
            page.wait_for_selector("#offline", state="hidden", timeout=30_000)
            page.wait_for_selector('button[data-action="start"]:enabled', timeout=15_000)
            assert not re.search(r"cannot reach", page.get_attribute('button[data-action="start"]', "title") or "", re.I)
            page.click('button[data-action="start"]')
            page.wait_for_selector('body[data-session-state="running"]', timeout=15_000)
            page.wait_for_function(
                "() => Number(document.querySelector('[data-live=\"t\"]').textContent) > 0.3", timeout=20_000
            )
            successor.api("POST", f"/api/v1/sessions/{s['id']}/stop")
            # The page's failed requests while the server was gone are expected here.
            assert [p for p in b.problems if not re.search(r"ERR_CONNECTION_REFUSED|WebSocket|Failed to fetch|net::", p)] == []
    finally:
        if successor is not None:
            successor.stop()
        server.stop()


def test_a_run_shows_its_progress_and_ends_with_an_outcome_banner_linked_to_analysis_and_runs(
    pw: Playwright,
) -> None:
    """While a run goes on the page shows t / duration and a progress bar; when it ends, a
    banner says how (finished and did not settle; faulted: why) and links to the Analysis
    tab and to the run in Runs."""
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server, {"preset": "table1", "maneuver": {"duration_s": 3}})
        sid = s["id"]
        open_dashboard(page, server, hash=f"#/s/{sid}")
        page.wait_for_selector(".run-layout")
        assert page.query_selector(".outcome:visible") is None, "no outcome before the first run"
        page.click('button[data-action="start"]')
        page.wait_for_function("() => Number(document.querySelector('[data-live=\"t\"]').textContent) > 1.0")
        text = page.text_content("[data-progress]") or ""
        m = re.search(r"([\d.]+)\s*/\s*3\s*s", text)
        assert m, f"t / duration while running: {text!r}"
        bar = page.eval_on_selector("progress.run-progress", "p => ({ value: p.value, max: p.max })")
        assert bar["max"] == 3 and 0 < bar["value"] <= 3, bar
        page.wait_for_selector('body[data-session-state="finished"]', timeout=30_000)
        info = server.api("GET", f"/api/v1/sessions/{sid}").body
        run = server.api("GET", f"/api/v1/runs/{info['run_id']}").body
        assert run["summary"]["settling_time_s"] is None, "3 s of the 25 s maneuver does not settle"
        page.wait_for_selector(".outcome:visible")
        outcome = page.text_content(".outcome") or ""
        assert re.search(r"finished", outcome, re.I) and re.search(r"did not settle", outcome, re.I), outcome
        assert page.get_attribute(".outcome a.to-analysis", "href") == f"#/s/{urllib.parse.quote(sid)}/analysis"
        assert page.get_attribute(".outcome a.to-run", "href") == f"#/s/{urllib.parse.quote(sid)}/runs/{urllib.parse.quote(run['id'])}"
        bar = page.eval_on_selector("progress.run-progress", "p => ({ value: p.value, max: p.max })")
        assert bar["value"] >= 2.9, f"the bar is full at the end: {bar}"
        screenshot(page, "outcome-finished")
        page.click(".outcome a.to-run")
        page.wait_for_selector(f'section.run[data-run="{run["id"]}"]')

        # A run the envelope ends: open loop, no torque, link 2 falls over.
        page.goto(f"{server.base}/#/s/{sid}")
        page.wait_for_selector(".run-layout")
        page.click('button[data-action="reset"]')
        page.wait_for_selector('body[data-session-state="idle"]')
        assert page.query_selector(".outcome:visible") is None, "a reset session shows no outcome"
        patched = server.api(
            "PATCH", f"/api/v1/sessions/{sid}",
            {"controller": {"kind": "open_loop", "u": 0}, "maneuver": {"duration_s": 10, "initial": [0.8, 0, 1.4, 0]}},
        )
        assert patched.status == 200, json.dumps(patched.body)
        page.reload()
        page.wait_for_selector(".run-layout")
        page.click('button[data-action="start"]')
        page.wait_for_selector('body[data-session-state="faulted"]', timeout=30_000)
        reason = server.api("GET", f"/api/v1/sessions/{sid}").body["reason"]
        page.wait_for_selector(".outcome:visible")
        outcome = page.text_content(".outcome") or ""
        assert re.search(r"faulted", outcome, re.I) and reason in outcome, f"{outcome!r} names {reason!r}"
        screenshot(page, "outcome-faulted")


def test_loop_counters_are_named_in_plain_words_and_analysis_says_u0(pw: Playwright) -> None:
    """No "drops" for a student to decode: the loop's counters carry plain names and say
    what they count; the Analysis tab writes the equilibrium torque u₀ as the API's u0 does."""
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server)
        open_dashboard(page, server)
        page.wait_for_selector(f'tr[data-session="{s["id"]}"]')
        headers = page.eval_on_selector_all("table.sessions th", "ths => ths.map((t) => t.textContent.trim())")
        assert not any(re.search(r"drop", h, re.I) for h in headers), headers
        lost = page.locator("table.sessions th[title]")
        assert lost.count() >= 1, "the counter's column explains itself"
        assert re.search(r"live", lost.first.get_attribute("title") or "", re.I)

        page.goto(f"{server.base}/#/s/{s['id']}")
        page.wait_for_selector("dl.stats")
        labels = page.eval_on_selector_all(
            "dl.stats dt", "dts => dts.map((d) => ({ text: d.textContent.trim(), title: d.title }))"
        )
        assert not any(re.search(r"drop", x["text"], re.I) for x in labels), labels
        assert all(x["title"] for x in labels), f"every counter says what it counts: {labels}"
        page.click("details.stats-help summary")
        assert page.is_visible("details.stats-help dl")

        page.goto(f"{server.base}/#/s/{s['id']}/analysis")
        page.wait_for_selector(".analysis h3")
        text = page.text_content(".analysis") or ""
        assert "u_ss" not in text and "uss" not in text, "one name for the equilibrium torque"
        gain = page.text_content(".analysis h3") or ""
        assert "u₀" in gain, gain


def test_help_texts_show_no_raw_markup(pw: Playwright) -> None:
    """The help under each field comes from the OpenAPI descriptions: their `code` spans
    and x_{j+1}, e^{s Ts} render as code, subscripts and superscripts, never as raw
    backticks or braces, for every controller and every choice of every menu."""
    raw = re.compile(r"`|_\{|\^\{")
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server)
        open_dashboard(page, server, hash=f"#/s/{s['id']}")
        page.wait_for_selector("form.config")
        scan = """() => {
          const seen = [];
          for (const el of document.querySelectorAll('form.config .help, form.config [title], form.config option')) {
            if (el.matches('.help') && el.offsetParent !== null) seen.push(el.textContent);
            if (el.title) seen.push(el.title);
          }
          return seen;
        }"""
        kinds = page.eval_on_selector_all("#cfg-controller-kind option", "os => os.map((o) => o.value)")
        seen: list[str] = []
        codes = 0
        for kind in kinds:
            page.select_option("#cfg-controller-kind", kind)
            menus = page.eval_on_selector_all("form.config select", "ss => ss.map((s) => s.id)")
            for sel in [m for m in menus if m != "cfg-controller-kind"]:
                for value in page.eval_on_selector_all(f"#{sel} option", "os => os.map((o) => o.value)"):
                    page.select_option(f"#{sel}", value)
                    seen += page.evaluate(scan)
                    codes += page.eval_on_selector_all("form.config .help code", "cs => cs.length")
        shown_raw = sorted({t for t in seen if raw.search(t)})
        assert shown_raw == [], "raw markup in help:\n  " + "\n  ".join(shown_raw)
        assert codes > 0, "code spans render as code elements"
        page.select_option("#cfg-controller-kind", "lqg")
        page.select_option("#cfg-maneuver-schedule-rule", "stair")
        assert page.eval_on_selector("#cfg-maneuver-schedule-rule-help", "h => !!h.querySelector('sub')")
        screenshot(page, "help-rendered")


def test_a_simulated_truth_apart_from_the_design_is_set_shown_refused_and_removed_from_the_page(
    pw: Playwright,
) -> None:
    """The form sets a truth the controller is not designed on, and a noisy motor; the page
    says where the truth differs; a bad truth is refused at its field and changes nothing;
    unticked, the truth is the design again."""
    with lab(pw) as (server, b):
        page = b.page
        s = create_session(server)
        assert "plant" not in s["config"]
        open_dashboard(page, server, hash=f"#/s/{s['id']}")
        page.wait_for_selector("#cfg-plant-apart")
        assert not page.is_checked("#cfg-plant-apart")
        assert not page.is_visible("#cfg-plant-m2"), "no truth of its own: its fields are hidden"
        assert "integrates the design model itself" in page.text_content(".plant-diff")
        assert not page.is_visible(".truth-differs")

        page.check("#cfg-plant-apart")
        assert page.input_value("#cfg-plant-m2") == page.input_value("#cfg-params-m2") == "0.5"
        page.fill("#cfg-plant-m2", "0.6")
        page.fill("#cfg-plant-cf1", "0.05")
        page.fill("#cfg-actuator-noise_std_nm", "0.01")
        page.click('form.config button[type="submit"]')
        page.wait_for_function("() => document.querySelector('.form-status').textContent === 'Saved.'")
        cfg = server.api("GET", f"/api/v1/sessions/{s['id']}").body["config"]
        assert object_is(cfg["plant"]["m2"], 0.6) and object_is(cfg["plant"]["cf1"], 0.05), cfg["plant"]
        assert object_is(cfg["params"]["m2"], 0.5) and object_is(cfg["params"].get("cf1", 0), 0), cfg["params"]
        assert object_is(cfg["actuator"]["noise_std_nm"], 0.01), cfg.get("actuator")
        diff = page.text_content(".plant-diff")
        assert "m₂ 0.5 → 0.6 kg" in diff and "cf₁ 0 → 0.05 N·m" in diff, diff
        assert page.get_attribute(".plant-diff", "data-differences") == "2"
        page.wait_for_selector(".truth-differs:not([hidden])")
        assert "(2)" in page.text_content(".truth-differs")

        # Refused at its own field; nothing changes.
        page.fill("#cfg-plant-m2", "-1")
        page.click('form.config button[type="submit"]')
        page.wait_for_selector('[data-path="plant.m2"].invalid')
        assert page.text_content("#cfg-plant-m2-err"), "the server's rule is shown at plant.m2"
        again = server.api("GET", f"/api/v1/sessions/{s['id']}").body["config"]
        assert again == cfg, "a refused truth changes nothing"

        # The design again.
        page.fill("#cfg-plant-m2", "0.6")
        page.uncheck("#cfg-plant-apart")
        page.click('form.config button[type="submit"]')
        page.wait_for_function("() => document.querySelector('.form-status').textContent === 'Saved.'")
        cfg = server.api("GET", f"/api/v1/sessions/{s['id']}").body["config"]
        assert "plant" not in cfg, cfg
        assert "integrates the design model itself" in page.text_content(".plant-diff")
        page.wait_for_selector(".truth-differs[hidden]", state="attached")
        screenshot(page, "simulated-truth")
