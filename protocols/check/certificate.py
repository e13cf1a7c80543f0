"""The rig certificate: what ``daq check`` found, as JSON (``--out CERT.json``) and as a
one-page HTML beside it; and how ``daq run --rig-check`` judges a certificate it is given.

The JSON has ``steps`` (each with ``name``, ``verdict``, ``reason``, its ``figures``, the
figures per sensor and the series its plot draws), an overall ``verdict``, the device ids the
check saw, the limits it used, and, for a simulated rig, what such a check does and does not
show (``docs/rig-check.md``).
"""

from __future__ import annotations

import html
import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from protocols.check.limits import LIMITS, limit

FORMAT = "wbv-lab rig certificate"
FORMAT_VERSION = 1

SIMULATED_NOTE = (
    "This check ran on the simulated rig. It shows that the check itself works: that each step "
    "measures what it should, and that each fault the simulator injects (wrong baud, silent "
    "sensor, patch upside down, clock drift, seat not following the plate, ten times the "
    "noise, loose patch) fails its step. It shows nothing about a real WT9011G4K, shaker or "
    "link: their noise, their clocks, their USB or Bluetooth latency and the rig's mechanics "
    "are the simulator's models, not measurements.")
TAP_NOTE = (
    "A tap is one mechanical instant seen by every sensor, so its time in each sensor's record "
    "measures the whole chain from the part's sampling to the host's time stamp: the offsets "
    "and their drift include the USB or Bluetooth latency and the sample-time model's error. "
    "It cannot separate these parts, it measures only while the taps last (a drift that "
    "starts later is not seen), and it is as good as the tap is sharp and the sensors are "
    "coupled to the plate.")


class CertificateError(Exception):
    """A certificate file that cannot be read; the message says why."""


def build(steps: list[dict[str, Any]], verdict: str, *, rig: str, simulated: bool,
          devices: dict[str, str | None], software: str, stopped: str = "",
          options: dict[str, Any] | None = None) -> dict[str, Any]:
    """The certificate as a JSON-ready dict."""
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "made_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "software": software, "rig": rig, "simulated": simulated,
        "verdict": verdict, "stopped": stopped,
        "devices": devices,
        "options": options or {},
        "steps": steps,
        "limits": {k: {"value": v.value, "unit": v.unit} for k, v in LIMITS.items()},
        "notes": {"simulated": SIMULATED_NOTE if simulated else "", "taps": TAP_NOTE},
    }


def write(cert: dict[str, Any], path: Path) -> Path:
    """Write the JSON to ``path`` and the HTML beside it (same name, ``.html``); returns the
    HTML's path."""
    path.write_text(json.dumps(cert, indent=1, allow_nan=False, default=_plain) + "\n",
                    encoding="utf-8")
    page = path.with_suffix(".html")
    page.write_text(render_html(cert), encoding="utf-8")
    return page


def _plain(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return str(v)


def load(path: Path) -> dict[str, Any]:
    """Read a certificate; ``CertificateError`` says what is wrong with the file."""
    try:
        cert = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CertificateError(f"{path}: no such file (make one with daq check RIG --out "
                               f"{path})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CertificateError(f"{path}: not a rig certificate: {exc}") from None
    if not isinstance(cert, dict) or cert.get("format") != FORMAT:
        raise CertificateError(f"{path}: not a rig certificate of daq check")
    return cert


def assess(cert: dict[str, Any] | None, rig_devices: dict[str, str], *,
           now: datetime | None = None) -> list[str]:
    """What ``daq run`` warns about a certificate: missing, failed, too old, or made with other
    device ids than the rig's (``rig_devices``: placement -> id)."""
    if cert is None:
        return ["no rig check given (--rig-check CERT.json): nothing shows that these sensors "
                "give numbers worth recording; run `daq check RIG --out CERT.json` first"]
    out: list[str] = []
    if cert.get("verdict") == "fail":
        bad = [f"{s['name']}: {s['reason']}" for s in cert.get("steps", [])
               if s.get("verdict") == "fail"]
        out.append("the rig check FAILED" + (f" ({'; '.join(bad)})" if bad else
                                            f" ({cert.get('stopped') or 'incomplete'})"))
    try:
        made = datetime.fromisoformat(str(cert.get("made_at")))
    except ValueError:
        made = None
    age_h = ((now or datetime.now(UTC)) - made).total_seconds() / 3600 if made else math.inf
    if age_h > limit("certificate_age"):
        out.append(f"the rig check is {age_h:.0f} h old (older than "
                   f"{limit('certificate_age'):g} h): check the rig again")
    devices = cert.get("devices") or {}
    other = [f"{p} {devices.get(p)} (now {d})" for p, d in rig_devices.items()
             if devices.get(p) and d and str(devices.get(p)).upper() != d.upper()]
    if other:
        out.append("the rig check was made with other sensors: " + ", ".join(other))
    return out


def metadata(cert: dict[str, Any] | None, path: Path | None,
             warnings: list[str]) -> dict[str, str]:
    """The session's ``rig_check`` metadata record (strings only): the verdict, when, each
    step's verdict and reason, the warnings, and the certificate itself."""
    if cert is None:
        return {"status": "missing", "warnings": " | ".join(warnings)}
    md = {"status": "given", "file": str(path or ""), "verdict": str(cert.get("verdict")),
          "made_at": str(cert.get("made_at")), "rig": str(cert.get("rig")),
          "simulated": str(bool(cert.get("simulated"))).lower(),
          "warnings": " | ".join(warnings)}
    for s in cert.get("steps", []):
        md[f"step.{s['name']}"] = f"{s['verdict']}: {s['reason']}"
    for p, d in (cert.get("devices") or {}).items():
        md[f"device.{p}"] = str(d)
    lean = {k: v for k, v in cert.items() if k != "steps"}
    lean["steps"] = [{k: v for k, v in s.items() if k != "series"} for s in cert["steps"]]
    md["certificate_json"] = json.dumps(lean, separators=(",", ":"), default=_plain)
    return md


# --- the page ----------------------------------------------------------------------------------

_COLOURS = {"pass": "#1a7f37", "warn": "#9a6700", "fail": "#cf222e"}
_PLACE_COLOURS = {"forehead": "#1f77b4", "backhead": "#ff7f0e", "seat": "#2ca02c",
                  "plate": "#7f7f7f"}


def _badge(verdict: str) -> str:
    c = _COLOURS.get(verdict, "#57606a")
    return f'<span class="badge" style="background:{c}">{html.escape(verdict.upper())}</span>'


def _cell(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(_cell(x) for x in v)
    return html.escape(str(v))


_COLUMNS = {
    "identity": [("device_id", "device id"), ("firmware", "firmware"), ("framing", "framing"),
                 ("baud", "sensor baud"), ("host_baud", "host baud"),
                 ("configured_hz", "rate set, Hz"),
                 ("delivered_hz", "rate got, Hz"), ("bandwidth_hz", "bandwidth, Hz"),
                 ("checksum_errors", "bad sums"), ("skipped_bytes", "skipped bytes")],
    "still": [("gravity_g", "|g|, g"), ("gravity_axis", "gravity on"),
              ("expected_gravity", "expected"), ("from_expected_deg", "off expected, °"),
              ("noise_density_ug_rthz", "noise x, y, z µg/√Hz"),
              ("bandwidth_hz", "bandwidth, Hz"), ("drops", "drops"),
              ("gaps", "gaps")],
    "sync": [("taps_seen", "taps seen"), ("offset_ms", "offset, ms"),
             ("worst_offset_ms", "worst, ms"), ("drift_ms_per_min", "drift, ms/min")],
    "drive": [("gain_vs_plate", "gain vs plate"), ("phase_vs_plate_deg", "phase vs plate, °"),
              ("thd", "distortion")],
}


def _table(step: dict[str, Any]) -> str:
    cols = _COLUMNS.get(step["name"], [])
    head = "".join(f"<th>{html.escape(t)}</th>" for _, t in cols)
    rows = []
    for p, fig in step.get("sensors", {}).items():
        cells = "".join(f"<td>{_cell(fig.get(k))}</td>" for k, _ in cols)
        reason = html.escape(str(fig.get("reason", "")))
        rows.append(f"<tr><th>{html.escape(p)}</th><td>{_badge(fig.get('verdict', 'pass'))}"
                    f"</td>{cells}<td class='why'>{reason}</td></tr>")
    return (f"<table><tr><th>sensor</th><th>verdict</th>{head}<th>why</th></tr>"
            f"{''.join(rows)}</table>")


def _figure(step: dict[str, Any], cert: dict[str, Any]) -> str:
    """The step's plot as an inline PNG, or "" when it has nothing to draw."""
    import base64
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = step.get("series") or {}
    if not s:
        return ""
    fig, ax = plt.subplots(figsize=(6.4, 2.2), dpi=100)
    if step["name"] == "still" and s.get("psd"):
        for p, (f, d) in s["psd"].items():
            ax.loglog(f, d, label=p, color=_PLACE_COLOURS.get(p), lw=1)
        ax.axhline(step["figures"].get("noise_limit_ug_rthz", 0), color=_COLOURS["fail"],
                   ls="--", lw=1, label="limit")
        ax.set_xlabel("frequency, Hz")
        ax.set_ylabel("µg/√Hz")
    elif step["name"] == "sync" and s.get("offsets_ms"):
        for p, o in s["offsets_ms"].items():
            ax.plot(s["taps_s"], [math.nan if v is None else v for v in o], "o-", label=p,
                    color=_PLACE_COLOURS.get(p), ms=4, lw=1)
        half = step["figures"]["budget_ms"] / 2
        ax.axhspan(-half, half, color="#dafbe1", zorder=0, label="budget")
        ax.set_xlabel("tap time, s")
        ax.set_ylabel("offset, ms")
    elif step["name"] == "drive" and s.get("plate_wave"):
        ax.plot(*s["plate_wave"], label="plate", color=_PLACE_COLOURS["plate"], lw=1.2)
        if s.get("seat_wave"):
            ax.plot(*s["seat_wave"], label="seat", color=_PLACE_COLOURS["seat"], lw=1, ls="--")
        ax.set_xlabel("time, s")
        ax.set_ylabel("vertical, g")
    else:
        plt.close(fig)
        return ""
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=5, loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode()
    return f'<img alt="{html.escape(step["title"])}" src="data:image/png;base64,{data}">'


_STEP_FIGURES = {
    "sync": lambda f: (f"{f.get('taps_found', 0)} taps; budget {f.get('budget_ms', 0):.2f} ms "
                       f"between any two sensors ({f.get('budget_deg_at_5hz', 0):g}° at 5 Hz); "
                       f"worst spread {f.get('worst_spread_ms', math.nan):.3f} ms"),
    "drive": lambda f: (f"commanded {f.get('commanded_hz', math.nan):g} Hz, plate "
                        f"{f['plate_hz']:.3f} Hz, {f['plate_amplitude_g']:.3f} g; the runner's "
                        "frequency lock " + (f"locks {f['lock_after_s']:g} s after the start, "
                                             f"at {f['lock_hz']:.3f} Hz"
                                             if f.get("runner_would_lock") else "does NOT lock")
                        if "plate_hz" in f else
                        f"commanded {f.get('commanded_hz', math.nan):g} Hz; the plate's "
                        "frequency was not measured"),
}


def render_html(cert: dict[str, Any]) -> str:
    """The one-page HTML of a certificate."""
    parts = []
    for s in cert["steps"]:
        line = _STEP_FIGURES.get(s["name"])
        extra = f"<p class='figs'>{html.escape(line(s['figures']))}</p>" if line and \
            s.get("figures") else ""
        parts.append(f"<section><h2>{html.escape(s['title'])} {_badge(s['verdict'])}</h2>"
                     f"<p class='reason'>{html.escape(s['reason'])}</p>{extra}"
                     f"<div class='row'>{_table(s)}{_figure(s, cert)}</div></section>")
    sim = cert.get("notes", {}).get("simulated")
    banner = f"<p class='sim'><b>Simulated rig.</b> {html.escape(sim)}</p>" if sim else ""
    devices = ", ".join(f"{p} {d or '—'}" for p, d in cert.get("devices", {}).items())
    stopped = (f"<p class='reason'>Stopped: {html.escape(cert['stopped'])}</p>"
               if cert.get("stopped") else "")
    todo = [f"<li><b>{_e(s['title'])}</b>: {_e(s['reason'])}</li>" for s in cert["steps"]
            if s["verdict"] == "fail"]
    if todo:
        stopped += f"<p><b>Fix before a session, then check again:</b></p><ul>{''.join(todo)}</ul>"
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Rig check {_e(cert['verdict'])}</title>
<style>
body {{ font: 13px/1.35 system-ui, sans-serif; margin: 16px 24px; color: #1f2328;
        max-width: 1240px; }}
h1 {{ font-size: 20px; margin: 0 0 4px; }} h2 {{ font-size: 15px; margin: 10px 0 2px; }}
.badge {{ color: #fff; border-radius: 4px; padding: 1px 7px; font-size: 12px; }}
h1 .badge {{ font-size: 16px; }}
table {{ border-collapse: collapse; font-size: 12px; margin-right: 10px; }}
td, th {{ border-bottom: 1px solid #d0d7de; padding: 2px 6px; text-align: left; }}
td.why {{ max-width: 380px; }}
.row {{ display: flex; align-items: flex-start; flex-wrap: wrap; }}
.reason {{ margin: 2px 0; }} .figs {{ margin: 2px 0; color: #57606a; }}
.sim {{ background: #fff8c5; border: 1px solid #d4a72c; padding: 6px 10px; }}
.meta, .note {{ color: #57606a; }}
img {{ max-width: 640px; }}
</style></head><body>
<h1>Rig check {_badge(cert['verdict'])}</h1>
<p class="meta">rig {_e(cert['rig'])} · made {_e(cert['made_at'])} · software
{_e(cert['software'])} · sensors: {_e(devices)}</p>
{banner}{stopped}
{''.join(parts)}
<p class="note">{_e(cert.get('notes', {}).get('taps', ''))}</p>
<p class="note">Limits: docs/rig-check.md. The JSON beside this page holds every figure.</p>
</body></html>
"""


def _e(v: Any) -> str:
    return html.escape(str(v))
