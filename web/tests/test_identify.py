"""The dashboard's identification and live residual in a real browser against the real
server: a finished run identified from the Runs view (progress, the parameters with their
standard errors, the fit plot), the result applied to the session's design model, and the
residual plotted live on a session whose truth is heavier than its design."""

from __future__ import annotations

import json
import re
from typing import Any

from playwright.sync_api import Playwright, expect

from harness import Server, lab, open_dashboard, screenshot

#: Table 1 with link 2 heavier, its centre of mass moved, rotors and friction behind a
#: 6:1 gear: the truth the excitation run integrates.
PLANT = {
    "m1": 0.33, "m2": 0.56, "l1": 0.3, "l2": 0.3, "d1": 0.012, "d2": 0.008,
    "r1": 0.16, "r2": 0.17, "i_o1": 0.0098, "i_g2": 0.0041,
    "cf1": 0.08, "cf2": 0.05, "ir": 4e-5, "gr": 6.0,
}


def session(server: Server, body: dict[str, Any]) -> str:
    r = server.api("POST", "/api/v1/sessions", body)
    assert r.status == 201, json.dumps(r.body)
    return r.body["id"]


def test_a_finished_run_is_identified_and_applied_to_the_design_model(pw: Playwright) -> None:
    with lab(pw) as (server, b):
        # A 20 s excitation swing on the heavier truth, recorded as a batch run of this
        # session: the speeds sweep from rest to large and back below upright energy.
        sid = session(server, {
            "preset": "table1",
            # The masses as the rig's (a scale weighs them): the fit solves the rest.
            "params": {"gr": 6.0, "m1": 0.33, "m2": 0.56},
            "controller": {"kind": "excitation", "signal": "swing", "amplitude_nm": 2.0,
                           "level": 0.9, "f_hi_hz": 6.0, "use_true_state": True},
            "sensor": {"noise_std_rad": [4.4e-4, 4.4e-4], "seed": 3},
            "maneuver": {"duration_s": 20.0},
        })
        r = server.api("PATCH", f"/api/v1/sessions/{sid}", {"plant": PLANT})
        assert r.status == 200, json.dumps(r.body)
        r = server.api("POST", "/api/v1/runs/simulate", {"session": sid})
        assert r.status == 201, json.dumps(r.body)
        run = r.body["run_id"]

        page = b.page
        open_dashboard(page, server, hash=f"#/s/{sid}/runs/{run}")
        button = page.locator("#identify")
        expect(button).to_be_visible()
        button.click()
        box = page.locator("[data-identify]")
        expect(box).to_have_attribute("data-state", "done", timeout=60_000)
        # Every base parameter with its estimate; the well-excited ones with a standard error.
        for name in ["M11", "M22", "m2r2", "m1r1_m2l1"]:
            row = box.locator(f'tr[data-param="{name}"]')
            expect(row).to_be_visible()
            expect(row.locator("td").nth(4)).not_to_have_text("—")
        m22 = float(box.locator('[data-value="M22"]').text_content() or "nan")
        truth = 0.0041 + 0.56 * 0.17**2 + 4e-5 * 36
        assert abs(m22 - truth) < 0.02 * truth, (m22, truth)
        # The fit plot: measured and modelled torque drawn.
        fit = box.locator(".fit-plot")
        expect(fit.locator("canvas")).to_be_visible()
        assert int(fit.get_attribute("data-points") or "0") > 100
        screenshot(page, "identify-fit")

        job = server.api("GET", f"/api/v1/identify/{box.get_attribute('data-job')}").body
        page.locator("#apply-identified").click()
        expect(page.locator(".apply-status")).to_have_attribute("data-applied", "true")
        params = server.api("GET", f"/api/v1/sessions/{sid}").body["config"]["params"]
        for k, v in job["result"]["params"].items():
            assert params[k] == v, (k, params[k], v)


def test_the_live_panel_plots_the_residual_of_a_heavier_truth(pw: Playwright) -> None:
    with lab(pw) as (server, b):
        sid = session(server, {"preset": "table1", "maneuver": {"duration_s": 3.0}})
        design = server.api("GET", f"/api/v1/sessions/{sid}").body["config"]["params"]
        heavy = dict(design, m2=design["m2"] * 1.2)
        r = server.api("PATCH", f"/api/v1/sessions/{sid}", {"plant": heavy})
        assert r.status == 200, json.dumps(r.body)
        page = b.page
        open_dashboard(page, server, hash=f"#/s/{sid}")
        page.locator('button[data-action="start"]').click()
        plot = page.locator(".residual-plot")
        expect(plot.locator("canvas")).to_be_visible()
        expect(plot).to_have_attribute("data-residuals", re.compile(r"^[1-9]\d+$"), timeout=20_000)
        last = float(plot.get_attribute("data-last-omega2") or "nan")
        assert last == last and abs(last) > 0.0, last
        readout = page.locator('[data-live="residual"]')
        expect(readout).not_to_have_text("—")
        screenshot(page, "live-residual")
