"""STHT against frequency, drawn as a plot in a Rerun 2D view: each location as points, the
model as a line, the hold in progress as a labelled point, with axes, ticks and a legend.

A 2D view rather than a bar chart or a time series: its contents are queried at the time
cursor, so a curve logged on the ``time`` timeline as it grows shows, at any moment of a
session, the curve as it stood then. Points are logged in data units (Hz, |STHT|) under an
entity whose ``Transform3D`` maps them into a fixed plot box, so what a reader of the .rrd
finds at ``<origin>/head`` is the curve itself.

Used by the live dashboard and by ``analyze --rerun`` alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr

from daq.live.blueprint import BOX_H, BOX_W, COLORS, NAMES
from daq.stream import HEAD_PLACEMENTS

#: marker and line sizes, UI points (negative radius = UI points in Rerun)
_R_HEAD, _R_SENSOR, _R_LIVE, _R_LINE, _R_GRID = -6.0, -4.0, -9.0, -1.6, -0.5

Curve = tuple[Sequence[float], Sequence[float]]  #: (frequencies_hz, |STHT|)


@dataclass(frozen=True)
class FreqAxes:
    """The data range a plot shows: frequency ``f_lo``..``f_hi`` Hz, |STHT| 0..``y_max``."""

    f_lo: float
    f_hi: float
    y_max: float

    @property
    def y_step(self) -> float:
        """Spacing of the |STHT| grid lines."""
        return 0.5 if self.y_max <= 3.0 else 1.0

    def transform(self) -> rr.Transform3D:
        """Data (Hz, |STHT|) -> scene units of the plot box, y up."""
        sx = BOX_W / (self.f_hi - self.f_lo)
        sy = BOX_H / self.y_max
        return rr.Transform3D(translation=[-sx * self.f_lo, BOX_H, 0.0], scale=[sx, -sy, 1.0])

    def frame(self) -> rr.LineStrips2D:
        """The box and the grid lines, in data units."""
        lo, hi, top = self.f_lo, self.f_hi, self.y_max
        strips = [[(lo, 0.0), (hi, 0.0), (hi, top), (lo, top), (lo, 0.0)]]
        strips += [[(lo, y), (hi, y)] for y in self._y_ticks()[1:-1]]
        strips += [[(f, 0.0), (f, top)] for f in self._f_ticks()]
        return rr.LineStrips2D(strips, radii=_R_GRID, colors=COLORS["axes"])

    def labels(self) -> rr.Points2D:
        """Tick numbers and axis names, as labels of invisible points (data units)."""
        # a label hangs below its point: lift each by about half a line
        lift = 0.035 * self.y_max
        below = -0.07 * self.y_max
        left = self.f_lo - 0.07 * (self.f_hi - self.f_lo)
        pos = [(f, below) for f in self._f_ticks()] + [(left, y + lift) for y in self._y_ticks()]
        text = [format(f, "g") for f in self._f_ticks()] + [f"{y:.1f}" for y in self._y_ticks()]
        span = self.f_hi - self.f_lo
        pos += [(self.f_hi + 0.1 * span, below), (left, 1.1 * self.y_max)]
        text += ["frequency (Hz)", "|STHT|"]
        return rr.Points2D(pos, radii=0.0, labels=text, show_labels=True,
                           colors=COLORS["axes"])

    def legend(self, title: str) -> rr.Points2D:
        """A coloured marker per series, stacked right of the box, and the title above it."""
        span = self.f_hi - self.f_lo
        keys = ["head", *HEAD_PLACEMENTS, "model"]
        pos = [(self.f_hi + 0.06 * span, self.y_max * (0.97 - 0.2 * i)) for i in range(len(keys))]
        pos.append((self.f_lo + 0.5 * span, 1.1 * self.y_max))
        return rr.Points2D(pos, radii=[_R_SENSOR] * len(keys) + [0.0],
                           colors=[COLORS[k] for k in keys] + [COLORS["axes"]],
                           labels=[NAMES[k] for k in keys] + [title], show_labels=True)

    def _f_ticks(self) -> list[float]:
        return [float(f) for f in range(math.ceil(self.f_lo), math.floor(self.f_hi) + 1)]

    def _y_ticks(self) -> list[float]:
        n = round(self.y_max / self.y_step)
        return [i * self.y_step for i in range(n + 1)]


def axes_for(freqs_hz: Sequence[float], values: Sequence[float]) -> FreqAxes:
    """Axes that hold every frequency and value with a margin (|STHT| up to at least 1.5)."""
    f = [x for x in freqs_hz if math.isfinite(x)] or [1.0, 5.0]
    step = min(np.diff(sorted(set(f)))) if len(set(f)) > 1 else 0.5
    top = max([1.5, *(1.12 * v for v in values if math.isfinite(v))])
    unit = 0.5 if top <= 3.0 else 1.0
    return FreqAxes(min(f) - step, max(f) + step, math.ceil(top / unit) * unit)


@dataclass(frozen=True)
class LivePoint:
    """The hold in progress: its frequency, the head |STHT| so far and the model's there."""

    frequency_hz: float
    head: float
    model: float | None = None


class CurvePlot:
    """Draws one STHT-vs-frequency plot at ``origin`` through ``log(path, archetype)``.

    The frame is logged again only when the axes or the title change, the curves when they
    do, the point of the hold in progress at every ``draw``.
    ``grid_hz`` are the frequencies the plot must hold (the protocol's), so that the axes do
    not move as points arrive.
    """

    def __init__(self, origin: str, log: Callable[[str, Any], None],
                 grid_hz: Sequence[float] = ()) -> None:
        self.origin = origin
        self._log = log
        self._grid = [float(f) for f in grid_hz]
        self._axes: FreqAxes | None = None
        self._title = ""
        self._drawn: tuple[Any, ...] | None = None  # what the curves were last drawn from

    def forget(self) -> None:
        """Draw everything again at the next ``draw`` (a viewer that joined late may have
        the newest rows only)."""
        self._axes, self._drawn = None, None

    def draw(self, title: str, measured: Mapping[str, Curve], model: Curve | None = None,
             live: LivePoint | None = None) -> None:
        """Log the plot: ``measured`` maps a location (head, forehead, backhead) to its curve."""
        freqs = list(self._grid)
        values: list[float] = []
        for f, v in (*measured.values(), *([model] if model is not None else [])):
            freqs += [float(x) for x in f]
            values += [float(x) for x in v]
        if live is not None:
            freqs.append(live.frequency_hz)
            values.append(live.head)
        axes = axes_for(freqs, values)
        key = (title, tuple((loc, tuple(f), tuple(v)) for loc, (f, v) in measured.items()),
               None if model is None else id(model))
        if key != self._drawn or axes != self._axes:
            self._drawn = key
            self._draw_curves(title, axes, measured, model)
        self._draw_live(live)

    def _draw_curves(self, title: str, axes: FreqAxes, measured: Mapping[str, Curve],
                     model: Curve | None) -> None:
        if axes != self._axes or title != self._title:
            self._axes, self._title = axes, title
            self._log(self.origin, axes.transform())
            self._log(f"{self.origin}/frame", axes.frame())
            self._log(f"{self.origin}/labels", axes.labels())
            self._log(f"{self.origin}/legend", axes.legend(title))
        if model is not None and len(model[0]):
            inside = [(float(f), float(v)) for f, v in zip(*model, strict=True)
                      if axes.f_lo <= f <= axes.f_hi]
            self._log(f"{self.origin}/model", rr.LineStrips2D(
                [inside], radii=_R_LINE, colors=COLORS["model"]))
        for loc in ("head", *HEAD_PLACEMENTS):
            f, v = measured.get(loc, ((), ()))
            self._log(f"{self.origin}/{loc}", rr.Points2D(
                np.column_stack([np.asarray(f, float), np.asarray(v, float)]).reshape(-1, 2),
                radii=_R_HEAD if loc == "head" else _R_SENSOR, colors=COLORS[loc],
                draw_order=30.0 if loc == "head" else 20.0))

    def _draw_live(self, live: LivePoint | None) -> None:
        if live is None:
            self._log(f"{self.origin}/live", rr.Points2D(np.empty((0, 2))))
        else:
            # a large disc under the measured points, and its numbers in dark text beside it
            ref = "" if live.model is None else f" · model {live.model:.2f}"
            span = (self._axes.f_hi - self._axes.f_lo) if self._axes is not None else 4.0
            self._log(f"{self.origin}/live", rr.Points2D(
                [(live.frequency_hz, live.head),
                 (live.frequency_hz + 0.03 * span, live.head)],
                radii=[_R_LIVE, 0.0], colors=[COLORS["head"], (20, 20, 20)],
                labels=["", f"this hold {live.head:.2f}{ref}"], show_labels=True,
                draw_order=10.0))


def model_at(model: Curve | None, frequency_hz: float) -> float | None:
    """The model's |STHT| at ``frequency_hz`` (linear between its grid points), or None."""
    if model is None or not len(model[0]):
        return None
    f = np.asarray(model[0], dtype=np.float64)
    if not f[0] <= frequency_hz <= f[-1]:
        return None
    return float(np.interp(frequency_hz, f, np.asarray(model[1], dtype=np.float64)))
