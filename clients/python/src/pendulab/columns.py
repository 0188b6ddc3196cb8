"""The one table of a sample's columns, in the server's CSV order, and the numpy array
made from it.

The names are the server's CSV header (``protocol/src/columns.rs``); each column says
where in a JSON sample (``…/samples?format=json``) its value lives. ``tests/test_e2e.py``
checks the header and every value against the server's own CSV export.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .types import Sample


@dataclass(frozen=True)
class Column:
    """One column: its name, unit, and where it is in a JSON sample."""

    name: str
    unit: str
    description: str
    #: The JSON sample's member holding the value.
    member: str
    #: The index into that member when it is an array (``None`` for a scalar).
    index: int | None = None


def _vec(prefix: str, member: str, names: Sequence[str], units: Sequence[str], what: str) -> list[Column]:
    return [
        Column(f"{n}{prefix}", u, f"{what} {n}", member, i)
        for i, (n, u) in enumerate(zip(names, units, strict=True))
    ]


_STATE = ("theta1", "omega1", "theta2", "omega2")
_STATE_UNITS = ("rad", "rad/s", "rad", "rad/s")

#: Every column, in CSV order: step, time, true state, estimate, measured angles,
#: reference, torque. Angles are absolute from the horizontal.
COLUMNS: tuple[Column, ...] = (
    Column("k", "", "step index", "k"),
    Column("t", "s", "simulated time k·Ts", "t"),
    *_vec("", "x", _STATE, _STATE_UNITS, "true"),
    *_vec("_hat", "x_hat", _STATE, _STATE_UNITS, "estimate of"),
    Column("y1", "rad", "measured θ1", "y", 0),
    Column("y2", "rad", "measured θ2", "y", 1),
    *[
        Column(f"r_{n}", u, f"reference {n}", "r", i)
        for i, (n, u) in enumerate(zip(_STATE, _STATE_UNITS, strict=True))
    ],
    Column("u", "N·m", "torque u after saturation", "u"),
)

#: The structured dtype of :func:`samples_array`: ``k`` is an int64, the rest float64.
DTYPE = np.dtype([(c.name, np.int64 if c.name == "k" else np.float64) for c in COLUMNS])


def _value(sample: Sample | dict[str, Any], c: Column) -> float:
    v = sample[c.member]  # type: ignore[literal-required]
    if c.index is not None:
        v = v[c.index]
    # The server writes non-finite numbers as JSON null.
    return float("nan") if v is None else v


def samples_array(samples: Iterable[Sample | dict[str, Any]]) -> npt.NDArray[np.void]:
    """JSON samples as a numpy structured array with one field per column."""
    rows = [tuple(_value(s, c) for c in COLUMNS) for s in samples]
    return np.array(rows, dtype=DTYPE)


def csv_header() -> str:
    """The CSV header line the server writes (no newline)."""
    return ",".join(c.name for c in COLUMNS)
