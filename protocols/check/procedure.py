"""The rig check: a guided procedure of a few minutes that says, before a volunteer sits down,
whether the four sensors on this rig give numbers worth recording (``docs/rig-check.md``).

Steps, each with a verdict (pass / warn / fail) and its reason in the operator's words:

1. identity: device id, firmware, framing, baud, configured and delivered rate, checksum
   errors, skipped bytes;
2. still: gravity 1 g and the axis it lies on, noise density, bandwidth, drops and gaps;
3. sync: taps on the plate, seen by every sensor; the offsets between the sensors' clocks and
   their drift, against the phase budget at 5 Hz;
4. drive: the motor at one frequency: the plate's frequency, seat/plate gain and phase, the
   harmonic distortion, the lock the runner would get.

The procedure talks to the operator through a ``Prompter`` and drives the plate through the
runner's ``Exciter``; on the simulated rig a ``tap`` callback makes the taps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from daq.clock import Clock
from daq.stream import HEAD_PLACEMENTS as HEAD
from daq.stream import PLACEMENTS, SampleBatch
from daq.wit import commands as cmd
from daq.wit.device import device_id_text
from protocols.check import measure as m
from protocols.check.limits import LIMITS, limit, phase_deg_to_ms, sync_budget_ms
from protocols.exciter import Exciter

VERDICTS = ("pass", "warn", "fail")
TAPS = 5  #: taps asked for
TAP_EVERY_S = 2.5  #: the simulated operator's taps are this far apart, s
MOTOR_SETTLE_S = 3.0  #: after the motor is started, before the drive is measured, s


class Prompter(Protocol):
    """How the check talks to the operator."""

    def say(self, text: str) -> None:
        """Tell the operator something."""
        ...

    def ask(self, text: str) -> bool:
        """Ask a yes/no question; True for yes."""
        ...


def worst(verdicts: list[str]) -> str:
    """The worst of ``verdicts`` (pass for none)."""
    return max(verdicts, key=VERDICTS.index, default="pass")


@dataclass
class Finding:
    """One sensor's (or the rig's) verdict in one step."""

    verdict: str
    reason: str


@dataclass
class Step:
    """One step of the check: its verdict, the reason, its figures (per sensor and for the
    rig) and the series its figure draws."""

    name: str
    title: str
    verdict: str = "pass"
    reason: str = ""
    figures: dict[str, Any] = field(default_factory=dict)
    sensors: dict[str, dict[str, Any]] = field(default_factory=dict)
    series: dict[str, Any] = field(default_factory=dict)
    findings: list[tuple[str, Finding]] = field(default_factory=list)

    def judge(self, who: str, verdict: str, reason: str) -> None:
        """Record a finding of ``who`` (a placement, or "rig")."""
        self.findings.append((who, Finding(verdict, reason)))
        if who in self.sensors:
            s = self.sensors[who]
            now = VERDICTS.index(s.get("verdict", "pass"))
            if VERDICTS.index(verdict) > now or not s.get("reason"):
                s["verdict"], s["reason"] = verdict, reason
            elif VERDICTS.index(verdict) == now and verdict != "pass":
                s["reason"] += "; " + reason

    def close(self, passed: str) -> None:
        """Set the step's verdict and reason from its findings; ``passed`` says what a pass
        means."""
        self.verdict = worst([f.verdict for _, f in self.findings])
        bad = [(w, f) for w, f in self.findings
               if f.verdict == self.verdict and f.verdict != "pass"]
        self.reason = "; ".join(f"{w}: {f.reason}" if w != "rig" else f.reason
                                for w, f in bad) if bad else passed

    def as_dict(self) -> dict[str, Any]:
        """The step as the certificate's JSON holds it."""
        return {"name": self.name, "title": self.title, "verdict": self.verdict,
                "reason": self.reason, "figures": self.figures, "sensors": self.sensors,
                "series": self.series}


@dataclass
class CheckOptions:
    """What the operator chose."""

    frequency_hz: float = 4.0  #: the drive step's motor frequency, Hz
    still_s: float = 10.0  #: the still record, s (10-30)
    tap_s: float = 15.0  #: the tap window, s
    drive_s: float = 10.0  #: the drive record, s
    identity_s: float = 3.0  #: the stream watched before the registers are read, s
    #: prompts are answered without the operator (--yes): a hand-set motor gets time to start
    unattended: bool = False
    manual_start_s: float = 15.0  #: that time, s
    #: expected gravity axis per placement (e.g. "-z", or a unit vector); None: not checked
    gravity: dict[str, Any] = field(default_factory=dict)
    #: expected device id per placement (24 hex digits); None: not checked
    device_ids: dict[str, str | None] = field(default_factory=dict)


class RigCheck:
    """The procedure on one rig. ``rig`` is a ``daq.rig.Rig``; ``tap(at_s)`` (simulated rig
    only) makes a tap ``at_s`` seconds from now; ``tick_s`` is the poll period."""

    def __init__(self, rig: Any, clock: Clock, exciter: Exciter, prompter: Prompter,
                 options: CheckOptions, *, tap: Callable[[float], None] | None = None,
                 tick_s: float = 0.05) -> None:
        self.rig, self.clock, self.exciter, self.prompter = rig, clock, exciter, prompter
        self.opt, self.tap, self.tick_s = options, tap, tick_s
        self.placements = [p for p in PLACEMENTS if p in rig.sensors]
        self.steps: list[Step] = []
        self.stopped = ""
        self._gravity_unit: dict[str, m.FloatArray] = {}
        self._started_ns = clock.now_ns()

    # --- the stream ---------------------------------------------------------------------------

    def _collect(self, seconds: float) -> dict[str, m.Record]:
        """Every sensor's samples over the next ``seconds`` of the clock."""
        got: dict[str, list[SampleBatch]] = {p: [] for p in self.placements}
        end = self.clock.now_ns() + round(seconds * 1e9)
        while self.clock.now_ns() < end:
            self.clock.sleep(min(self.tick_s, max(0.0, (end - self.clock.now_ns()) / 1e9)))
            for item in self.rig.poll(0.0):
                if isinstance(item, SampleBatch) and item.placement in got:
                    got[item.placement].append(item)
        for item in self.rig.flush():
            if isinstance(item, SampleBatch) and item.placement in got:
                got[item.placement].append(item)
        return {p: m.Record.of(b) for p, b in got.items()}

    def _go_on(self, question: str) -> bool:
        if self.prompter.ask(question):
            return True
        self.stopped = "stopped by the operator"
        return False

    # --- the procedure ------------------------------------------------------------------------

    def run(self) -> list[Step]:
        """Run the steps in order; the operator may stop at any prompt."""
        self.prompter.say("Rig check: four steps of about a minute in all. Answer y to go on, "
                          "n to stop.")
        if self._go_on("Sensors switched on, plugged in and resting on the rig, motor off? "
                       "(y to start the identity step)"):
            self.steps.append(self.identity())
        if not self.stopped and self._go_on(
                f"Nobody touching the rig for {self.opt.still_s:g} s? (y to record the still "
                "step)"):
            self.steps.append(self.still())
        if not self.stopped:
            self.steps.append(self.sync())
        if not self.stopped:
            self.steps.append(self.drive())
        return self.steps

    def identity(self) -> Step:
        """Step 1: who answers on each port, and how."""
        st = Step("identity", "Identity and settings")
        stats0 = {p: _stats(self.rig.sensors[p]) for p in self.placements}
        t0 = self.clock.now_ns()
        recs = self._collect(self.opt.identity_s)
        span_s = (self.clock.now_ns() - t0) / 1e9
        for p in self.placements:
            s = self.rig.sensors[p]
            stats = _delta(_stats(s), stats0[p])
            types = sorted(stats.pop("frames_by_type"))
            fig: dict[str, Any] = {"url": s.transport.url, "host_baud": s.transport.baud,
                                   "configured_hz": s.configured_hz, **stats}
            st.sensors[p] = fig
            n = recs[p].n
            fig["delivered_hz"] = round(n / span_s, 2) if span_s > 0 else None
            fig["frame_types"] = [f"0x{t:02X}" for t in types]
            fig["framing"] = ("packet" if 0x61 in types else "standard") if types else None
            if not s.transport.connected:
                st.judge(p, "fail", "disconnected: check the cable, the power and the battery")
                continue
            if stats["bytes"] == 0:
                st.judge(p, "fail", f"silent: no bytes in {span_s:.0f} s. Switched on? Asleep "
                         "(Bluetooth parts sleep when still: move it)? Output rate off? Right "
                         "port?")
                continue
            if stats["frames"] == 0:
                st.judge(p, "fail", f"bytes arrive ({stats['bytes']} in {span_s:.0f} s) but no "
                         "valid frame: the port's baud rate is not the sensor's, or a framing "
                         f"this software does not know (try `daq probe {s.transport.url}`)")
                continue
            self._registers(p, s, fig, st)
            self._rates(p, fig, st, stats)
        st.close("all four sensors answer with the expected id, framing and rate")
        return st

    def _registers(self, p: str, s: Any, fig: dict[str, Any], st: Step) -> None:
        from daq.transports import TransportError

        def read(reg: int) -> tuple[int, ...] | None:
            try:
                values: tuple[int, ...] = s.device.read_registers(reg, timeout_s=0.5, tries=2)
                return values
            except TransportError:
                return None

        rr, bw, ver = read(cmd.REG_RRATE), read(cmd.REG_BANDWIDTH), read(cmd.REG_VERSION)
        baud = read(cmd.REG_BAUD)
        bauds = {c: b for b, c in cmd.BAUD_CODES.items()}
        fig["baud"] = None if baud is None else bauds.get(baud[0])
        rates = {c: hz for hz, c in cmd.RRATE_CODES.items()}
        bws = {c: hz for hz, c in cmd.BANDWIDTH_CODES.items()}
        fig["rate_code"] = None if rr is None else f"0x{rr[0]:02X}"
        fig["rate_register_hz"] = None if rr is None else rates.get(rr[0])
        fig["bandwidth_code"] = None if bw is None else bw[0]
        fig["bandwidth_hz"] = None if bw is None else bws.get(bw[0])
        fig["firmware"] = None if ver is None else cmd.firmware_version(ver[0], ver[1]
                                                                         if len(ver) > 1 else 0)
        fig["firmware_registers"] = None if ver is None else [f"0x{v:04X}" for v in ver[:2]]
        try:
            found: str | None = s.device.read_device_id()
        except TransportError:
            found = None
        fig["device_id"] = found
        fig["serial_number"] = device_id_text(found) if found else None
        want = self.opt.device_ids.get(p)
        fig["expected_device_id"] = want
        if rr is None and ver is None and found is None:
            st.judge(p, "fail", "streams but answers no register read: the host's writes do "
                     "not reach it (TX wire? another program on the port?)")
            return
        if want and found and found.upper() != want.upper():
            st.judge(p, "fail", f"device id {found}, the rig file says {want.upper()}: sensors "
                     "swapped, or ports renumbered? Use /dev/serial/by-id/ paths")
        elif not want:
            st.judge(p, "warn", "the rig file names no device_id: swapped sensors would go "
                     f"unnoticed (add device_id = \"{found}\")")
        rate_hz = fig["rate_register_hz"]
        if rate_hz is not None and abs(rate_hz - s.configured_hz) > 1e-9:
            st.judge(p, "fail", f"its rate register says {rate_hz:g} Hz, the rig file expects "
                     f"{s.configured_hz:g} Hz (`daq config --rate`)")
        bw_hz = fig["bandwidth_hz"]
        if bw_hz is not None and bw_hz < limit("bandwidth_min"):
            st.judge(p, "warn", f"bandwidth register {bw_hz:g} Hz: the part's low-pass cuts "
                     f"into the study's 1-5 Hz (below {limit('bandwidth_min'):g} Hz)")

    def _rates(self, p: str, fig: dict[str, Any], st: Step, stats: dict[str, Any]) -> None:
        want = float(fig["configured_hz"])
        got = float(fig["delivered_hz"] or 0.0)
        off = abs(got - want) / want
        fig["rate_error"] = round(off, 5)
        if off > limit("rate_fail"):
            st.judge(p, "fail", f"delivers {got:.0f} Hz of the {want:g} Hz expected: baud rate "
                     "too low for the content, or the rate setting was not saved")
        elif off > limit("rate_warn"):
            st.judge(p, "warn", f"delivers {got:.1f} Hz, {100 * off:.1f} % off {want:g} Hz")
        frames = max(1, stats["frames"])
        if stats["checksum_errors"] / frames > limit("checksum_fail"):
            st.judge(p, "fail", f"{stats['checksum_errors']} checksum failures in {frames} "
                     "frames: loose cable, interference, or another program on the port")
        elif stats["checksum_errors"]:
            st.judge(p, "warn", f"{stats['checksum_errors']} checksum failures")
        skipped = stats["skipped_bytes"] / max(1, stats["bytes"])
        if skipped > limit("skipped_fail"):
            st.judge(p, "fail", f"{100 * skipped:.0f} % of its bytes are in no valid frame: a "
                     "packet layout this software does not know (another WIT product?) or a "
                     "noisy line")
        st.judge(p, "pass", f"{fig['framing']} frames at {got:.0f} Hz")

    def _missing(self, st: Step, recs: dict[str, m.Record], need: int) -> list[str]:
        """Placements with enough samples; the others are failed with the reason."""
        ok = []
        for p in self.placements:
            st.sensors.setdefault(p, {})
            if recs[p].n < need:
                st.judge(p, "fail", f"{recs[p].n} samples: nothing to judge (see the "
                         "identity step)")
            else:
                ok.append(p)
        return ok

    def still(self) -> Step:
        """Step 2: the sensors at rest."""
        st = Step("still", "Still")
        before = {p: self.rig.sensors[p].sample_times.suspected_drops for p in self.placements}
        recs = self._collect(self.opt.still_s)
        psd: dict[str, Any] = {}
        for p in self._missing(st, recs, 64):
            r, fig = recs[p], st.sensors[p]
            g = r.acc.mean(axis=0)
            mag = float(np.linalg.norm(g))
            u = m.unit(g)
            self._gravity_unit[p] = u
            axis, off = m.axis_of(u)
            nd = m.noise_density_ug(r)
            periods = np.diff(r.t_ns) * r.rate_hz() / 1e9
            drops = self.rig.sensors[p].sample_times.suspected_drops - before[p]
            ident = next((x for x in self.steps if x.name == "identity"), None)
            fig["bandwidth_hz"] = ident.sensors.get(p, {}).get("bandwidth_hz") if ident else None
            fig.update({"gravity_g": round(mag, 4), "gravity_vector": [round(float(v), 4)
                                                                       for v in g],
                        "gravity_axis": axis, "off_axis_deg": round(off, 1),
                        "noise_density_ug_rthz": [round(v, 1) for v in nd],
                        "samples": r.n, "drops": int(drops),
                        "gaps": int(np.count_nonzero(periods > 1.5))})
            f, s = m.psd_ug(r)
            keep = (f > 0.2) & (f < min(200.0, f[-1]))
            psd[p] = [_thin(f[keep]), _thin(s[keep])]
            if abs(mag - 1.0) > limit("gravity_tol"):
                st.judge(p, "fail", f"reads {mag:.3f} g at rest, not 1 g ± "
                         f"{limit('gravity_tol'):g}: the part is miscalibrated or damaged "
                         "(calibrate it flat: `daq config --calibrate`), or it was moving")
            self._orientation(p, u, axis, fig, st)
            worst_nd = max(nd)
            if not math.isfinite(worst_nd) or worst_nd > limit("noise_density"):
                st.judge(p, "fail", f"noise {worst_nd:.0f} µg/√Hz at rest, above the "
                         f"{limit('noise_density'):g} µg/√Hz of a consumer MEMS part: a damaged "
                         "part, a vibrating mount, or someone touching the rig")
            if drops / max(1, r.n) > limit("drops_fail"):
                st.judge(p, "fail", f"{drops} samples lost in {self.opt.still_s:g} s")
            elif drops:
                st.judge(p, "warn", f"{drops} samples lost in {self.opt.still_s:g} s")
            st.judge(p, "pass", f"1 g on {axis}, {max(nd):.0f} µg/√Hz")
        st.figures["noise_limit_ug_rthz"] = limit("noise_density")
        st.series["psd"] = psd
        axes = ("on the axis the rig file expects" if len(self.opt.gravity) == len(self.placements)
                else "(the rig file names no gravity axis for "
                f"{', '.join(p for p in self.placements if p not in self.opt.gravity)}: an "
                "upside-down patch would go unnoticed)")
        st.close(f"all four at rest read 1 g {axes}, with the noise of their class")
        return st

    def _orientation(self, p: str, u: m.FloatArray, axis: str, fig: dict[str, Any],
                     st: Step) -> None:
        want = self.opt.gravity.get(p)
        if want is None:
            fig["expected_gravity"] = None
            return
        v = np.asarray(m.AXES[want] if isinstance(want, str) else want, dtype=np.float64)
        away = m.angle_deg(u, v)
        fig["expected_gravity"] = want if isinstance(want, str) else m.axis_of(m.unit(v))[0]
        fig["from_expected_deg"] = round(away, 1)
        if away > limit("upside_down"):
            st.judge(p, "fail", f"upside down: gravity reads on {axis}, {away:.0f}° from where "
                     "this patch reads it when mounted right. Stick it on the right way up")
        elif away > limit("tilt_warn"):
            st.judge(p, "warn", f"tilted {away:.0f}° from its usual mounting (gravity on "
                     f"{axis}): check that it is the right patch, stuck flat")

    def sync(self) -> Step:
        """Step 3: taps, the sensors' clock offsets and their drift."""
        st = Step("sync", "Synchronisation")
        budget_ms = sync_budget_ms()
        drift_ms = phase_deg_to_ms(limit("drift_budget"))
        st.figures.update({"budget_deg_at_5hz": limit("phase_budget"),
                           "budget_ms": round(budget_ms, 4),
                           "drift_budget_ms": round(drift_ms, 4)})
        self.prompter.say(f"Tap the plate firmly with a knuckle {TAPS} times, about 2 s apart, "
                          f"within the next {self.opt.tap_s:g} s.")
        if not self._go_on("Ready to tap? (y to start the tap window)"):
            return st
        if self.tap is not None:
            for i in range(TAPS):
                self.tap(1.0 + i * TAP_EVERY_S)
        recs = self._collect(self.opt.tap_s)
        ok = self._missing(st, recs, 64)
        ref = "plate" if "plate" in ok else (ok[0] if ok else None)
        taps = m.find_taps(recs[ref], self._gravity_unit.get(ref)) if ref else []
        st.figures["taps_found"] = len(taps)
        if len(taps) < limit("taps_min"):
            st.judge("rig", "fail", f"{len(taps)} taps found on the {ref or 'rig'} (at least "
                     f"{limit('taps_min'):g} needed): tap harder, on the plate itself")
            st.close("")
            return st
        times = {p: np.array([m.tap_time_ns(recs[p], t, self._gravity_unit.get(p))
                              for t in taps]) for p in ok}
        table = np.array([times[p] for p in ok])  # (sensor, tap) ns
        seen = np.isfinite(table)
        ref_t = np.nanmedian(np.where(seen, table, np.nan), axis=0)
        offsets_ms = (table - ref_t) / 1e6
        t_taps_s = (np.asarray(taps, dtype=np.float64) - taps[0]) / 1e9
        # the drift is judged over the check so far: what a trial of this length would meet
        check_s = (self.clock.now_ns() - self._started_ns) / 1e9
        st.figures["check_s"] = round(check_s, 1)
        st.series["taps_s"] = [round(float(t), 3) for t in t_taps_s]
        st.series["offsets_ms"] = {p: [None if not math.isfinite(v) else round(float(v), 4)
                                       for v in offsets_ms[i]] for i, p in enumerate(ok)}
        spread = np.nanmax(offsets_ms, axis=0) - np.nanmin(offsets_ms, axis=0)
        st.figures["worst_spread_ms"] = round(float(np.nanmax(spread)), 4)
        st.figures["worst_spread_deg_at_5hz"] = round(float(np.nanmax(spread)) / budget_ms
                                                      * limit("phase_budget"), 3)
        for i, p in enumerate(ok):
            fig = st.sensors[p]
            n_seen = int(seen[i].sum())
            o = offsets_ms[i][seen[i]]
            fig["taps_seen"] = n_seen
            if n_seen < limit("taps_min"):
                st.judge(p, "fail", f"saw {n_seen} of the {len(taps)} taps: is it resting "
                         "firmly on the rig?")
                continue
            mean = float(np.mean(o))
            slope = float(np.polyfit(t_taps_s[seen[i]], o, 1)[0]) if n_seen >= 2 else 0.0
            change = slope * check_s
            fig.update({"offset_ms": round(mean, 4), "worst_offset_ms": round(float(
                np.max(np.abs(o))), 4), "drift_ms_per_min": round(slope * 60, 4),
                "drift_over_check_ms": round(change, 4)})
            if abs(change) > drift_ms:
                st.judge(p, "fail", f"its clock drifts {slope * 60:+.2f} ms a minute against "
                         f"the others ({change:+.2f} ms over this {check_s:.0f} s check; the "
                         f"budget is {drift_ms:.2f} ms = {limit('drift_budget'):g}° at 5 Hz): "
                         "the link's delay is changing (adapter, hub, Bluetooth interval)")
            elif float(np.max(np.abs(o))) > budget_ms / 2:
                side = "late" if mean > 0 else "early"
                st.judge(p, "fail", f"its samples are stamped {abs(mean):.2f} ms {side} against "
                         f"the others ({abs(mean) / budget_ms * limit('phase_budget'):.1f}° at "
                         f"5 Hz; the budget between two sensors is {budget_ms:.2f} ms = "
                         f"{limit('phase_budget'):g}°)")
            st.judge(p, "pass", f"within {float(np.max(np.abs(o))) * 1000:.0f} µs of the others")
        st.close(f"every sensor saw the {len(taps)} taps within the budget of "
                 f"{budget_ms:.2f} ms ({limit('phase_budget'):g}° at 5 Hz), no drift")
        return st

    def drive(self) -> Step:
        """Step 4: the motor at the chosen frequency."""
        st = Step("drive", "Drive")
        f_cmd = self.opt.frequency_hz
        st.figures["commanded_hz"] = f_cmd
        self.exciter.set_frequency(f_cmd)
        q = (f"Motor set to {f_cmd:g} Hz and running? (y to measure the drive" if
             self.exciter.manual else f"Plate clear? (y to start the plate at {f_cmd:g} Hz")
        if not self._go_on(q + ", n to stop)"):
            return st
        self.exciter.start()
        started_ns = self.clock.now_ns()
        settle = MOTOR_SETTLE_S
        if self.exciter.manual and self.opt.unattended:
            self.prompter.say(f"Start the motor at {f_cmd:g} Hz now: the drive is measured in "
                              f"{self.opt.manual_start_s + MOTOR_SETTLE_S:g} s.")
            settle += self.opt.manual_start_s
        settling = self._collect(settle)
        recs = self._collect(self.opt.drive_s)
        self.exciter.stop()
        if self.exciter.manual:
            self.prompter.say("Stop the motor now.")
        ok = self._missing(st, recs, 256)
        if "plate" not in ok:
            for p in ok:
                st.judge(p, "warn", "not measured: every sensor is compared with the plate, "
                         "whose record is missing")
            st.close("")
            return st
        moving = float(np.std(recs["plate"].vertical_g()))
        st.figures["plate_rms_g"] = round(moving, 5)
        if moving < limit("plate_moving"):
            st.judge("plate", "fail", f"does not move ({1000 * moving:.1f} mg r.m.s.): "
                     f"is the motor running at {f_cmd:g} Hz?")
            st.close("")
            return st
        f, h_plate, thd = m.drive(recs["plate"], f_cmd)
        t0 = int(recs["plate"].t_ns[0])
        ref = m.at_frequency(_from(recs["plate"], t0), f)
        tol = limit("frequency_tol")
        lock_s, lock_hz = m.runner_lock(m.Record(
            np.concatenate([settling["plate"].t_ns, recs["plate"].t_ns]),
            np.concatenate([settling["plate"].acc, recs["plate"].acc])), f_cmd,
            limit("frequency_tol"), started_ns)
        st.figures.update({"plate_hz": round(f, 4), "plate_amplitude_g": round(abs(h_plate), 4),
                           "runner_would_lock": lock_s is not None,
                           "lock_after_s": None if lock_s is None else round(lock_s, 2),
                           "lock_hz": None if lock_hz is None else round(lock_hz, 4)})
        if abs(f - f_cmd) > tol:
            st.judge("plate", "fail", f"runs at {f:.2f} Hz, not the {f_cmd:g} Hz commanded: the "
                     f"runner would not lock (±{tol:g} Hz). Check the motor's speed setting")
        elif lock_s is None:
            st.judge("plate", "fail", f"the runner's frequency lock did not lock on {f_cmd:g} Hz "
                     "within the drive step: an unsteady motor speed?")
        for p in ok:
            fig = st.sensors[p]
            h = m.at_frequency(_from(recs[p], t0), f)
            ratio = h / ref if abs(ref) > 0 else complex("nan")
            _, _, thd_p = m.drive(recs[p], f_cmd) if p != "plate" else (f, h_plate, thd)
            fig.update({"gain_vs_plate": round(abs(ratio), 4),
                        "phase_vs_plate_deg": round(math.degrees(np.angle(ratio)), 3),
                        "thd": round(thd_p, 4)})
            if p in ("plate", "seat"):
                self._distortion(p, thd_p, st)
            if p in HEAD:
                st.judge(p, "pass", f"{100 * abs(ratio):.1f} % of the plate, resting on the rig")
        st.judge("plate", "pass", f"{f:.3f} Hz, distortion {100 * thd:.1f} %")
        if "seat" in ok and thd > limit("thd_fail"):
            st.judge("seat", "warn", "not compared with the plate: the plate's own record is "
                     "distorted")
        elif "seat" in ok:
            g, ph = st.sensors["seat"]["gain_vs_plate"], st.sensors["seat"]["phase_vs_plate_deg"]
            if abs(g - 1) > limit("seat_gain_tol") or abs(ph) > limit("seat_phase_tol"):
                st.judge("seat", "fail", f"moves {100 * g:.0f} % of the plate, {abs(ph):.1f}° "
                         f"{'late' if ph < 0 else 'early'} (±{100 * limit('seat_gain_tol'):g} %, "
                         f"±{limit('seat_phase_tol'):g}°): it does not follow the plate. Loose "
                         "seat mount or a patch not firmly stuck?")
            else:
                st.judge("seat", "pass", f"follows the plate ({100 * g:.1f} %, {ph:+.2f}°)")
        x = recs["plate"].vertical_g()
        n1 = min(len(x), int(recs["plate"].rate_hz() * 2 / f_cmd))
        st.series["plate_wave"] = [_thin(recs["plate"].t_s[:n1]), _thin(x[:n1])]
        if "seat" in ok:
            xs = recs["seat"].vertical_g()
            ts = (recs["seat"].t_ns - t0) / 1e9
            k = ts <= recs["plate"].t_s[n1 - 1]
            st.series["seat_wave"] = [_thin(ts[k]), _thin(xs[k])]
        st.close(f"the plate runs at {f:.3f} Hz (the runner locks), the seat follows it, "
                 f"distortion {100 * thd:.1f} %")
        return st

    def _distortion(self, p: str, thd: float, st: Step) -> None:
        if thd > limit("thd_fail"):
            st.judge(p, "fail", f"harmonic distortion {100 * thd:.0f} % (limit "
                     f"{100 * limit('thd_fail'):g} %): a loose patch or a rattling mount. "
                     f"Press the patch down, check the {p}'s mounting")
        elif thd > limit("thd_warn"):
            st.judge(p, "warn", f"harmonic distortion {100 * thd:.1f} % (above "
                     f"{100 * limit('thd_warn'):g} %)")

    def devices(self) -> dict[str, str | None]:
        """The device id each placement answered with in the identity step."""
        ident = next((s for s in self.steps if s.name == "identity"), None)
        if ident is None:
            return {}
        return {p: fig.get("device_id") for p, fig in ident.sensors.items()}

    def verdict(self) -> str:
        """The check's verdict: the worst step's; fail when stopped before the end."""
        if self.stopped or len(self.steps) < 4:
            return "fail"
        return worst([s.verdict for s in self.steps])


def _stats(sensor: Any) -> dict[str, Any]:
    s = sensor.decoder.stats
    return {"bytes": s.bytes_seen, "skipped_bytes": s.bytes_skipped,
            "checksum_errors": s.checksum_errors, "frames": s.frames,
            "frames_by_type": dict(s.frames_by_type)}


def _delta(now: dict[str, Any], before: dict[str, Any]) -> dict[str, Any]:
    out = {k: v - before[k] for k, v in now.items() if k != "frames_by_type"}
    out["frames_by_type"] = {t: n - before["frames_by_type"].get(t, 0)
                             for t, n in now["frames_by_type"].items()
                             if n > before["frames_by_type"].get(t, 0)}
    return out


def _from(rec: m.Record, t0_ns: int) -> m.Record:
    return m.Record(rec.t_ns - t0_ns, rec.acc)


def _thin(x: Any, n: int = 400) -> list[float]:
    a = np.asarray(x, dtype=np.float64)
    if len(a) > n:
        a = a[np.linspace(0, len(a) - 1, n).astype(int)]
    return [round(float(v), 6) for v in a]


__all__ = ["LIMITS", "CheckOptions", "Finding", "Prompter", "RigCheck", "Step", "worst"]
