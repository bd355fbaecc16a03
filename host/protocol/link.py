"""A serial link to the firmware (a board, SITL on a pty, or QEMU on a socket): handshake, reliable commands, telemetry.

The port is anything pyserial opens: a device path, a pty (/dev/pts/N) or a URL (socket://host:port).
A reader thread decodes frames as they arrive; reliable messages are retried until acknowledged.
"""

from __future__ import annotations

import collections
import queue
import threading
import struct
import time
from dataclasses import dataclass

import serial

from host.protocol import framing
from host.protocol import messages as pm

FIRMWARE_VERSION_TEXT = "{}.{}.{}"


class LinkError(RuntimeError):
    """The firmware did not answer, answered with an error, or speaks another protocol."""


def version_text(v: int) -> str:
    return FIRMWARE_VERSION_TEXT.format(v >> 16, (v >> 8) & 0xFF, v & 0xFF)


SLOT_TEXT = {pm.Slot.UNACTIVATED: "written but never activated (the power failed first)",
             pm.Slot.INTERRUPTED: "an upload cut short", pm.Slot.DAMAGED: "damaged (its data fail their CRC)",
             pm.Slot.REJECTED: "refused by the model check (another format or shape)"}


def slot_states(hello: pm.HelloReply) -> list:
    """Each weight slot's state as the firmware reports it: a pm.Slot (an int from a newer firmware)."""
    return [pm.Slot(v) if v in pm.Slot._value2member_map_ else int(v) for v in hello.weight_slots]


def slot_report(hello: pm.HelloReply) -> str | None:
    """One line naming the weight slots the firmware found unusable at boot, and what it runs; None when clean."""
    states = slot_states(hello)
    bad = [f"weight slot {k}: {SLOT_TEXT[s]}" for k, s in enumerate(states) if s in SLOT_TEXT]
    if not bad:
        return None
    running = [k for k, s in enumerate(states) if s == pm.Slot.RUNNING]
    source = f"slot {running[0]}'s model" if running else "the compiled-in model"
    return "; ".join(bad) + f"; running {source}"


@dataclass
class Ack:
    type: int
    seq: int
    status: pm.Status


class Link:
    def __init__(self, port: str, baudrate: int = pm.LINK_BAUD, timeout: float = 0.5, retries: int = 5,
                 telemetry_buffer: int = 1_000_000):
        """baudrate: the line rate the host sets on a serial device (the board's, from the protocol schema);
        a pty or a socket:// URL ignores it."""
        try:
            self.port = serial.serial_for_url(port, baudrate=baudrate, timeout=0.05)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise LinkError(f"cannot open port '{port}' at {baudrate} baud: {exc}") from None
        self.name = port
        self.baudrate = baudrate
        self.timeout, self.retries = timeout, retries
        self.deframer = framing.Deframer()
        self.telemetry: collections.deque = collections.deque(maxlen=telemetry_buffer)
        self.telemetry_received = 0
        self.hello: pm.HelloReply | None = None
        self._acks: dict[tuple[int, int], Ack] = {}
        self._cond = threading.Condition()
        self._seq = 0  # fire-and-forget frames
        # reliable requests count apart: the firmware takes a reliable frame with the (type, seq) of the last one it
        # answered for a repeat, so two requests in a row must differ in seq whatever was sent between them
        self._request_seq = 0
        self.bytes_written = 0  # a paced SITL hands exactly these to the firmware before its next tick
        self.frames_written = 0
        self.after_write = None  # called after every write (a paced SITL advances a tick there)
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._subscribers: list[queue.SimpleQueue] = []
        self._reader = threading.Thread(target=self._read_loop, name="link-reader", daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ receive
    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.port.read(1)  # waits for the first byte only, then takes what is there: low latency
                if data:
                    data += self.port.read(self.port.in_waiting)
            # pyserial's read racing close(): a socket:// port closed mid-select raises ValueError (fd -1)
            except (serial.SerialException, OSError, TypeError, AttributeError, ValueError):
                if self._stop.is_set():
                    return
                time.sleep(0.05)
                continue
            if not data:
                continue
            for frame in self.deframer.feed(data):
                self._dispatch(frame)

    def _dispatch(self, frame: framing.Frame) -> None:
        cls = pm.MESSAGES.get(frame.type)
        if cls is None:
            return
        try:
            message = cls.unpack(frame.payload)
        except pm.MessageError:
            if cls is pm.HelloReply and len(frame.payload) >= 6:
                # another protocol's handshake: its version and schema hash lead every version's, so the
                # mismatch can still be named (handshake) although the rest is laid out otherwise
                version, schema = struct.unpack_from("<HI", frame.payload)
                if version != pm.PROTOCOL_VERSION:
                    with self._cond:
                        self.hello = pm.HelloReply(protocol_version=version, schema_hash=schema)
                        self._cond.notify_all()
                    return
            self.deframer.bad_frames += 1
            return
        if isinstance(message, pm.Telemetry):
            with self._cond:
                self.telemetry.append(message)
                self.telemetry_received += 1
                self._cond.notify_all()
            for q in self._subscribers:
                q.put(message)
        elif isinstance(message, pm.Ack):
            with self._cond:
                # the firmware acks every copy of a retried frame: the copies after the answer wait here unread
                # until their seq is taken by a new request, which clears them (_write)
                self._acks[(message.acked_type, message.acked_seq)] = Ack(message.acked_type, message.acked_seq,
                                                                          pm.Status(message.status))
                self._cond.notify_all()
        elif isinstance(message, pm.HelloReply):
            with self._cond:
                self.hello = message
                self._cond.notify_all()

    # ------------------------------------------------------------------ send
    def _write(self, message, seq: int | None = None, reliable: bool = False) -> int:
        """Writes one frame; a new sequence number (of the reliable count when `reliable`) unless `seq` (a retry of
        that frame) is given."""
        with self._write_lock:
            if seq is None and not reliable:
                seq = self._seq
                self._seq = (self._seq + 1) & 0xFF
            elif seq is None:
                seq = self._request_seq
                self._request_seq = (self._request_seq + 1) & 0xFF
                with self._cond:  # a new request under this seq: late answers to its last user are not its own
                    self._acks = {k: v for k, v in self._acks.items() if k[1] != seq}
            frame = framing.encode(message.ID, seq, message.pack())
            self.port.write(frame)
            self.bytes_written += len(frame)
            self.frames_written += 1
        if self.after_write is not None:
            self.after_write()
        return seq

    def send(self, message) -> None:
        """Fire and forget (setpoints, injection)."""
        self._write(message)

    def request(self, message, check: bool = True) -> pm.Status:
        """Send a reliable message until it is acknowledged; returns the status (raises on failure if check).

        A retry sends the same frame under the same sequence number, so a firmware that did get the first copy (its
        answer was only late, on a busy machine) answers again without doing it twice: an upload chunk written twice
        would be refused."""
        seq = None
        for _ in range(self.retries):
            seq = self._write(message, seq, reliable=True)
            deadline = time.monotonic() + self.timeout
            with self._cond:
                while (message.ID, seq) not in self._acks:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(left)
                ack = self._acks.pop((message.ID, seq), None)
            if ack is not None:
                if check and ack.status != pm.Status.OK:
                    raise LinkError(f"firmware refused {type(message).__name__}: {ack.status.name.lower()}")
                return ack.status
        raise LinkError(f"no acknowledgement for {type(message).__name__} from {self.name} after {self.retries} tries")

    @property
    def cables(self) -> int:
        """The cables the board drives, as its handshake said (a handshake first when none was made)."""
        return int((self.hello or self.handshake()).cables)

    def handshake(self, expect_hash: bool = True) -> pm.HelloReply:
        """hello / hello_reply; a protocol or schema mismatch is a LinkError naming both sides."""
        for _ in range(self.retries):
            with self._cond:
                self.hello = None
            self._write(pm.Hello())
            deadline = time.monotonic() + self.timeout
            with self._cond:
                while self.hello is None and time.monotonic() < deadline:
                    self._cond.wait(deadline - time.monotonic())
                reply = self.hello
            if reply is not None:
                if reply.protocol_version != pm.PROTOCOL_VERSION or (expect_hash and reply.schema_hash != pm.SCHEMA_HASH):
                    raise LinkError(
                        f"protocol mismatch: firmware {version_text(reply.firmware_version)} speaks protocol "
                        f"{reply.protocol_version} (schema {reply.schema_hash:08x}), this host speaks "
                        f"{pm.PROTOCOL_VERSION} (schema {pm.SCHEMA_HASH:08x}); rebuild the firmware or update the host")
                return reply
        hint = f"; the board images run at {pm.LINK_BAUD} baud" if self.baudrate != pm.LINK_BAUD else ""
        raise LinkError(f"no answer from firmware on {self.name} at {self.baudrate} baud after {self.retries} hellos{hint}")

    def snapshot(self) -> list:
        """Every buffered telemetry frame, copied consistently while the reader keeps adding."""
        with self._cond:
            return list(self.telemetry)

    def subscribe(self) -> queue.SimpleQueue:
        """A queue that receives every telemetry frame from now on, for consumers that must see each one."""
        q: queue.SimpleQueue = queue.SimpleQueue()
        self._subscribers.append(q)
        return q

    def wait_telemetry(self, count: int, timeout: float = 10.0) -> list:
        """Block until `count` more telemetry frames than now have arrived; returns the newest ones."""
        target = self.telemetry_received + count
        with self._cond:
            self._wait_frames(lambda: self.telemetry_received >= target, timeout, f"telemetry stopped on {self.name}")
            return list(self.telemetry)[-count:]

    def _wait_frames(self, done, timeout: float, failure: str) -> None:
        """Wait (holding _cond) until done(); LinkError(failure) once no frame has arrived for `timeout` seconds.
        The budget is the frames' progress, not a total: a loaded machine decodes a long backlog slower, and
        that is not a stall."""
        seen, deadline = self.telemetry_received, time.monotonic() + timeout
        while not done():
            if self.telemetry_received != seen:
                seen, deadline = self.telemetry_received, time.monotonic() + timeout
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(failure)
            self._cond.wait(left)

    def telemetry_through(self, tick: int, timeout: float = 10.0) -> list:
        """Every buffered telemetry frame, once the one stamped `tick` (or a later one) has arrived. `timeout` is how
        long the frames may stop coming, not how long they may take."""
        with self._cond:
            self._wait_frames(lambda: bool(self.telemetry) and self.telemetry[-1].tick >= tick, timeout,
                              f"telemetry up to tick {tick} did not arrive on {self.name}")
            return list(self.telemetry)

    def close(self) -> None:
        self._stop.set()
        try:
            self.port.close()
        except (serial.SerialException, OSError):
            pass
        self._reader.join(timeout=1.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
