"""The control lease: one operator drives, everyone else views.

Take-over is explicit (an operator asks for it) and every change is reported as a
:class:`~server.control.safety.SafetyEvent` (kind ``lease``), so it is logged and streamed.
Viewers can never hold the lease. Client ids are opaque strings chosen by the hub (one per
websocket connection); ``user`` is the login name shown to others.
"""

from __future__ import annotations

from collections.abc import Callable

from server.control.safety import SafetyEvent, SafetyListener


class ControlLease:
    """Who may drive. Sans-I/O; the hub calls it on take-over requests and disconnects."""

    def __init__(self, clock: Callable[[], int], listener: SafetyListener | None = None) -> None:
        self._clock = clock
        self._listener = listener
        self._holder: str | None = None
        self._holder_user: str | None = None

    @property
    def holder(self) -> str | None:
        """The client id holding the lease, or None."""
        return self._holder

    @property
    def holder_user(self) -> str | None:
        """The user name of the holder, or None."""
        return self._holder_user

    def holds(self, client_id: str) -> bool:
        """True if ``client_id`` holds the lease."""
        return self._holder is not None and self._holder == client_id

    def take(self, client_id: str, user: str, role: str) -> str | None:
        """Take the lease (explicit take-over when someone else holds it).

        Returns None on success, else the refusal reason. The previous holder, if any, is
        named in the logged event; the caller must stop the tracks on a take-over (the
        supervisor's ``on_operator_lost``) so motion never carries over between operators.
        """
        if role != "operator":
            return "viewers cannot take control"
        if self._holder == client_id:
            return None
        previous = self._holder_user
        self._holder = client_id
        self._holder_user = user
        if previous is None:
            self._emit(f"{user} took control", user)
        else:
            self._emit(f"{user} took over control from {previous}", user)
        return None

    def release(self, client_id: str) -> None:
        """Give the lease up (no-op if ``client_id`` does not hold it)."""
        if self.holds(client_id):
            user = self._holder_user
            self._holder = None
            self._holder_user = None
            self._emit(f"{user} released control", user)

    def hand_over(self, client_id: str, to_id: str, to_user: str, message: str) -> bool:
        """The holder ``client_id`` is gone and the server keeps the lease for ``to_id``
        (the autonomy's retreat: ``server.control.autonomy_link_loss``). Returns False (and
        changes nothing) if ``client_id`` does not hold it. The caller restarts the drive
        sequence, as on any change of holder."""
        if not self.holds(client_id):
            return False
        self._holder = to_id
        self._holder_user = to_user
        self._emit(message, to_user)
        return True

    def drop_client(self, client_id: str) -> bool:
        """A client disconnected. Returns True if it held the lease (now free)."""
        if not self.holds(client_id):
            return False
        user = self._holder_user
        self._holder = None
        self._holder_user = None
        self._emit(f"{user} disconnected: control released", user)
        return True

    def _emit(self, message: str, user: str | None) -> None:
        if self._listener is not None:
            self._listener.on_safety_event(SafetyEvent(self._clock(), "lease", message, user))
