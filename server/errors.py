"""The one exception tree of the server package.

::

    ServerError
    ├── AuthError              a bad user name, role or password given to the user store
    ├── ClientMessageError     a websocket client message that cannot be accepted
    │                          (sent back as an ``Error`` message with its reason)
    ├── BinaryFrameError       a binary map frame that is truncated, oversized or inconsistent
    ├── RevisionError          a map-revision request that breaks a rule
    │   ├── RevisionNotFound   no revision with that id              (HTTP 404)
    │   └── RevisionConflict   does not fit the current history      (HTTP 409)
    ├── RecorderError          a recording could not start (file exists, folder missing)
    ├── PoolBusyError          a bounded worker pool is full (HTTP 503 with Retry-After)
    ├── ViserGateError         the 3D view's Host/secret gate cannot be installed (view off)
    ├── TileSourceError        the configured offline GPS tile file cannot be served
    └── BenchError             a benchmark section cannot run (its input is missing, ...)

    SettingsError              (``server/settings.py``) a settings file that cannot be used;
                               a ``ValueError`` naming the dotted key, kept in the settings
                               module with the settings mechanism

Every class here also derives from the built-in its callers caught before the tree existed
(``ValueError`` for the request/value errors, ``RuntimeError`` for the others), so
``except ValueError`` keeps working. Errors of the packages the server drives stay theirs:
``drivers.errors.DriverError``, ``mapping.errors.MappingError`` and ``sim.errors.SimError``.
The HTTP and websocket layers turn these into 4xx answers and ``Error`` messages; none of
them may reach the event loop uncaught.
"""

from __future__ import annotations


class ServerError(Exception):
    """Base class of every error raised by the server package."""


class AuthError(ServerError, ValueError):
    """A bad user name, role or password given to the user store."""


class ClientMessageError(ServerError, ValueError):
    """A client message that cannot be accepted.

    Attributes:
        reason: human-readable reason, sent back in an ``Error`` message.
        msg_type: the offending message's ``type`` if it could be read, else None.
        seq: the offending message's ``seq`` if it had a valid one, else None.
    """

    def __init__(self, reason: str, msg_type: str | None = None, seq: int | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.msg_type = msg_type
        self.seq = seq


class BinaryFrameError(ServerError, ValueError):
    """A binary frame that is truncated, oversized or inconsistent."""


class RevisionError(ServerError, ValueError):
    """A revision request that breaks a rule; the message says which one."""


class RevisionNotFound(RevisionError):
    """No revision with that id."""


class RevisionConflict(RevisionError):
    """The request does not fit the current history (nothing to undo, already reverted, ...)."""


class RecorderError(ServerError, RuntimeError):
    """Recording could not start (the file exists, the folder is missing, ...)."""


class PoolBusyError(ServerError, RuntimeError):
    """Too many jobs are waiting in a bounded worker pool already; retry later."""


class ViserGateError(ServerError, RuntimeError):
    """The gate in front of viser's own port could not be installed in this viser version."""


class BenchError(ServerError, RuntimeError):
    """A benchmark section cannot run (a real log it measures on is missing, ...)."""


class TileSourceError(ServerError, ValueError):
    """The configured offline tile file (MBTiles/PMTiles) cannot be served (the message says why)."""
