"""One dashboard over many sites, in a real browser: two real servers joined as zenoh peers
on loopback; the dashboard of one lists both and plots the other's session live, read-only,
with the link to the owning node."""

from __future__ import annotations

import json
import socket

from playwright.sync_api import Playwright

from harness import Server, browser, open_dashboard, screenshot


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
                # Live: samples keep arriving and the plot is redrawn.
                received = "() => Number(document.querySelector('.remote-session .plot-box').dataset.received || 0)"
                page.wait_for_function(f"({received})() > 1000")
                first = page.evaluate(received)
                page.wait_for_function(f"({received})() > {first} + 500")
                assert int(page.get_attribute(".remote-session .plot-box", "data-redraws") or 0) > 1
                # Read-only: the page offers no control of a remote session.
                assert page.locator(".remote-session button").count() == 0
                screenshot(page, "sites-remote-session")

                r = b.api("POST", f"/api/v1/sessions/{sid}/stop")
                assert r.status == 200, json.dumps(r.body)
                page.wait_for_function(
                    "() => document.querySelector('[data-remote-state]').textContent === 'stopped'"
                )
                assert br.problems == [], f"the page logged errors: {br.problems}"
        finally:
            b.stop()
    finally:
        a.stop()
