"""Seat-to-head transmissibility estimators on one trial's steady window.

``peak_ratio`` is the study's method (kept for comparability); ``lockin`` and ``h1`` are the
unbiased estimators reported beside it; ``rms_ratio`` is only a cross-check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from daq.dsp.signals import lockin_complex

#: The estimators, in report order.
ESTIMATORS: tuple[str, ...] = ("peak_ratio", "lockin", "h1")


@dataclass(frozen=True)
class H1Estimate:
    """H1 transfer estimate at the drive frequency, with the coherence γ² there."""

    h: complex
    coherence: float
    f_bin_hz: float


def head_stht(forehead: float, backhead: float) -> float:
    """The study's head STHT: the mean of the forehead's and the back of the head's STHT.

    The mean of the two sensors' values (of one estimator), not the ratio of their averaged
    signals: the one definition of "head" for the live dashboard and the analysis.
    """
    return 0.5 * (forehead + backhead)


def peak_ratio(head: ArrayLike, seat: ArrayLike) -> float:
    """The study's STHT: ``max|head| / max|seat|`` (dimensionless, biased toward 1 by noise)."""
    h = np.asarray(head, np.float64)
    s = np.asarray(seat, np.float64)
    return float(np.max(np.abs(h)) / np.max(np.abs(s)))


def lockin_ratio(head: ArrayLike, t_head_s: ArrayLike, seat: ArrayLike, t_seat_s: ArrayLike,
                 f_hz: float) -> complex:
    """Complex STHT head/seat from least-squares sine fits at ``f_hz``, each on its own time base.

    ``abs()`` is the transmissibility, ``np.angle()`` the head phase relative to the seat (rad).
    """
    return lockin_complex(head, t_head_s, f_hz) / lockin_complex(seat, t_seat_s, f_hz)


def h1(seat: ArrayLike, head: ArrayLike, fs_hz: float, f_hz: float,
       cycles_per_segment: int = 4) -> H1Estimate:
    """H1 estimate ``Gxy / Gxx`` at the drive frequency, with coherence ``γ²``.

    Both signals are on one time base at ``fs_hz``. Segments span a whole number of drive
    cycles (at least ``cycles_per_segment`` and 2 s; in a window too short for 3 such segments,
    as many whole cycles as leave 3), so the drive falls on a bin (``f_bin_hz``, within half a
    sample per segment of ``f_hz``); Hann window, 50 % overlap.
    """
    x = np.asarray(seat, np.float64)
    y = np.asarray(head, np.float64)
    per = fs_hz / f_hz
    cycles = max(cycles_per_segment, int(np.ceil(2.0 * f_hz)))
    if round(cycles * per) * 2 > x.size:  # fewer than 3 segments: coherence trivially near 1
        cycles = max(1, int(x.size / (2 * per)))
    nper = round(cycles * per)
    k = cycles  # the drive's bin: whole cycles per segment
    # Only the drive's bin is used, so each segment's DFT is one dot product: the same
    # numbers as scipy.signal.csd/welch (periodic Hann, constant detrend, 50 % overlap,
    # averaged) at that bin, without three full STFTs. Their common scaling cancels.
    sx, sy = _segment_bin(x, nper, k), _segment_bin(y, nper, k)
    gxy = complex(np.sum(np.conj(sx) * sy))
    gxx = float(np.sum(np.abs(sx) ** 2))
    gyy = float(np.sum(np.abs(sy) ** 2))
    coh = abs(gxy) ** 2 / (gxx * gyy) if gxx * gyy > 0 else 0.0
    return H1Estimate(h=gxy / gxx if gxx > 0 else complex("nan"), coherence=coh,
                      f_bin_hz=k * fs_hz / nper)


def periodic_hann(n: int) -> NDArray[np.float64]:
    """The periodic Hann window of ``n`` >= 2 samples: ``scipy.signal.get_window("hann", n)``
    to the bit (a test compares them), without importing scipy.signal (~0.8 s of every
    ``analyze``'s start on a busy machine)."""
    return (0.5 + 0.5 * np.cos(np.linspace(-np.pi, np.pi, n + 1)))[:-1]


def _segment_bin(x: NDArray[np.float64], nper: int, k: int) -> NDArray[np.complex128]:
    """DFT bin ``k`` of each Hann-windowed, mean-removed segment (length ``nper``, 50 % step)."""
    step = nper - nper // 2
    nseg = (x.size - nper) // step + 1
    kern = periodic_hann(nper) * np.exp(-2j * np.pi * k * np.arange(nper) / nper)
    # Real products on a strided view: a complex matmul would first copy the segments.
    segs = np.lib.stride_tricks.sliding_window_view(x, nper)[::step][:nseg]
    re, im = segs @ kern.real, segs @ kern.imag
    out: NDArray[np.complex128] = (re + 1j * im) - segs.mean(axis=1) * kern.sum()
    return out


def rms_ratio(head: ArrayLike, seat: ArrayLike) -> float:
    """Broadband r.m.s. ratio head/seat (includes noise and harmonics: a cross-check only)."""
    h = np.asarray(head, np.float64)
    s = np.asarray(seat, np.float64)
    return float(np.sqrt(np.mean((h - h.mean()) ** 2) / np.mean((s - s.mean()) ** 2)))


def harmonic_residual(x: ArrayLike, t_s: ArrayLike, f_hz: float,
                      n_harmonics: int = 3) -> NDArray[np.float64]:
    """``x`` minus its least-squares fit at ``f_hz`` and its first harmonics (artefact check).

    ``x`` may hold several signals on the one time base, one per row: they share the fit's
    design, which is built once.
    """
    xa = np.asarray(x, np.float64)
    ta = np.asarray(t_s, np.float64)
    rows = [np.ones_like(ta)]
    for k in range(1, n_harmonics + 1):
        w = 2 * np.pi * k * f_hz * ta
        rows += [np.cos(w), np.sin(w)]
    design = np.stack(rows)
    # Normal equations by einsum: the columns are near-orthogonal over the window, and a
    # tall SVD-based lstsq cost ~5x more per trial.
    gram = np.einsum("in,jn->ij", design, design)
    coef = np.linalg.solve(gram, np.einsum("in,...n->i...", design, xa))
    out: NDArray[np.float64] = xa - np.einsum("i...,in->...n", coef, design)
    return out
