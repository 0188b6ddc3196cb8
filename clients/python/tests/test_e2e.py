"""Sessions and runs end to end against the real server: configure, drive, wait, fetch,
export; samples equal the server's own CSV; the WebSocket stream is gap-free."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest

import pendulab
from pendulab.columns import csv_header

pytestmark = pytest.mark.timeout(60)


def test_a_session_runs_end_to_end(lab: pendulab.Lab) -> None:
    names = [p["name"] for p in lab.presets()]
    assert {"table1", "figure6"} <= set(names)
    s = lab.sessions.create(
        preset="table1",
        params={"m2": 0.4},
        controller="lqr",
        maneuver={"duration_s": 2.0},
        real_time_factor=4.0,
    )
    assert s.state == "idle" and s.run_id is None
    assert s.config["params"]["m2"] == 0.4 and s.config["params"]["m1"] == 0.3, "merged over table1"
    assert s.config["controller"]["kind"] == "lqr"
    # A merge patch: one member changed, one back to its default, the rest kept.
    s.patch(params={"m2": 0.45}, loop={"u_max": 3.0})
    assert s.config["params"]["m2"] == 0.45 and s.config["loop"]["u_max"] == 3.0
    s.patch({"loop": {"u_max": None}})
    assert "u_max" not in s.config["loop"] or s.config["loop"]["u_max"] is None
    assert s.id in {x.id for x in lab.sessions.list()}
    assert lab.sessions.get(s.id).config == s.config

    s.start()
    assert s.state == "running" and s.run_id
    s.pause()
    assert s.state == "paused"
    s.resume()
    assert s.state == "running"
    run = s.wait(timeout=30)
    assert run.id == s.run_id and run.state == "finished", run.info
    assert run.session_id == s.id
    assert run.summary is not None and run.summary["steps"] == 2000 and not run.summary["diverged"]
    assert run.info["samples"] == 2000
    assert s.refresh().state == "finished"
    # A finished run waits no longer.
    assert s.wait(timeout=5).id == run.id
    assert [r.id for r in lab.runs.list(session=s)] == [run.id]
    assert run.id in {r.id for r in lab.runs.list()}
    st = s.stats()
    assert st["steps"] == 2000 and st["target_period_us"] == pytest.approx(250.0)
    frame = s.frame()
    assert frame["state"] == "finished" and frame.get("k") == 1999 and len(frame.get("x") or []) == 4
    last_run = s.run()
    assert last_run is not None and last_run.id == run.id
    assert [r.id for r in s.runs()] == [run.id]

    x = run.samples()
    assert isinstance(x, np.ndarray) and x.dtype.names == tuple(c.name for c in pendulab.COLUMNS)
    assert len(x) == 2000 and (x["k"] == np.arange(2000)).all()
    assert np.allclose(x["t"], x["k"] * 1e-3, atol=1e-12)
    assert abs(x["theta2"] - math.pi / 2).max() == pytest.approx(run.summary["max_theta2_dev"], abs=1e-12)
    assert abs(x["u"]).max() == pytest.approx(run.summary["max_abs_u"], abs=1e-12)

    s.reset()
    assert s.state == "idle"
    s.delete()
    with pytest.raises(pendulab.NotFound):
        lab.sessions.get(s.id)
    # Its run stays.
    assert lab.runs.get(run.id).state == "finished"


def test_a_stop_and_an_estop_end_runs_stopped(lab: pendulab.Lab) -> None:
    s = lab.sessions.create(maneuver={"duration_s": 30.0})
    s.start()
    s.stop()
    assert s.state == "stopped"
    run = s.wait(timeout=10)
    assert run.state == "stopped" and run.summary is not None
    s.reset().start()
    s.estop()
    run = s.wait(timeout=10)
    assert run.state == "stopped" and run.reason == "e-stop", run.info
    s.delete()


def test_samples_equal_the_servers_csv_export(lab: pendulab.Lab, tmp_path: Path) -> None:
    run = lab.simulate("table1", maneuver={"duration_s": 1.5})
    assert run.state == "finished" and run.session_id is None
    x = run.samples()
    path = run.export("csv", tmp_path / "run.csv")
    text = path.read_text()
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == csv_header().split(","), "the column table is the server's CSV header"
    assert len(rows) - 1 == len(x) == 1500
    for i, row in enumerate(rows[1:]):
        for c, cell in zip(pendulab.COLUMNS, row, strict=True):
            # The server prints shortest round-trip numbers: equal to the last bit.
            want = float(cell)
            got = float(x[c.name][i])
            assert got == want or (math.isnan(got) and math.isnan(want)), (i, c.name, cell, got)
    df = run.samples(as_frame=True)
    assert list(df.columns) == rows[0] and len(df) == 1500
    assert (df["u"].to_numpy() == x["u"]).all()
    # The other exports are the server's bytes.
    mcap = run.export("mcap", tmp_path / "run.mcap")
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"
    js = run.export("json", tmp_path / "run.json")
    assert js.stat().st_size > 0
    with pytest.raises(ValueError):
        run.export("xlsx", tmp_path / "x")


def test_simulate_merges_over_a_preset_and_analysis_matches(lab: pendulab.Lab) -> None:
    run = lab.simulate("figure6", maneuver={"duration_s": 0.5})
    assert run.config["params"]["l1"] == 0.2 and run.config["maneuver"]["duration_s"] == 0.5
    assert run.summary is not None and run.summary["steps"] == 500
    a = lab.analysis(run.config)
    assert a.Phi.shape == (4, 4) and a.Gamma.shape == (4, 1) and a.K.shape == (4,)
    # eq. (27): the closed loop Φ − ΓK has the poles the server reports.
    poles = np.linalg.eigvals(a.Phi - a.Gamma @ a.K.reshape(1, 4))
    assert np.allclose(np.sort_complex(poles), np.sort_complex(a.closed_loop_poles), atol=1e-9)
    assert a.controllability_rank == 4 and a.riccati_residual is not None and a.riccati_residual < 1e-9


def test_the_websocket_stream_is_gap_free(lab: pendulab.Lab) -> None:
    s = lab.sessions.create(maneuver={"duration_s": 1.0}, real_time_factor=2.0)
    with s.stream(batch_hz=100, fields="k,x,u", queue=1024) as st:
        assert st.subscribed["fields"] == "k,x,u" and st.subscribed["batch_hz"] == 100
        s.start()
        frames = list(st.frames(run=s.run_id, idle_timeout=10))
        assert st.dropped == 0
    ks = [smp["k"] for f in frames for smp in f["samples"]]
    assert ks == list(range(1000)), f"{len(ks)} samples, first {ks[:3]}, last {ks[-3:]}"
    for f in frames:
        assert f["k0"] == f["samples"][0]["k"] and f["run"] == s.run_id
        assert set(f["samples"][0]) == {"k", "x", "u"}
    seqs = [f["seq"] for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    s.delete()


def test_a_stream_command_is_acknowledged(lab: pendulab.Lab) -> None:
    s = lab.sessions.create(maneuver={"duration_s": 20.0})
    with s.stream(batch_hz=10, decimation=100, fields="k") as st:
        s.start()
        st.set_reference(2.0)
        replies = []
        while len(replies) < 1:
            m = st.recv(timeout=10)
            if m["type"] in ("ack", "error"):
                replies.append(m)
        assert replies[0] == {"type": "ack", "v": 1, "command": "set_reference"}, replies
        st.estop()
        while True:
            m = st.recv(timeout=10)
            if m["type"] == "event" and m["event"] == "run_ended":
                assert m["state"] == "stopped" and m.get("reason") == "e-stop", m
                break
    assert s.refresh().config["maneuver"]["final"][0] == 2.0
    s.delete()
