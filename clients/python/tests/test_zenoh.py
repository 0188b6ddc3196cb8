"""Telemetry over zenoh: a client-mode subscriber of the server's endpoint receives every
sample of a run, in order, with no gap in ``seq`` or ``k``."""

from __future__ import annotations

import pytest

import pendulab
from conftest import ServerProc

pytestmark = pytest.mark.timeout(60)


def test_the_zenoh_subscriber_gets_every_frame_gap_free(server: ServerProc, lab: pendulab.Lab) -> None:
    s = lab.sessions.create(maneuver={"duration_s": 2.0})
    with s.zenoh_frames(server.zenoh) as feed:
        assert feed.node == server.node == lab.health()["node"]
        s.start()
        msgs = []
        while True:
            m = feed.recv(timeout=10)
            msgs.append(m)
            if m["type"] == "event" and m["event"] == "run_ended" and m.get("run") == s.run_id:
                break
        assert feed.local_drops == 0
    run = s.wait(timeout=10)
    assert run.state == "finished"
    assert not [m for m in msgs if m["type"] == "dropped"], "the server dropped zenoh messages"
    # seq counts …/telemetry and …/events together: consecutive across both keys.
    seqs = [m["seq"] for m in msgs]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "a gap or reorder in seq"
    frames = [m for m in msgs if m["type"] == "frames"]
    assert frames and all(f["run"] == run.id and f["session"] == s.id for f in frames)
    ks = [smp["k"] for f in frames for smp in f["samples"]]
    for f in frames:
        assert [smp["k"] for smp in f["samples"]] == list(range(f["k0"], f["k0"] + len(f["samples"])))
        assert all(len(smp["x"]) == 4 and isinstance(smp["u"], float) for smp in f["samples"])
    assert ks == list(range(run.info["samples"])), f"{len(ks)} of {run.info['samples']} samples"
    assert len(ks) == 2000
    s.delete()


def test_frames_of_a_run_end_with_it(server: ServerProc, lab: pendulab.Lab) -> None:
    s = lab.sessions.create(maneuver={"duration_s": 0.5})
    with s.zenoh_frames(server.zenoh, node=server.node) as feed:
        s.start()
        n = sum(len(f["samples"]) for f in feed.frames(run=s.run_id, idle_timeout=10))
        assert feed.dropped == 0 and feed.local_drops == 0
    assert n == 500
    s.delete()


def test_a_wrong_node_is_a_clear_timeout(server: ServerProc, lab: pendulab.Lab) -> None:
    s = lab.sessions.create()
    with pytest.raises(pendulab.Timeout, match="liveliness"):
        s.zenoh_frames(server.zenoh, node="no-such-node", ready_timeout=1.5)
    s.delete()
