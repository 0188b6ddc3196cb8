"""pendulab: a small typed client for a pendulab lab server.

::

    import pendulab
    lab = pendulab.Lab("http://127.0.0.1:8080")        # token: PENDULAB_TOKEN or ./pendulab-data/admin.token
    s = lab.sessions.create(preset="table1", params={"m2": 0.4}, maneuver={"duration_s": 5})
    run = s.start().wait(timeout=30)
    print(run.summary["max_abs_u"])
    x = run.samples()                                   # numpy structured array: k, t, theta1, …, u

Layout: :mod:`pendulab.client` (Lab, sessions, runs), :mod:`pendulab.errors` (the
problem+json exceptions), :mod:`pendulab.types` (the documents), :mod:`pendulab.api`
(the operation table checked against the served OpenAPI document),
:mod:`pendulab.columns` (the sample columns), :mod:`pendulab.stream` (WebSocket
telemetry), :mod:`pendulab.zenoh_link` (zenoh telemetry and external control; needs the
``zenoh`` extra), :mod:`pendulab.core` (the Rust core in this process: model, LQR, EKF,
runs, studies, the scorer), :mod:`pendulab.gym` (the Gymnasium environments,
``pendulab/Pendubot-v0``; the ``gym`` extra), :mod:`pendulab.policy` (one policy in the
environment, offline and on a server session), :mod:`pendulab.ray_study` (studies on
Ray; the ``ray`` extra).
"""

from .client import Analysis, Lab, Run, Runs, Session, Sessions, Tokens, resolve_token
from .columns import COLUMNS, Column
from .errors import (
    Conflict,
    ConnectionFailed,
    FieldError,
    Forbidden,
    Invalid,
    NotFound,
    PendulabError,
    StreamError,
    Timeout,
    Unauthorized,
)
from .stream import Stream

try:  # The Gymnasium environments, when the ``gym`` extra is installed.
    import gymnasium as _gymnasium  # noqa: F401
except ImportError:
    pass
else:
    from .gym import register as _register_gym

    _register_gym()

__version__ = "0.1.0"

__all__ = [
    "Analysis",
    "COLUMNS",
    "Column",
    "Conflict",
    "ConnectionFailed",
    "FieldError",
    "Forbidden",
    "Invalid",
    "Lab",
    "NotFound",
    "PendulabError",
    "Run",
    "Runs",
    "Session",
    "Sessions",
    "Stream",
    "StreamError",
    "Timeout",
    "Tokens",
    "Unauthorized",
    "resolve_token",
]
