"""A ``SimDevice`` on a pseudo-terminal, so that pyserial talks to it as to a real port.

The slave side is what a host opens (``/dev/pts/N``). Its termios speed is what the host
set; when it differs from the device's baud the host gets garbage and the device cannot
understand the host, as on a real UART.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import termios
import tty
from collections.abc import Callable

from daq.sim.device import SimDevice
from daq.transports.sim import garbage
from daq.wit.commands import BAUD_CODES

#: termios speed constant -> baud, for the bauds a WT9011G4K knows.
_BAUD_OF_SPEED = {getattr(termios, f"B{b}"): b for b in BAUD_CODES if hasattr(termios, f"B{b}")}
#: Bytes kept for a host that does not read; beyond this the output is lost, as on a wire.
MAX_BACKLOG_BYTES = 65536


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
        self._backlog = b""
        self._garbage_n = 0
        self.closed = False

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
                data = os.read(self.master, 4096)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EIO):
                    raise
                data = b""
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
        self._backlog = (self._backlog + out)[:MAX_BACKLOG_BYTES]
        if self._backlog:
            try:
                n = os.write(self.master, self._backlog)
            except BlockingIOError:
                n = 0
            self._backlog = self._backlog[n:]

    def serve(self, stop: Callable[[], bool]) -> None:
        """Stream until ``stop()`` is true or a disconnect fault closes the port."""
        while not self.closed and not stop():
            self.step(self.tick_s)

    def close(self) -> None:
        """Close both ends: a host reading the port sees it vanish. Idempotent."""
        if self.closed:
            return
        self.closed = True
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
