"""Fan-out to websocket clients: one latest-value buffer per client and topic.

Each connected client gets a :class:`ClientChannel`. Publishing never waits for a client:

* state topics (``Pose``, ``Telemetry``, ``Scan``, ...) keep only the newest unsent payload
  per topic, so a slow client skips values instead of queueing them;
* event topics (``SafetyEvent``, ``Error``) queue in full up to ``max_events``; beyond that
  the oldest are dropped and counted, and the client is told how many it missed;
* the map is a set of dirty tiles (or "needs a snapshot") per client; the frame is built
  from the map stream's cached tiles when the client's sender is ready, so it always
  carries the newest content (a large delta, such as a re-composition's, is compressed
  off the loop first, and viewers that are equally up to date share one frame).

Each client's sender task (``server.stream.ws``) awaits :meth:`ClientChannel.next_batch` and writes
the frames; a slow socket only delays its own task. Everything runs on the event loop thread.
"""

from __future__ import annotations

import asyncio
import secrets
from collections import deque
from collections.abc import Callable, Iterable

from server.stream.mapstream import MapStream, TileKey
from server.stream.protocol import SafetyEvent, encode_json

Frame = str | bytes


class ClientChannel:
    """The outgoing buffer of one websocket client."""

    def __init__(
        self,
        client_id: str,
        user: str,
        role: str,
        stream: MapStream,
        max_events: int,
        session_id: str = "",
        address: str = "",
    ) -> None:
        self.id = client_id
        self.user = user
        self.role = role
        self.session_id = session_id
        self.address = address
        #: Set by ``close(code, reason)``: the sender closes the socket with it (1008 on revocation).
        self.close_code: int | None = None
        self.close_reason = ""
        self._stream = stream
        self._state: dict[str, Frame] = {}
        self._events: deque[Frame] = deque()
        self._max_events = max_events
        self._dropped = 0
        self._dirty: set[TileKey] = set()
        self._needs_snapshot = False
        self._map_held = True  # until Resume arrives or the resume window ends
        self._force_tiles = False
        self._wake = asyncio.Event()
        self.closed = False
        self.frames_sent = 0
        self.bytes_sent = 0
        # id(frame) -> (frame, callback) for frames whose writer wants to know where in the
        # socket's byte stream they ended (the JPEG lane's goodput measurement).
        self._on_written: dict[int, tuple[Frame, Callable[[int], None]]] = {}

    # -- producers
    def put(self, topic: str, frame: Frame, on_written: Callable[[int], None] | None = None) -> None:
        """Replace the unsent value of a state topic. ``on_written(bytes_sent)`` is called
        once the frame has been written to the socket, with the socket's byte count after it."""
        old = self._state.get(topic)
        if old is not None:
            self._on_written.pop(id(old), None)
        self._state[topic] = frame
        if on_written is not None:
            self._on_written[id(frame)] = (frame, on_written)
        self._wake.set()

    def has_unsent(self, topic: str) -> bool:
        """Does a value of the state topic still wait to be sent?"""
        return topic in self._state

    def push_event(self, frame: Frame) -> None:
        """Queue an event (bounded; the oldest are dropped and counted)."""
        if len(self._events) >= self._max_events:
            self._events.popleft()
            self._dropped += 1
        self._events.append(frame)
        self._wake.set()

    def mark_tiles(self, tiles: Iterable[TileKey]) -> None:
        if not self._needs_snapshot:
            self._dirty.update(tiles)
            if self._dirty and not self._map_held:
                self._wake.set()

    def mark_snapshot(self) -> None:
        self._needs_snapshot = True
        self._dirty.clear()
        if not self._map_held:
            self._wake.set()

    def resume(self, tiles: set[TileKey] | None) -> None:
        """The client holds an older map: send ``tiles`` only, or a snapshot when None."""
        if tiles is None:
            self._needs_snapshot = True
            self._dirty.clear()
        else:
            self._needs_snapshot = False
            self._dirty = set(tiles)
            self._force_tiles = True  # even an empty frame tells the client its version is current
        self.release_map()

    def release_map(self) -> None:
        """Start streaming the map (called after the resume window)."""
        if self._map_held:
            self._map_held = False
        self._wake.set()

    def close(self, code: int | None = None, reason: str = "") -> None:
        """Stop the channel; with ``code`` its socket is closed with that code and reason."""
        if code is not None and self.close_code is None:
            self.close_code, self.close_reason = code, reason
        self.closed = True
        self._wake.set()

    # -- consumer
    def note_sent(self, frame: Frame) -> None:
        """The sender wrote ``frame`` to the socket (counts it; runs its ``on_written``)."""
        self.frames_sent += 1
        self.bytes_sent += len(frame)
        hook = self._on_written.pop(id(frame), None)
        if hook is not None and hook[0] is frame:
            hook[1](self.bytes_sent)

    def pending(self) -> bool:
        return bool(
            self._events or self._state or (not self._map_held and (self._needs_snapshot or self._dirty))
        )

    def take_batch(self) -> list[Frame]:
        """Everything due now, events first, then the map, then state topics."""
        out: list[Frame] = []
        if self._dropped:
            note = SafetyEvent(0, "dropped", f"{self._dropped} events dropped for a slow client", None)
            out.append(encode_json(note))
            self._dropped = 0
        out.extend(self._events)
        self._events.clear()
        if not self._map_held:
            if self._needs_snapshot:
                snap = self._stream.ready_snapshot()
                since = None if snap is None else self._stream.tiles_since(snap[0])
                if snap is None or since is None:  # nothing encoded for this geometry yet
                    out.append(encode_json(self._stream.info()))
                    out.append(self._stream.snapshot_frame())
                    self._dirty.clear()
                else:  # a snapshot encoded off the loop, then what changed after it
                    out.append(encode_json(snap[1]))
                    out.append(snap[2])
                    self._dirty = since
                self._needs_snapshot = False
                if self._dirty:
                    out.append(self._stream.tiles_frame(self._dirty))
                    self._dirty.clear()
            elif self._dirty or self._force_tiles:
                out.append(self._stream.tiles_frame(self._dirty))
                self._dirty.clear()
            self._force_tiles = False
        out.extend(self._state.values())
        self._state.clear()
        self._wake.clear()
        return out

    async def next_batch(self) -> list[Frame]:
        """Wait until something is due (or the channel closes) and take it."""
        while not self.pending():
            if self.closed:
                return []
            self._wake.clear()
            await self._wake.wait()
        if self._needs_snapshot and not self._map_held:
            await self._stream.prepare_snapshot()  # encoded off the loop, shared by all clients
        elif self._dirty and not self._map_held:
            await self._stream.prepare_tiles(self._dirty)  # a large delta: likewise
        return self.take_batch()


class Hub:
    """All connected clients. Owned by the app's lifespan (``AppState.hub``).

    Connection caps: ``max_clients`` in all, ``max_per_user`` per user name and
    ``max_per_address`` per client address; the last ``operator_slots`` of ``max_clients``
    are kept for operators, so viewers cannot lock an operator out.
    """

    def __init__(
        self,
        stream: MapStream,
        max_events: int = 256,
        max_clients: int = 64,
        *,
        max_per_user: int = 24,
        max_per_address: int = 32,
        operator_slots: int = 4,
    ) -> None:
        self.stream = stream
        self.max_events = max_events
        self.max_clients = max_clients
        self.max_per_user = max_per_user
        self.max_per_address = max_per_address
        self.operator_slots = operator_slots
        self.clients: dict[str, ClientChannel] = {}
        self._last: dict[str, Frame] = {}  # latest value per state topic, for new clients

    def connect(self, user: str, role: str, session_id: str = "", address: str = "") -> ClientChannel:
        """Register a client; it starts with the latest value of every state topic and a
        pending snapshot (held until :meth:`ClientChannel.resume` or ``release_map``).

        Raises:
            OverflowError: a connection cap is reached (the message says which).
        """
        limit = self.max_clients if role == "operator" else self.max_clients - self.operator_slots
        if len(self.clients) >= limit:
            raise OverflowError(f"too many clients (limit {limit} for {role}s)")
        if sum(1 for c in self.clients.values() if c.user == user) >= self.max_per_user:
            raise OverflowError(f"too many connections for {user} (limit {self.max_per_user})")
        if address and sum(1 for c in self.clients.values() if c.address == address) >= self.max_per_address:
            raise OverflowError(f"too many connections from {address} (limit {self.max_per_address})")
        cid = secrets.token_urlsafe(9)
        ch = ClientChannel(cid, user, role, self.stream, self.max_events, session_id, address)
        ch.mark_snapshot()
        for topic, frame in self._last.items():
            ch.put(topic, frame)
        self.clients[cid] = ch
        return ch

    def close_session(self, session_id: str, reason: str) -> int:
        """Close every socket of a revoked session with 1008; returns how many."""
        chans = [c for c in self.clients.values() if c.session_id == session_id]
        for ch in chans:
            ch.close(1008, reason)
        return len(chans)

    def disconnect(self, client_id: str) -> None:
        ch = self.clients.pop(client_id, None)
        if ch is not None:
            ch.close()

    def publish(self, topic: str, frame: Frame) -> None:
        """Publish the latest value of a state topic to every client."""
        self._last[topic] = frame
        for ch in self.clients.values():
            ch.put(topic, frame)

    def publish_event(self, frame: Frame) -> None:
        """Queue an event for every client."""
        for ch in self.clients.values():
            ch.push_event(frame)

    def map_changed(self, tiles: Iterable[TileKey], grew: bool = False) -> None:
        """Tell every client about changed tiles (or a snapshot when the geometry changed)."""
        tiles = list(tiles)
        if self.stream.changed(tiles, grew):
            for ch in self.clients.values():
                ch.mark_snapshot()  # the snapshot is preceded by a MapInfo
        elif tiles:
            for ch in self.clients.values():
                ch.mark_tiles(tiles)
