"""Studies on Ray (a local ``ray.init(num_cpus=2)``, two workers): the points a Ray study
computes are the server's for the same request, bit for bit, and so is its summary;
progress is reported chunk by chunk; cancel keeps what finished. Skipped when Ray is not
installed (the ``ray`` extra is optional)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from conftest import ServerProc
from pendulab import core

ray = pytest.importorskip("ray")
from pendulab.ray_study import run_study  # noqa: E402

pytestmark = pytest.mark.timeout(120)

_TABLE1 = core.preset("table1")
#: Three link-2 masses, two seeds each, with the torque bisection; 4 s maneuvers (the point
#: of the test is equality, not the paper's 25 s).
REQUEST: dict[str, Any] = {
    "base": {**_TABLE1, "maneuver": {**_TABLE1["maneuver"], "duration_s": 4.0}},
    "axes": [{"param": "m2", "values": [0.35, 0.5, 0.65]}],
    "seeds_per_point": 2,
    "bisect": {"lo_nm": 0.2, "hi_nm": 3.0, "tol_nm": 0.05},
}


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


def server_study(server: ServerProc, request: dict[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    headers = {"Authorization": f"Bearer {server.token}"} if server.token else {}
    with httpx.Client(base_url=server.url, headers=headers, timeout=30) as http:
        r = http.post("/api/v1/studies", json=request)
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        deadline = time.monotonic() + 90
        while True:
            info = http.get(f"/api/v1/studies/{sid}").json()
            if info["progress"]["state"] in ("done", "failed", "cancelled"):
                break
            assert time.monotonic() < deadline, info["progress"]
            time.sleep(0.2)
        assert info["progress"]["state"] == "done", info
        results = http.get(f"/api/v1/studies/{sid}/results", params={"format": "json"}).json()
        return results, info["summary"]


def test_a_ray_study_equals_the_servers_bit_for_bit(server: ServerProc, local_ray: None) -> None:
    seen: list[tuple[int, int]] = []
    out = run_study(REQUEST, chunk=2, progress=lambda done, total: seen.append((done, total)))
    served, summary = server_study(server, REQUEST)
    assert out.total == 6 and not out.cancelled
    # JSON floats round-trip exactly on both sides (serde_json float_roundtrip, Python's
    # repr): equal dicts are equal bits.
    assert out.results == served
    assert out.summary == summary
    assert [r["index"] for r in out.results] == list(range(6))
    assert [d for d, _ in seen] == sorted(d for d, _ in seen) and seen[-1] == (6, 6)
    assert len(seen) == 3  # one report per chunk of 2


def test_cancel_stops_a_study_and_keeps_what_finished(local_ray: None) -> None:
    big = {**REQUEST, "seeds_per_point": 40}  # 120 points
    cancel = threading.Event()

    def progress(done: int, total: int) -> None:
        if done >= 4:
            cancel.set()

    t0 = time.monotonic()
    out = run_study(big, chunk=2, in_flight=2, progress=progress, cancel=cancel)
    assert out.cancelled and 4 <= len(out.results) < out.total == 120
    assert time.monotonic() - t0 < 60
    # What finished is exactly those points, and the summary summarizes only them.
    idx = [r["index"] for r in out.results]
    assert idx == sorted(idx)
    for r in out.results[:2]:
        assert core.study_points(big, r["index"], r["index"] + 1) == [r]
    assert out.summary["points"] == len(out.results)


def test_a_bad_request_is_refused_before_any_task(local_ray: None) -> None:
    with pytest.raises(core.ConfigError) as e:
        run_study({**REQUEST, "seeds_per_point": 0})
    assert "seeds_per_point" in [f for f, _ in e.value.errors]
