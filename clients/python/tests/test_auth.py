"""Tokens and roles against the real server (auth on, its admin token from
``<data dir>/admin.token``): each refusal is the exception of its status, with the
server's reason; the stream takes the token in its upgrade header."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest

import pendulab
from conftest import ServerProc

pytestmark = pytest.mark.timeout(30)


@pytest.fixture(scope="module")
def admin(server: ServerProc) -> Iterator[pendulab.Lab]:
    if server.token is None:
        pytest.skip("the server wrote no admin.token: it runs without auth")
    with server.lab() as lab:
        yield lab


def _name(role: str) -> str:
    return f"py-{role}-{uuid.uuid4().hex[:8]}"


def test_the_admin_token_is_found_and_named(admin: pendulab.Lab) -> None:
    who = admin.whoami()
    assert who["role"] == "admin" and who["auth"] is True
    assert admin.token is not None and admin.token.startswith("plb_")


def test_no_token_or_a_bad_one_is_unauthorized(server: ServerProc, admin: pendulab.Lab) -> None:
    with pendulab.Lab(server.url, token="plb_" + "0" * 64) as bad:
        with pytest.raises(pendulab.Unauthorized) as e:
            bad.sessions.list()
        assert e.value.status == 401 and e.value.detail
        with pytest.raises(pendulab.Unauthorized):
            bad.sessions.create()
    # No token at all: the server names the header it wants.
    with pendulab.Lab(server.url, token="") as anon:
        assert anon.token is None
        with pytest.raises(pendulab.Unauthorized) as e:
            anon.presets()
        assert e.value.status == 401
        # The public routes need none (a bad token is refused even there).
        assert anon.health()["status"] == "ok"
        assert anon.openapi()["openapi"].startswith("3.")


def test_roles_and_owners_are_forbidden_beyond_their_reach(server: ServerProc, admin: pendulab.Lab) -> None:
    op = admin.tokens.create(_name("op"), "operator", expires_in_s=600)
    ob = admin.tokens.create(_name("ob"), "observer")
    assert op["token"].startswith("plb_") and op["role"] == "operator"
    listed = {t["id"]: t for t in admin.tokens.list()}
    assert op["id"] in listed and "token" not in listed[op["id"]], "listed without secrets"
    with server.lab(token=op["token"]) as alice, server.lab(token=ob["token"]) as olly:
        assert alice.whoami()["name"] == op["name"]
        mine = alice.sessions.create(maneuver={"duration_s": 0.2})
        assert mine.owner == op["name"]
        theirs = admin.sessions.create()
        # An operator drives only their own sessions.
        with pytest.raises(pendulab.Forbidden) as e:
            alice.sessions.get(theirs.id).start()
        assert e.value.status == 403
        # An observer reads and streams, never acts.
        assert olly.sessions.get(mine.id).id == mine.id
        with pytest.raises(pendulab.Forbidden):
            olly.sessions.create()
        with olly.sessions.get(mine.id).stream(batch_hz=10, fields="k") as st:
            assert st.subscribed["session"] == mine.id
            mine.start()
            run = mine.wait(timeout=10)
        assert run.state == "finished"
        # Revoked: refused at the next request.
        admin.tokens.revoke(op["id"])
        with pytest.raises(pendulab.Unauthorized):
            alice.sessions.list()
        theirs.delete()
        admin.sessions.get(mine.id).delete()
    admin.tokens.revoke(ob["id"])


def test_a_stream_with_a_bad_token_is_unauthorized(server: ServerProc, admin: pendulab.Lab) -> None:
    s = admin.sessions.create()
    with pendulab.Lab(server.url, token="plb_" + "1" * 64) as bad:
        session = pendulab.Session(bad, s.info)
        with pytest.raises(pendulab.Unauthorized):
            session.stream()
    s.delete()


def test_zenoh_commands_are_the_owners_choice(admin: pendulab.Lab) -> None:
    s = admin.sessions.create()
    assert s.zenoh_commands is False, "off by default"
    s.patch(commands={"zenoh": True})
    assert s.zenoh_commands is True
    s.delete()
