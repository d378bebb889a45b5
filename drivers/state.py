"""Driver health reporting: the state record and the listener Protocol every driver uses."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol


class LinkState(enum.StrEnum):
    """Connection state of one device link."""

    CONNECTING = "connecting"
    CONNECTED = "connected"
    FAULTED = "faulted"
    STOPPED = "stopped"


@dataclass(frozen=True, slots=True)
class DeviceState:
    """A snapshot of one driver's health.

    Attributes:
        name: the device name used in the UI and API (``laser``, ``compass``, ``plc``).
        link: connection state.
        last_error: the last error message, or None.
        message_rate_hz: decoded messages per second over the last few seconds.
        checksum_errors: bad-checksum lines/frames counted since start.
        resyncs: garbage bytes/frames skipped since start.
        reconnects: how many times the link was re-established.
        stamp_ns: when this snapshot was taken (the driver's injected clock).
    """

    name: str
    link: LinkState
    last_error: str | None
    message_rate_hz: float
    checksum_errors: int
    resyncs: int
    reconnects: int
    stamp_ns: int


class StateListener(Protocol):
    """Receives driver state changes. Implementations override what they need."""

    def on_state(self, state: DeviceState) -> None:
        """Called on every state change and about once per second while running."""
