"""Design studies on a Ray cluster: the document ``POST /api/v1/studies`` takes, its points
evaluated by Ray workers in chunks (needs the ``ray`` extra).

A point is computed from the request and its index alone (``core.study_points``: the
server's own ``Expansion::point`` and ``evaluate_point``), so the results are the server's
bit for bit, whichever worker or machine computes them, and the summary is the server's
``summarize_study`` of them::

    import ray
    from pendulab.ray_study import run_study

    ray.init()                       # local; ray.init(address="ray://HEAD:10001") for a cluster
    out = run_study(request, chunk=32, progress=lambda done, total: print(done, total))
    out.results                      # point-result dicts in index order (the server's JSON export)
    out.summary                      # the study's summary, trade-offs included

**Chunks.** Points go out ``chunk`` at a time, one Ray task per chunk (``num_cpus=1``,
one thread), at most ``in_flight`` tasks outstanding (default: twice the cluster's CPUs),
so a 100 000-point study never holds more than a few chunks in the object store.

**Progress and cancel.** ``progress(done, total)`` is called after every finished chunk.
``cancel`` (a :class:`threading.Event`, set from any thread) stops submitting, cancels the
outstanding tasks and returns what finished: ``cancelled=True``, the finished points, and
their summary (as a cancelled server study keeps and summarizes its finished points).

**A cluster.** Every worker needs ``pendulab`` installed (the same wheel: the native
module is the arithmetic); with Ray's runtime environments, ``ray.init(address=...,
runtime_env={"pip": ["/path/to/pendulab-0.1.0-cp311-...whl"]})`` ships it. Nothing else
is needed on the workers: no server, no store.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from . import core

try:
    import ray
except ImportError as e:  # pragma: no cover - exercised when the extra is absent
    raise ImportError("pendulab.ray_study needs Ray: pip install './clients/python[ray]'") from e


@dataclass
class StudyRun:
    """A study's outcome on Ray."""

    #: Point results in index order (the finished ones, when cancelled).
    results: list[dict[str, Any]]
    #: ``summarize_study`` of ``results``.
    summary: dict[str, Any]
    #: Points of the whole study.
    total: int
    #: Whether ``cancel`` stopped it.
    cancelled: bool


@ray.remote(num_cpus=1)
def _points(request: dict[str, Any], start: int, stop: int) -> tuple[int, list[dict[str, Any]]]:
    return start, core.study_points(request, start, stop, threads=1)


def run_study(
    request: Mapping[str, Any],
    *,
    chunk: int = 32,
    in_flight: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    cancel: threading.Event | None = None,
) -> StudyRun:
    """Runs ``request`` on the connected Ray cluster (``ray.init`` first; a local one is
    started when none is). A request that breaks a rule raises ``core.ConfigError``
    before any task is submitted."""
    req = dict(request)
    total = core.study_len(req)  # validates, as the server's 422 would
    if chunk < 1:
        raise core.InputError("chunk: must be >= 1")
    if not ray.is_initialized():
        ray.init()
    limit = in_flight or max(2 * int(ray.cluster_resources().get("CPU", 1)), 1)
    req_ref = ray.put(req)
    starts = iter(range(0, total, chunk))
    pending: list[Any] = []
    chunks: dict[int, list[dict[str, Any]]] = {}
    done = 0
    cancelled = False

    def submit() -> None:
        while len(pending) < limit:
            s = next(starts, None)
            if s is None:
                return
            pending.append(_points.remote(req_ref, s, min(s + chunk, total)))

    submit()
    while pending:
        if cancel is not None and cancel.is_set():
            cancelled = True
            for ref in pending:
                ray.cancel(ref, force=True)
            break
        ready, pending[:] = ray.wait(pending, num_returns=1, timeout=0.2)
        for ref in ready:
            start, rows = ray.get(ref)
            chunks[start] = rows
            done += len(rows)
            if progress is not None:
                progress(done, total)
        submit()
    results = [row for s in sorted(chunks) for row in chunks[s]]
    if cancel is not None and cancel.is_set() and done < total:
        cancelled = True
    return StudyRun(results, core.study_summary(req, results), total, cancelled)
