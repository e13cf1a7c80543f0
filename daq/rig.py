"""The four-sensor rig, and the one parser of a rig spec: a rig file, ``sim`` or ``sim:SEED``.

A rig file (TOML) names the transport of each placement::

    rate_hz = 1600                      # expected rate of every sensor (default 1600)

    [sensors.forehead]
    url = "serial:///dev/serial/by-id/usb-WCH_USB_Serial-if00?baud=921600"
    device_id = "1A2B3C4D5E6F708192A3B4C5"   # optional: registers 0x7F-0x84, 24 hex digits
    # rate_hz = 1600                    # optional per sensor

and likewise ``[sensors.backhead]``, ``[sensors.seat]``, ``[sensors.plate]``. ``sim`` is the
simulated rig with the nominal subject, ``sim:SEED`` (SEED a whole number >= 0) a drawn one;
its ``sim://`` ports come from the simulator that the caller gives (``daq.cli.wiring``).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from daq.clock import Clock
from daq.sensor import Sensor
from daq.stream import PLACEMENTS, Health, StreamItem
from daq.transports import SCHEMES, SimulatedPorts, TransportError, open_transport
from daq.wit.device import DEVICE_ID_REGISTERS

DEFAULT_RATE_HZ = 1600.0


class RigError(Exception):
    """A rig file or spec is wrong, or a sensor of it cannot be opened; the message says which
    key and why."""


class Rig:
    """The four sensors of the rig, polled together."""

    def __init__(
        self,
        sensors: dict[str, Sensor],
        clock: Clock,
        *,
        spec: str = "",
    ) -> None:
        self.sensors = sensors
        self.clock = clock
        self.spec = spec

    def poll(self, timeout_s: float = 0.0) -> list[StreamItem]:
        """Items of every sensor; waits ``timeout_s`` on the clock when none had anything."""
        items: list[StreamItem] = []
        for s in self.sensors.values():
            items += s.poll(0.0)
        if not items and timeout_s > 0:
            self.clock.sleep(timeout_s)
            for s in self.sensors.values():
                items += s.poll(0.0)
        return items

    def flush(self) -> list[StreamItem]:
        """Samples still held back by the sensors."""
        items: list[StreamItem] = []
        for s in self.sensors.values():
            items += s.flush()
        return items

    def health(self) -> list[Health]:
        """Health of each sensor, in placement order."""
        return [s.health() for s in self.sensors.values()]

    def reconnect(self, placement: str) -> None:
        """Reopen the sensor at ``placement``; raises ``TransportError`` while it is gone."""
        self.sensors[placement].reconnect()

    def close(self) -> None:
        """Close every transport."""
        for s in self.sensors.values():
            s.close()

    def metadata(self) -> dict[str, str]:
        """The rig as recorded in a session: spec, and URL, rate and device id per sensor."""
        md = {"spec": self.spec, "placements": ",".join(self.sensors)}
        for p, s in self.sensors.items():
            md[f"{p}.url"] = s.transport.url
            md[f"{p}.configured_hz"] = f"{s.configured_hz:g}"
            device_id = s.device_id or s.transport.device_id
            if device_id:
                md[f"{p}.device_id"] = device_id
        return md

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- rig files ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SensorSpec:
    """One ``[sensors.PLACEMENT]`` table of a rig file."""

    placement: str
    url: str
    rate_hz: float
    device_id: str | None = None


@dataclass(frozen=True)
class RigSpec:
    """A parsed rig spec: the sensors of a rig file, or the simulated rig."""

    text: str  #: the spec as given (recorded in the session's ``rig`` metadata)
    sensors: tuple[SensorSpec, ...] = ()  #: a rig file's; empty for the simulated rig
    simulated: bool = False
    subject_seed: int | None = None  #: ``sim:SEED``'s seed; None: the nominal subject


def _rate(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise RigError(f"{key}: must be a positive number of Hz, not {value!r}")
    return float(value)


def parse_rig_file(path: str | Path) -> list[SensorSpec]:
    """Read and check a rig file; ``RigError`` names the key and the reason."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RigError(f"{p}: no such rig file (or use --rig sim)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RigError(f"{p}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"{p}: not valid TOML: {exc}") from None
    unknown = set(doc) - {"name", "rate_hz", "sensors"}
    if unknown:
        raise RigError(f"{p}: {sorted(unknown)[0]}: unknown key (expected rate_hz, sensors)")
    default_rate = _rate(doc.get("rate_hz", DEFAULT_RATE_HZ), f"{p}: rate_hz")
    sensors = doc.get("sensors")
    if not isinstance(sensors, dict):
        raise RigError(f"{p}: sensors: missing; add a [sensors.PLACEMENT] table per sensor")
    for name in sensors:
        if name not in PLACEMENTS:
            raise RigError(
                f"{p}: sensors.{name}: unknown placement; expected {', '.join(PLACEMENTS)}"
            )
    specs: list[SensorSpec] = []
    seen_urls: dict[str, str] = {}
    for placement in PLACEMENTS:
        key = f"{p}: sensors.{placement}"
        table = sensors.get(placement)
        if not isinstance(table, dict):
            raise RigError(f"{key}: missing; the rig needs all of {', '.join(PLACEMENTS)}")
        bad = set(table) - {"url", "rate_hz", "device_id"}
        if bad:
            raise RigError(
                f"{key}.{sorted(bad)[0]}: unknown key (expected url, rate_hz, device_id)"
            )
        url = table.get("url")
        if not isinstance(url, str) or "://" not in url:
            raise RigError(f"{key}.url: missing or not a URL such as serial:///dev/ttyUSB0")
        scheme = url.partition("://")[0]
        if scheme not in SCHEMES:
            raise RigError(f"{key}.url: unknown scheme {scheme!r}; expected {', '.join(SCHEMES)}")
        if url in seen_urls:
            raise RigError(f"{key}.url: {url} is also sensors.{seen_urls[url]}")
        seen_urls[url] = placement
        device_id = table.get("device_id")
        if device_id is not None:
            ok = isinstance(device_id, str) and len(device_id) == 4 * DEVICE_ID_REGISTERS
            if not ok or any(c not in "0123456789abcdefABCDEF" for c in str(device_id)):
                raise RigError(f"{key}.device_id: must be 24 hex digits, not {device_id!r}")
        rate = _rate(table.get("rate_hz", default_rate), f"{key}.rate_hz")
        specs.append(SensorSpec(placement, url, rate, device_id))
    return specs


def parse_rig_spec(spec: str) -> RigSpec:
    """Read ``spec``: a rig file, ``sim`` or ``sim:SEED`` (SEED a whole number >= 0, as the
    subject's random generator takes); opens no sensor. ``RigError`` names the key and why."""
    if spec == "sim":
        return RigSpec(spec, simulated=True)
    if spec.startswith("sim:"):
        if not (spec[4:].isascii() and spec[4:].isdigit()):
            raise RigError(f"{spec}: expected sim or sim:SEED with an integer SEED >= 0 (the "
                           "simulated subject's seed)")
        return RigSpec(spec, simulated=True, subject_seed=int(spec[4:]))
    return RigSpec(spec, tuple(parse_rig_file(spec)))


def check_device_id(sensor: Sensor) -> None:
    """Raise ``RigError`` unless the sensor reports the device id its rig file names."""
    if sensor.device_id is None:
        return
    try:
        found = sensor.device.read_device_id()
    except TransportError as exc:
        raise RigError(f"sensors.{sensor.placement}.device_id: cannot read it: {exc}") from None
    if found.upper() != sensor.device_id.upper():
        raise RigError(
            f"sensors.{sensor.placement}.device_id: expected {sensor.device_id.upper()} but "
            f"the sensor on {sensor.url} is {found}. Sensors swapped, or ports "
            "renumbered? Use /dev/serial/by-id/ paths"
        )


def load_rig(spec: str, clock: Clock, *, sim: SimulatedPorts | None = None,
             sim_rate_hz: float = DEFAULT_RATE_HZ) -> Rig:
    """Open the rig of ``spec``: a rig TOML file, ``sim`` or ``sim:SEED``.

    ``sim`` (the simulator) opens ``sim://`` URLs: the simulated rig's sensors, at
    ``sim_rate_hz``, or those a rig file names. Raises ``RigError`` for a bad spec or file, a
    sensor that cannot be opened or a wrong device id.
    """
    parsed = parse_rig_spec(spec)
    if parsed.simulated and sim is None:
        raise RigError(f"{spec}: the simulated rig is made by the daq command (use daq run "
                       "--rig sim)")
    specs = parsed.sensors or tuple(SensorSpec(p, f"sim://{p}", sim_rate_hz) for p in PLACEMENTS)
    sensors: dict[str, Sensor] = {}
    try:
        for s in specs:
            try:
                transport = open_transport(s.url, clock, sim=sim)
            except TransportError as exc:
                raise RigError(f"{spec}: sensors.{s.placement}.url: {exc}") from None
            sensor = Sensor(s.placement, transport, s.rate_hz, s.device_id, clock=clock)
            sensors[s.placement] = sensor
            try:
                check_device_id(sensor)
            except RigError as exc:
                raise RigError(f"{spec}: {exc}") from None
    except BaseException:
        for opened in sensors.values():
            opened.close()
        raise
    return Rig(sensors, clock, spec=spec)
