"""The one exception tree of the drivers package.

::

    DriverError
    ├── ProtocolError            bytes that violate a device protocol (bad checksum, bad field)
    │   ├── FrameTooLong         a line or frame exceeded the parser's configured limit
    │   ├── DeviceStatusError    the device answered with an error status (code + meaning)
    │   ├── laser.scip_encoding.BlockError   a SCIP data block that does not decode
    │   └── plc.link.ModbusExceptionError    a PLC answered with a Modbus exception
    ├── plc.link.LinkError       a PLC did not answer, or its port failed
    ├── DeviceDisconnected       the port went away (OSError from the transport), with a cause
    ├── DeviceTimeout            no answer within the configured time
    └── DeviceMismatch           something answered, but it is not the expected device

    plc.registers.RegisterMapError   an invalid register map (a ``ValueError`` naming the key;
                                     kept beside the register-map settings it validates)

This ``ProtocolError`` is the devices' wire protocol only; a bad websocket client message
is ``server.errors.ClientMessageError``.

Parsers raise ``ProtocolError``/``FrameTooLong`` only for conditions a caller must see;
routine garbage in a stream is skipped, counted and reported through the driver state.
Transports turn ``OSError`` into ``DeviceDisconnected`` (``raise ... from exc``).
"""

from __future__ import annotations


class DriverError(Exception):
    """Base class of every error raised by the drivers package."""


class ProtocolError(DriverError):
    """Bytes that violate the device protocol."""


class FrameTooLong(ProtocolError):
    """A line or frame exceeded the parser's maximum size."""


class DeviceStatusError(ProtocolError):
    """The device answered a command with an error status.

    Attributes:
        command: the command that failed (e.g. ``"GD"``).
        status: the raw status code (e.g. ``"10"``).
        meaning: a human-readable meaning of the status for that command.
    """

    def __init__(self, command: str, status: str, meaning: str) -> None:
        super().__init__(f"{command} failed with status {status!r}: {meaning}")
        self.command = command
        self.status = status
        self.meaning = meaning


class DeviceDisconnected(DriverError):
    """The transport lost the device (unplugged, powered off, port closed)."""


class DeviceTimeout(DriverError):
    """The device did not answer in time."""


class DeviceMismatch(DriverError):
    """A device answered but speaks another protocol or is another model."""


#: Longest user value quoted in an error message (a huge value is never echoed back).
QUOTE_MAX = 40


def quote(value: object) -> str:
    """A short printable form of a user value for an error message (``repr`` for strings)."""
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= QUOTE_MAX else text[: QUOTE_MAX - 3] + "..."
