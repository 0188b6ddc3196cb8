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
