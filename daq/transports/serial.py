"""``serial://`` transport through pyserial: USB-serial adapters and Bluetooth SPP alike.

URL: ``serial:///dev/ttyUSB0?baud=921600`` (baud defaults to 9600, the factory setting).
Prefer ``/dev/serial/by-id/...`` paths: ``ttyUSB`` numbers change between boots.

A reader thread per port drains the OS buffer into a queue and stamps every read with the
session clock, so a slow consumer (a busy dashboard) never makes the kernel buffer overflow.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from urllib.parse import parse_qs, urlsplit

import serial

from daq.clock import Clock
from daq.transports.base import Read, Transport, TransportError, drain

DEFAULT_BAUD = 9600


def parse_serial_url(url: str) -> tuple[str, int]:
    """``serial:///dev/ttyUSB0?baud=921600`` -> (``/dev/ttyUSB0``, 921600)."""
    parts = urlsplit(url)
    device = parts.netloc + parts.path
    if not device:
        raise TransportError(f"{url}: no device path (expected serial:///dev/ttyUSB0?baud=921600)")
    query = parse_qs(parts.query)
    unknown = set(query) - {"baud"}
    if unknown:
        raise TransportError(f"{url}: unknown option {sorted(unknown)[0]!r} (only baud=...)")
    baud_text = query.get("baud", [str(DEFAULT_BAUD)])[-1]
    try:
        baud = int(baud_text)
    except ValueError:
        raise TransportError(f"{url}: baud must be a number, not {baud_text!r}") from None
    if baud <= 0:
        raise TransportError(f"{url}: baud must be positive")
    return device, baud


class SerialTransport(Transport):
    """A serial port read by its own thread; see the module docstring."""

    def __init__(self, url: str, clock: Clock, *, coalesce_s: float = 0.02) -> None:
        super().__init__(url, clock)
        self.device, self._baud = parse_serial_url(url)
        #: after each read the thread waits this long so bytes gather into fewer, larger
        #: reads: at most 1/coalesce_s wake-ups a second (50, not the hundreds a read per
        #: arrival costs at 1.6 kHz), under the 50 ms the rig polls at. Each read is stamped
        #: when it returns, so a read's last frame is late by at most one device burst; the
        #: sample-time model's lower-envelope fit absorbs that.
        self._coalesce_s = coalesce_s
        self._queue: queue.Queue[Read] = queue.Queue()
        self._port: serial.Serial | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._alive = False
        self.error = ""
        self._open()

    def _open(self) -> None:
        try:
            port = serial.Serial(self.device, self._baud, timeout=0.1, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"cannot open {self.device}: {exc}") from None
        # bytes queued before we opened are of unknown age: they would only mislead the
        # sample-time model, and nothing is recorded yet
        with contextlib.suppress(serial.SerialException, OSError):
            port.reset_input_buffer()
        self._port = port
        self._stop.clear()
        self._alive = True
        self.error = ""
        self._thread = threading.Thread(
            target=self._run, args=(port,), name=f"serial-reader {self.device}", daemon=True
        )
        self._thread.start()

    def _run(self, port: serial.Serial) -> None:
        try:
            while not self._stop.is_set():
                # block for the first byte, then take whatever else has gathered
                data = port.read(max(1, port.in_waiting))
                if data:
                    self._queue.put((self.clock.now_ns(), bytes(data)))
                    if self._coalesce_s > 0:
                        time.sleep(self._coalesce_s)
        except Exception as exc:  # any failure of the port means it is gone
            if not self._stop.is_set():
                self.error = str(exc)
        finally:
            self._alive = False

    @property
    def baud(self) -> int:
        """The port's baud rate."""
        return self._baud

    @property
    def connected(self) -> bool:
        return self._alive

    def read(self, timeout_s: float) -> list[Read]:
        """Queued reads, oldest first; waits up to ``timeout_s`` for the first one."""
        return drain(self._queue, timeout_s if self._alive else 0.0)

    def write(self, data: bytes) -> None:
        port = self._port
        if port is None or not self._alive:
            raise TransportError(f"{self.device}: not connected")
        try:
            port.write(data)
            port.flush()
        except (serial.SerialException, OSError) as exc:
            raise TransportError(f"{self.device}: write failed: {exc}") from None

    def set_baud(self, baud: int) -> None:
        """Switch the host side to ``baud`` immediately (the device switches on the BAUD write)."""
        if self._port is None:
            raise TransportError(f"{self.device}: not open")
        try:
            self._port.baudrate = baud
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"{self.device}: cannot set baud {baud}: {exc}") from None
        self._baud = baud

    def close(self) -> None:
        self._stop.set()
        port, self._port = self._port, None
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        if port is not None:
            # an already vanished port has nothing left to release
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()
        self._alive = False

    def reopen(self) -> None:
        """Close and open the same device at the current baud."""
        self.close()
        self._open()
