"""The PLC link's small pieces: URL parsing, Modbus exception meanings, link errors,
and grouping registers into contiguous writes."""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit

from drivers.errors import DriverError, ProtocolError

DEFAULT_BAUD = 19200

#: Modbus exception codes and their meanings.
MODBUS_EXCEPTIONS = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "server device failure",
    5: "acknowledge",
    6: "server device busy",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}


class ModbusExceptionError(ProtocolError):
    """A PLC answered with a Modbus exception response."""


class LinkError(DriverError):
    """No answer (``port_failed`` False) or a failed port (True: reconnect at once)."""

    def __init__(self, message: str, port_failed: bool = False) -> None:
        super().__init__(message)
        self.port_failed = port_failed


def split_url(url: str) -> tuple[str, int]:
    """``/dev/ttyUSB0?baud=19200`` -> (port for pymodbus, baud); sockets pass through."""
    if url.startswith("socket://"):
        return url, DEFAULT_BAUD
    if url.startswith("serial://"):
        url = url[len("serial://") :]
    parts = urlsplit(url)
    query = parse_qs(parts.query)
    baud_text = query.get("baud", [str(DEFAULT_BAUD)])[0]
    if not baud_text.isdigit():
        raise ValueError(f"baud must be an integer in {url!r}")
    return parts.path, int(baud_text)


def register_runs(regs: dict[int, int]) -> list[tuple[int, list[int]]]:
    """Contiguous ``(start, values)`` runs of an address -> value dict."""
    runs: list[tuple[int, list[int]]] = []
    for address in sorted(regs):
        if runs and runs[-1][0] + len(runs[-1][1]) == address:
            runs[-1][1].append(regs[address])
        else:
            runs.append((address, [regs[address]]))
    return runs
