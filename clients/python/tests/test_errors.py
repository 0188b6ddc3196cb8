"""Errors carry the server's problem document, as the exception of their status; the
token comes from the argument, the environment or the data directory's file."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest

import pendulab

pytestmark = pytest.mark.timeout(30)


def test_an_unknown_id_is_not_found(lab: pendulab.Lab) -> None:
    with pytest.raises(pendulab.NotFound) as e:
        lab.sessions.get("no-such-session")
    assert e.value.status == 404 and e.value.title == "Not found"
    assert "no-such-session" in e.value.detail and e.value.problem["status"] == 404
    with pytest.raises(pendulab.NotFound):
        lab.runs.get("no-such-run")
    with pytest.raises(pendulab.NotFound):
        lab.preset("table9")
    with pytest.raises(pendulab.NotFound):
        pendulab.Session(lab, {"id": "gone"}).stream()  # type: ignore[typeddict-item]


def test_an_invalid_value_is_invalid_and_names_the_field(lab: pendulab.Lab) -> None:
    before = len(lab.sessions.list())
    with pytest.raises(pendulab.Invalid) as e:
        lab.sessions.create(params={"m1": -1.0, "l2": 0.3})
    assert e.value.status == 422
    assert e.value.fields == {"params.m1": "must satisfy 0 < value <= 1000"}
    assert e.value.errors[0] == pendulab.FieldError("params.m1", "must satisfy 0 < value <= 1000")
    assert "params.m1" in str(e.value)
    assert len(lab.sessions.list()) == before, "nothing was created"
    with pytest.raises(pendulab.Invalid) as e:
        lab.sessions.create(params={"mass": 1.0})
    assert e.value.fields["params.mass"].startswith("unknown field `mass`"), e.value.problem
    s = lab.sessions.create()
    with pytest.raises(pendulab.Invalid) as e:
        s.patch(loop={"ts": 0.0})
    assert "loop.ts" in e.value.fields
    assert s.refresh().config["loop"]["ts"] == 0.001, "a refused patch changes nothing"
    with pytest.raises(pendulab.Invalid) as e:
        lab.simulate(controller={"kind": "external", "deadline_us": 5000}, maneuver={"duration_s": 0.1})
    assert "config.controller.deadline_us" in e.value.fields, e.value.fields
    s.delete()


def test_a_wrong_transition_is_a_conflict_with_the_state(lab: pendulab.Lab) -> None:
    s = lab.sessions.create(maneuver={"duration_s": 0.2})
    with pytest.raises(pendulab.Conflict) as e:
        s.pause()
    assert e.value.status == 409 and e.value.state == "idle"
    with pytest.raises(pendulab.Conflict):
        s.wait(timeout=1)  # nothing to wait for
    s.start().wait(timeout=10)
    with pytest.raises(pendulab.Conflict) as e:
        s.start()
    assert e.value.state == "finished"
    s.delete()


def test_an_unreachable_lab_is_a_connection_error() -> None:
    with (
        pendulab.Lab("http://127.0.0.1:9", token="plb_x", timeout=2) as lab,
        pytest.raises(pendulab.ConnectionFailed),
    ):
        lab.presets()
    with pytest.raises(ValueError):
        pendulab.Lab("ftp://example")


def _mock(status: int, body: dict | str, seen: list[httpx.Request]) -> pendulab.Lab:
    def handler(req: httpx.Request) -> httpx.Response:
        seen.append(req)
        if isinstance(body, dict):
            return httpx.Response(status, json=body, headers={"content-type": "application/problem+json"})
        return httpx.Response(status, text=body)

    return pendulab.Lab("http://lab.test", token="plb_secret", transport=httpx.MockTransport(handler))


@pytest.mark.parametrize(
    ("status", "cls"),
    [
        (401, pendulab.Unauthorized),
        (403, pendulab.Forbidden),
        (404, pendulab.NotFound),
        (409, pendulab.Conflict),
        (400, pendulab.Invalid),
        (422, pendulab.Invalid),
        (503, pendulab.PendulabError),
    ],
)
def test_each_status_maps_to_its_exception(status: int, cls: type[pendulab.PendulabError]) -> None:
    seen: list[httpx.Request] = []
    problem = {"type": "about:blank", "title": "T", "status": status, "detail": "why"}
    lab = _mock(status, problem, seen)
    with pytest.raises(cls) as e:
        lab.sessions.create(preset="table1")
    assert type(e.value) is cls and e.value.status == status and e.value.detail == "why"
    req = seen[0]
    assert req.headers["authorization"] == "Bearer plb_secret"
    assert req.headers["content-type"] == "application/json"
    assert json.loads(req.content) == {"preset": "table1"}


def test_a_patch_is_a_merge_patch_and_a_body_without_problem_still_raises() -> None:
    seen: list[httpx.Request] = []
    lab = _mock(500, "boom", seen)
    s = pendulab.Session(lab, {"id": "a/b"})  # type: ignore[typeddict-item]
    with pytest.raises(pendulab.PendulabError) as e:
        s.patch(params={"m2": 0.1}, loop={"u_max": None})
    assert e.value.status == 500 and e.value.detail == "boom"
    assert seen[0].method == "PATCH" and seen[0].url.raw_path == b"/api/v1/sessions/a%2Fb"
    assert seen[0].headers["content-type"] == "application/merge-patch+json"
    assert json.loads(seen[0].content) == {"params": {"m2": 0.1}, "loop": {"u_max": None}}


def test_the_token_comes_from_the_argument_the_environment_or_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("PENDULAB_TOKEN", raising=False)
    monkeypatch.delenv("PENDULAB_DATA_DIR", raising=False)
    assert pendulab.resolve_token() is None
    (tmp_path / "pendulab-data").mkdir()
    (tmp_path / "pendulab-data" / "admin.token").write_text("plb_fromfile\n")
    assert pendulab.resolve_token() == "plb_fromfile"
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "admin.token").write_text("plb_datadir\n")
    monkeypatch.setenv("PENDULAB_DATA_DIR", str(other))
    assert pendulab.resolve_token() == "plb_datadir"
    monkeypatch.setenv("PENDULAB_TOKEN", "plb_env")
    assert pendulab.resolve_token() == "plb_env"
    assert pendulab.resolve_token("plb_arg") == "plb_arg"
    assert pendulab.resolve_token("") is None, "an empty token means none, not the environment's"
    assert pendulab.Lab("http://127.0.0.1:1").token == "plb_env"
