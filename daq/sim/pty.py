"""A ``SimDevice`` on a pseudo-terminal, so that pyserial talks to it as to a real port.

The slave side is what a host opens (``/dev/pts/N``). Its termios speed is what the host
set; when it differs from the device's baud the host gets garbage and the device cannot
understand the host, as on a real UART.

The master runs in packet mode (TIOCPKT), so the device learns when the host flushes its input
queue (pyserial does at open and at ``reset_input_buffer``): ``sent_bytes`` counts what was
written since that flush, exactly what a host reading from then on must receive.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import struct
import termios
import time
import tty
from collections.abc import Callable

from daq.sim.device import SimDevice, garbage
from daq.wit.commands import BAUD_CODES

#: termios speed constant -> baud, for the bauds a WT9011G4K knows.
_BAUD_OF_SPEED = {getattr(termios, f"B{b}"): b for b in BAUD_CODES if hasattr(termios, f"B{b}")}
#: Bytes kept for a host that does not read; beyond this the output is lost, as on a wire.
MAX_BACKLOG_BYTES = 65536
#: packet-mode status bits (<linux/tty.h>): the host flushed its input queue
_TIOCPKT_FLUSHREAD = 1


class PtyDevice:
    """Serve ``device`` on a fresh pty pair; ``path`` is the device a host opens."""

    def __init__(self, device: SimDevice, *, tick_s: float = 0.005) -> None:
        self.device = device
        self.tick_s = tick_s
        self.master, self._slave = os.openpty()
        # Raw at once: in the default cooked mode the line discipline would echo the
        # stream back to us and mangle bytes before any host has opened the port.
        tty.setraw(self._slave)
        self._set_speed(device.settings.baud)
        self.path = os.ttyname(self._slave)
        os.set_blocking(self.master, False)
        fcntl.ioctl(self.master, termios.TIOCPKT, struct.pack("i", 1))
        self._backlog = b""
        self._garbage_n = 0
        self.closed = False
        #: bytes written to the port since the host last flushed its input queue
        self.sent_bytes = 0
        #: bytes thrown away because the host did not read (beyond ``MAX_BACKLOG_BYTES``)
        self.lost_bytes = 0
        #: input flushes by the host seen so far (an open counts)
        self.host_flushes = 0

    def _set_speed(self, baud: int) -> None:
        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            return
        attrs = termios.tcgetattr(self._slave)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)

    def host_baud(self) -> int | None:
        """The speed the host side has set on the port, or None if not a WIT baud."""
        try:
            speed = termios.tcgetattr(self._slave)[5]
        except termios.error:
            return None
        return _BAUD_OF_SPEED.get(speed)

    def matched(self) -> bool:
        """True when host and device agree on the baud rate."""
        return self.host_baud() == self.device.settings.baud

    def step(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for host bytes, handle them, send what is due."""
        if self.closed:
            return
        ready, _, _ = select.select([self.master], [], [], timeout_s)
        if ready:
            try:
                packet = os.read(self.master, 4097)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EIO):
                    raise
                packet = b""
            # packet mode: a status byte, then data only when that byte is 0
            data = packet[1:] if packet[:1] == b"\x00" else b""
            if packet[:1] not in (b"", b"\x00") and packet[0] & _TIOCPKT_FLUSHREAD:
                # nothing written so far can reach the host any more, and what waits in the
                # backlog went out on a wire nobody listened to: a host that opens a port
                # meets the stream as it is now, not seconds-old bytes
                self.sent_bytes = self.lost_bytes = 0
                self._backlog = b""
                self.host_flushes += 1
            if data and self.matched():
                self.device.write(data)
        if not self.device.connected:
            self.close()
            return
        out = self.device.poll()
        if out and not self.matched():
            self._garbage_n += 1
            out = garbage(len(out), self.host_baud() or 9600, self.device.settings.baud,
                          self._garbage_n)
        backlog = self._backlog + out
        self.lost_bytes += max(0, len(backlog) - MAX_BACKLOG_BYTES)
        self._backlog = backlog[:MAX_BACKLOG_BYTES]
        self._write_backlog()

    def _write_backlog(self) -> None:
        if not self._backlog:
            return
        try:
            n = os.write(self.master, self._backlog)
        except BlockingIOError:
            n = 0
        self._backlog = self._backlog[n:]
        self.sent_bytes += n

    def serve(self, stop: Callable[[], bool]) -> None:
        """Stream until ``stop()`` is true or a disconnect fault closes the port."""
        while not self.closed and not stop():
            self.step(self.tick_s)

    def finish(self, timeout_s: float = 5.0) -> None:
        """Stop streaming, write what is queued, and close once the host has closed the port
        (or after ``timeout_s``): closing the master at once would hang the port up and
        discard what the host has not read yet."""
        if self.closed:
            return
        deadline = time.monotonic() + timeout_s
        while self._backlog and time.monotonic() < deadline:
            select.select([], [self.master], [], 0.05)
            self._write_backlog()
        # without our own slave fd, the master reports a hang-up when the host closes
        with contextlib.suppress(OSError):
            os.close(self._slave)
        self._slave = -1
        poller = select.poll()
        poller.register(self.master, select.POLLHUP)
        while time.monotonic() < deadline:
            if any(ev & select.POLLHUP for _, ev in poller.poll(50)):
                break
        self.close()

    def close(self) -> None:
        """Close both ends: a host reading the port sees it vanish. Idempotent."""
        if self.closed:
            return
        self.closed = True
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
