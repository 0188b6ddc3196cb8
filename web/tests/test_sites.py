"""One dashboard over many sites, in a real browser: two real servers joined as zenoh peers
on loopback; the dashboard of one lists both, plots the other's session live with the link
to the owning node, and sends that session's commands to the owning node with a token of
that node, showing the owner's refusals as it said them."""

from __future__ import annotations

import json
import socket

from playwright.sync_api import Playwright, expect

from harness import Server, browser, js_number, open_dashboard, screenshot, wait_until


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_sites_lists_both_nodes_and_plots_a_remote_session_live(pw: Playwright) -> None:
    zport = free_port()
    a = Server.start(["--node", "web-a", "--zenoh-listen", f"tcp/127.0.0.1:{zport}"])
    try:
        b = Server.start(["--node", "web-b", "--zenoh-connect", f"tcp/127.0.0.1:{zport}"])
        try:
            r = b.api("POST", "/api/v1/sessions", {"preset": "table1", "maneuver": {"duration_s": 30}})
            assert r.status == 201, json.dumps(r.body)
            sid = r.body["id"]
            with browser(pw) as br:
                page = br.page
                open_dashboard(page, a, hash="#/sites")
                remote = f'article.site[data-node="web-b"]'
                page.wait_for_selector(f'{remote} tr[data-session="{sid}"][data-state="idle"]')
                assert "(this node)" in page.text_content('article.site[data-node="web-a"] h2')
                assert page.locator('article.site[data-node="web-b"] .this-node').count() == 0
                assert page.get_attribute(f"{remote} h2 a.open-remote", "href") == f"{b.base}/"
                assert page.locator('article.site[data-node="web-a"] a.open-remote').count() == 0

                r = b.api("POST", f"/api/v1/sessions/{sid}/start")
                assert r.status == 200, json.dumps(r.body)
                page.click(f'{remote} tr[data-session="{sid}"] a')
                page.wait_for_selector(f'.remote-session[data-node="web-b"][data-session="{sid}"]')
                assert page.get_attribute(".remote-session a.open-remote", "href") == f"{b.base}/#/s/{sid}"
                # Live: samples keep arriving and the plot is redrawn. Polled from Python: the
                # page's CSP forbids the eval that wait_for_function's predicate needs.
                def received() -> float:
                    return js_number(page.get_attribute(".remote-session .plot-box", "data-received"))

                first = wait_until("1000 remote samples in the plot", lambda: (n := received()) > 1000 and n)
                wait_until(f"500 samples more than {first:g}", lambda: received() > first + 500)
                assert js_number(page.get_attribute(".remote-session .plot-box", "data-redraws")) > 1
                # Commands go to web-b itself, which this test's web-b does not admit from
                # web-a's page (no --allowed-origins): the test below drives it.
                assert page.locator("[data-remote-action]").count() == 3
                screenshot(page, "sites-remote-session")

                r = b.api("POST", f"/api/v1/sessions/{sid}/stop")
                assert r.status == 200, json.dumps(r.body)
                expect(page.locator("[data-remote-state]")).to_have_text("stopped")
                assert br.problems == [], f"the page logged errors: {br.problems}"
        finally:
            b.stop()
    finally:
        a.stop()


def test_a_remote_session_is_driven_on_its_own_node_with_that_nodes_token(pw: Playwright) -> None:
    zport = free_port()
    a = Server.start(["--node", "web-a", "--zenoh-listen", f"tcp/127.0.0.1:{zport}"])
    try:
        # web-b admits commands from web-a's page, checked with web-b's own tokens.
        b = Server.start(
            ["--node", "web-b", "--zenoh-connect", f"tcp/127.0.0.1:{zport}", "--allowed-origins", a.base]
        )
        try:
            r = b.api("POST", "/api/v1/sessions", {"preset": "table1", "maneuver": {"duration_s": 30}})
            assert r.status == 201, json.dumps(r.body)
            sid = r.body["id"]
            r = b.api("POST", "/api/v1/tokens", {"name": "watcher", "role": "observer"})
            assert r.status == 201, json.dumps(r.body)
            observer = r.body["token"]
            # web-a's page may connect to web-b once web-a knows it (its CSP, per page load).
            wait_until(
                "web-b's origin in web-a's page policy",
                lambda: b.base in a.api("GET", "/", token=None).headers.get("content-security-policy", ""),
            )
            with browser(pw) as br:
                page = br.page
                open_dashboard(page, a, hash=f"#/sites/web-b/{sid}")
                page.wait_for_selector(f'.remote-session[data-node="web-b"][data-session="{sid}"]')
                verdict = page.locator(".remote-verdict")
                form = page.locator("form.remote-login")
                expect(form).to_be_hidden()

                # The first command asks for a token of web-b; web-a's own is not one.
                page.click('[data-remote-action="start"]')
                expect(form).to_be_visible()
                page.fill("#remote-token", a.token or "")
                page.click('form.remote-login button[type="submit"]')
                expect(verdict).to_have_attribute("data-outcome", "refused")
                expect(verdict).to_contain_text("web-b refused the token (401)")
                expect(form).to_be_visible()
                assert b.api("GET", f"/api/v1/sessions/{sid}").body["state"] == "idle"

                # An observer of web-b is known there, and refused the command.
                page.fill("#remote-token", observer)
                page.click('form.remote-login button[type="submit"]')
                expect(verdict).to_contain_text("(403)")
                assert b.api("GET", f"/api/v1/sessions/{sid}").body["state"] == "idle"
                screenshot(page, "sites-remote-refused")

                # Another token is asked for: web-b's admin's. web-b accepts, the session runs
                # there, the plot moves.
                expect(form).to_be_visible()
                page.fill("#remote-token", b.token or "")
                page.click('form.remote-login button[type="submit"]')
                expect(verdict).to_have_attribute("data-outcome", "accepted")
                expect(verdict).to_contain_text("web-b accepted start")
                assert b.api("GET", f"/api/v1/sessions/{sid}").body["state"] == "running"
                wait_until(
                    "remote samples in the plot",
                    lambda: js_number(page.get_attribute(".remote-session .plot-box", "data-received")) > 500,
                )
                # The token is kept for the tab: the next command asks for nothing.
                page.click('[data-remote-action="stop"]')
                expect(verdict).to_contain_text("web-b accepted stop")
                expect(form).to_be_hidden()
                expect(page.locator("[data-remote-state]")).to_have_text("stopped")
                assert b.api("GET", f"/api/v1/sessions/{sid}").body["state"] == "stopped"
                screenshot(page, "sites-remote-commands")
                assert br.problems == [], f"the page logged errors: {br.problems}"
        finally:
            b.stop()
    finally:
        a.stop()
