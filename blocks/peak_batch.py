"""The peak detector over a batch of cases (:mod:`blocks.batch`): the scans between events as arrays.

Inside a detection window a scan of :meth:`blocks.peak_detector.PeakDetector.step` differentiates,
updates the noise estimate or the running maximum and trough of the two searches, the overshoot,
the IAE and the error envelope — arithmetic. Everything else is an event: a setpoint change, an
onset, a peak, a trough that ends a ripple into a second peak, a half-cycle of the error, the end of
the window, a bad or missing sample, a history still filling. Whether a scan of a case has one is
decided from the state before the scan and this scan's derivatives, before anything changes; such a
case runs the scalar ``step`` on its state taken out of the arrays (:meth:`PeakBatch.row`) and
put back (:meth:`PeakBatch.put`). The rest take the same operations, in the same order, as arrays.

The derivative history is the scalar state's deque, right-aligned in a ``(B, n + 1)`` array with
its length beside it. ``sum`` over it is Python's left-to-right sum, so the arrays add the columns
in that order (Python 3.12's ``sum`` compensates; then the two differ in the last bit only).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from blocks.batch import ALL, Rows, case_inputs, mask, split
from blocks.peak_events import EV_DONE, EV_FIRST_PEAK, EV_ONSETS, EV_SECOND_PEAK
from blocks.peak_search import NONE, PeakTrack

if TYPE_CHECKING:
    from blocks.peak_detector import PeakDetector, PeakDetectorState


_BAD_BIT = 0x80000000
_TRACK = tuple(f.name for f in fields(PeakTrack))
_SKIP = {"y_hist", "yhat_hist", "ty", "tyhat"}


class PeakBatch:
    """Every case's detector state as arrays: one per scalar field, one per field of each search
    (``ty_phase``, ``tyhat_cand``, …), and the two histories with their common length.

    The arrays of one type are the rows of one table, ``(fields, B)``, so that a case's state goes
    out (:meth:`row`) and back (:meth:`put`) as one column per type, not one item per field.
    """

    def __init__(self, states: Sequence[PeakDetectorState], history: int) -> None:
        if not states:
            raise ValueError("a batch needs at least one case")
        self.size = len(states)
        self.history = history
        first = states[0]
        self.cls = type(first)
        scalars = [f.name for f in fields(first) if f.name not in _SKIP]
        values: dict[str, list[Any]] = {n: [getattr(s, n) for s in states] for n in scalars}
        for t in ("ty", "tyhat"):
            for n in _TRACK:
                values[f"{t}_{n}"] = [getattr(getattr(s, t), n) for s in states]
        # Grouped by the type of the first case's value: float, int or bool.
        self._groups: list[tuple[tuple[str, ...], np.ndarray]] = []
        self.a: dict[str, np.ndarray] = {}
        for kind in (float, int, bool):
            names = tuple(n for n, v in values.items() if type(v[0]) is kind)
            table = np.array([values[n] for n in names], dtype=kind).reshape(len(names), self.size)
            self._groups.append((names, table))
            self.a.update(zip(names, table, strict=True))
        # Where put reads each array's value: the state itself ("") or one of its searches.
        self._owner = {n: "" for n in scalars} | {f"{t}_{n}": t for t in ("ty", "tyhat") for n in _TRACK}
        self._attr = {n: n for n in scalars} | {f"{t}_{n}": n for t in ("ty", "tyhat") for n in _TRACK}
        if len(self.a) != len(values):
            raise TypeError(f"{self.cls.__name__}: a field that is not a float, an int or a bool")
        self.y_hist = np.zeros((self.size, history))
        self.yhat_hist = np.zeros((self.size, history))
        self.hist_len = np.zeros(self.size, dtype=np.int64)
        for i, s in enumerate(states):
            self._put_history(i, s)

    def _put_history(self, i: int, s: PeakDetectorState) -> None:
        n = len(s.y_hist)
        self.hist_len[i] = n
        if n:
            self.y_hist[i, self.history - n :] = s.y_hist
            self.yhat_hist[i, self.history - n :] = s.yhat_hist

    def row(self, i: int) -> PeakDetectorState:
        """Case ``i``'s scalar state (a new object; :meth:`put` stores it back)."""
        kw: dict[str, Any] = {}
        for names, table in self._groups:
            kw.update(zip(names, table[:, i].tolist(), strict=True))
        for t in ("ty", "tyhat"):
            kw[t] = PeakTrack(**{n: kw.pop(f"{t}_{n}") for n in _TRACK})
        n = int(self.hist_len[i])
        h = self.history
        kw["y_hist"] = deque(self.y_hist[i, h - n :].tolist(), maxlen=h)
        kw["yhat_hist"] = deque(self.yhat_hist[i, h - n :].tolist(), maxlen=h)
        state: PeakDetectorState = self.cls(**kw)
        return state

    def put(self, i: int, s: PeakDetectorState) -> None:
        tracks = {"": s, "ty": s.ty, "tyhat": s.tyhat}
        for names, table in self._groups:
            table[:, i] = [getattr(tracks[self._owner[n]], self._attr[n]) for n in names]
        self._put_history(i, s)


@dataclass(slots=True)
class _Look:
    """This scan's samples and what follows from them and the state, before anything changes."""

    y: np.ndarray
    yhat: np.ndarray
    sp: np.ndarray
    yp_raw: np.ndarray
    yp: np.ndarray
    yhatp: np.ndarray
    k_new: np.ndarray
    follow: np.ndarray
    y_bar: np.ndarray
    abs_e: np.ndarray
    event: np.ndarray
    watch: np.ndarray
    crossed: np.ndarray
    grow: np.ndarray


def step_batch(det: PeakDetector, st: PeakBatch, inputs: Any) -> dict[str, Any]:
    """One scan of every case (see the module docstring); the outputs."""
    look = _look(det, st, inputs)

    def scalar(i: int) -> dict[str, Any]:
        s = st.row(i)
        out, s = det.step(s, case_inputs(inputs, i))
        st.put(i, s)
        return out

    return split(st.size, ~look.event, lambda rows: _quiet(det, st, look, rows), scalar, det.OUTPUTS)


def _look(det: PeakDetector, st: PeakBatch, inputs: Any) -> _Look:
    """The derivatives as ``_differentiate`` gives them once this scan's sample is in the history,
    and which cases have an event this scan."""
    a = st.a
    size = st.size
    y = np.broadcast_to(np.asarray(inputs["y"], dtype=float), (size,))
    yhat = np.broadcast_to(np.asarray(inputs["yhat"], dtype=float), (size,))
    sp = np.broadcast_to(np.asarray(inputs["sp"], dtype=float), (size,))
    y_ok = mask((np.asarray(inputs["y_status"]) & _BAD_BIT) == 0, size) & np.isfinite(y) & np.isfinite(yhat)
    yp_raw = (y - st.y_hist[:, 1]) * det._deriv_scale
    yhatp_raw = (yhat - st.yhat_hist[:, 1]) * det._deriv_scale
    sp_last = a["sp_last"]
    sp_change = np.isfinite(sp) & np.isfinite(sp_last) & (np.abs(sp - sp_last) > det.sp_change_min)
    active = a["active"]
    k_new = a["k"] + 1
    sgn = a["direction"]
    yp = sgn * yp_raw
    yhatp = sgn * yhatp_raw
    follow = active & a["valid"]
    event = ~y_ok | (st.hist_len != st.history) | sp_change
    # The error envelope, with this scan's mean (the history's last n samples: this one included).
    y_bar = _mean(st.y_hist, y, st.history, det.smooth_n)
    dr = a["dr"]
    e = sgn * (a["r"] - y_bar)
    abs_e = np.abs(e)
    # DivergenceWatch.watch: a half-cycle ends (crossed) or the error is beyond the runaway bound;
    # only the pulse it may send is an event.
    crossed = a["e_sign"] * e < -(det._half_band * dr)
    runaway = abs_e > det.runaway * dr
    watch = (dr > 0.0) & (crossed | runaway)
    amp = a["e_amp"]
    counted = (a["halves"] >= 1) & np.isfinite(a["amp_prev2"]) & (amp > det.diverge_min * dr)
    undamped = amp >= det.diverge_ratio * a["amp_prev2"]
    grow = np.where(counted, np.where(undamped, a["grow_count"] + 1, 0), a["grow_count"])
    unsent = ~a["diverge_sent"]
    event |= watch & unsent & (runaway | (crossed & (grow >= 2)))
    return _Look(y, yhat, sp, yp_raw, yp, yhatp, k_new, follow, y_bar, abs_e, event, watch, crossed, grow)


def _quiet(det: PeakDetector, st: PeakBatch, look: _Look, rows: Rows) -> dict[str, Any]:
    """The scan of the cases ``rows``, none with an event: the same operations as ``step``."""
    a = st.a
    for hist, new in ((st.y_hist, look.y[rows]), (st.yhat_hist, look.yhat[rows])):
        block = hist[rows]
        block[:, :-1] = block[:, 1:]
        block[:, -1] = new
        if rows is not ALL:
            hist[rows] = block
    act = a["active"][rows]
    # The noise estimate between transients: a robust EWMA seeded by the first sample.
    ypr = look.yp_raw[rows]
    nv = a["noise_var"][rows]
    sq = ypr * ypr
    idle = ~act
    seed = idle & (nv == 0.0)
    blend = idle & ~seed & (sq < 16.0 * nv)
    nv_new = np.where(seed, sq, np.where(blend, nv + det.noise_alpha * (sq - nv), nv))
    a["noise_var"][rows] = nv_new
    a["noise"][rows] = np.where(seed | blend, np.sqrt(nv_new), a["noise"][rows])
    spr = look.sp[rows]
    a["sp_last"][rows] = np.where(np.isfinite(spr), spr, a["sp_last"][rows])
    vp, vhp = look.yp[rows], look.yhatp[rows]
    k = np.where(act, look.k_new[rows], a["k"][rows])
    a["k"][rows] = k
    fol = look.follow[rows]
    moved = _advance_track(det, a, "ty", vp, k, fol, rows)
    moved |= _advance_track(det, a, "tyhat", vhp, k, fol, rows)
    found = _both_found(a, moved, rows)
    # Overshoot and IAE inside the window.
    dr = a["dr"][rows]
    err = a["r"][rows] - look.y_bar[rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        e_rel = a["direction"][rows] * -err / dr
        over = a["overshoot"][rows]
        a["overshoot"][rows] = np.where(act, np.maximum(over, e_rel), over)
        a["iae"][rows] = np.where(act, a["iae"][rows] + np.abs(err) * det.ts_s / dr, a["iae"][rows])
    # The end of the window.
    end = act & (k + 1 >= det.window_n)
    a["active"][rows] = act & ~end
    found |= np.where(end, EV_DONE, 0)
    _envelope(a, look, rows)
    out: dict[str, Any] = {
        "yp": vp,
        "yhatp": vhp,
        "sp_change": False,
        "onsets": (found & EV_ONSETS) != 0,
        "first_peak": (found & EV_FIRST_PEAK) != 0,
        "second_peak": (found & EV_SECOND_PEAK) != 0,
        "done": end,
        "complete": end.copy(),
        "diverging": False,
        "events": found,
    }
    for port, field_ in _STATE_OUTPUTS:
        out[port] = a[field_][rows].copy()
    return out


def _both_found(a: dict[str, np.ndarray], moved: np.ndarray, rows: Rows) -> np.ndarray:
    """``PeakDetector._both_found`` where a search moved: the events for what both searches now
    know and was not announced yet."""
    ty_onset, tyhat_onset = a["ty_onset"][rows], a["tyhat_onset"][rows]
    onsets = moved & ~a["onsets_sent"][rows] & (ty_onset != NONE) & (tyhat_onset != NONE)
    diff = tyhat_onset - ty_onset
    # With noise, the onset of y′ is uncertain by a sample (PeakDetector._onset_difference).
    diff = np.where((a["noise"][rows] > 0.0) & (np.abs(diff) <= 1), 0, diff)
    a["n_detected"][rows] = np.where(onsets, diff, a["n_detected"][rows])
    a["onsets_sent"][rows] |= onsets
    ty_phase, tyhat_phase = a["ty_phase"][rows], a["tyhat_phase"][rows]
    first = moved & ~a["first_sent"][rows] & (ty_phase >= 2) & (tyhat_phase >= 2)
    a["first_sent"][rows] |= first
    second = moved & ~a["second_sent"][rows] & (ty_phase >= 3) & (tyhat_phase >= 3)
    a["second_sent"][rows] |= second
    found: np.ndarray = np.where(onsets, EV_ONSETS, 0) | np.where(first, EV_FIRST_PEAK, 0)
    return found | np.where(second, EV_SECOND_PEAK, 0)


def _envelope(a: dict[str, np.ndarray], look: _Look, rows: Rows) -> None:
    """The error envelope of the scans without an event: a half-cycle's end moves the amplitudes
    along, as ``DivergenceWatch.watch`` does; otherwise the running extreme grows."""
    abs_e = look.abs_e[rows]
    amp = a["e_amp"][rows]
    watch = look.watch[rows]
    turn = watch & look.crossed[rows]
    halves = a["halves"][rows]
    shift = turn & (halves >= 1)
    a["amp_prev2"][rows] = np.where(shift, a["amp_prev"][rows], a["amp_prev2"][rows])
    a["amp_prev"][rows] = np.where(shift, amp, a["amp_prev"][rows])
    a["grow_count"][rows] = np.where(turn, look.grow[rows], a["grow_count"][rows])
    a["e_sign"][rows] = np.where(turn, -a["e_sign"][rows], a["e_sign"][rows])
    a["halves"][rows] = np.where(turn, halves + 1, halves)
    # Beyond the runaway bound without a crossing (the pulse was sent already): the extreme grows.
    grows = np.where(watch, ~turn, a["dr"][rows] > 0.0) & (abs_e > amp)
    a["e_amp"][rows] = np.where(turn | grows, abs_e, amp)


_STATE_OUTPUTS = (
    ("active", "active"),
    ("valid", "valid"),
    ("n_detected", "n_detected"),
    ("y1", "ty_peak1"),
    ("yhat1", "tyhat_peak1"),
    ("y2", "ty_peak2"),
    ("yhat2", "tyhat_peak2"),
    ("direction", "direction"),
    ("overshoot", "overshoot"),
    ("iae", "iae"),
    ("noise", "noise"),
    ("y_onset_k", "ty_onset"),
    ("yhat_onset_k", "tyhat_onset"),
    ("y1_k", "ty_peak1_k"),
    ("yhat1_k", "tyhat_peak1_k"),
    ("y2_k", "ty_peak2_k"),
    ("yhat2_k", "tyhat_peak2_k"),
)
"""The outputs a scan without an event takes from the state: (port, array)."""


def _mean(hist: np.ndarray, y: np.ndarray, h: int, n: int) -> np.ndarray:
    """(sum(history after the push) − its oldest) / n, summed left to right as Python's ``sum``."""
    total = hist[:, 1].copy()
    for j in range(2, h):
        total += hist[:, j]
    total += y
    mean: np.ndarray = (total - hist[:, 1]) / n
    return mean


def _advance_track(
    det: PeakDetector,
    a: dict[str, np.ndarray],
    t: str,
    v: np.ndarray,
    k: np.ndarray,
    fol: np.ndarray,
    rows: Rows,
) -> np.ndarray:
    """:meth:`blocks.peak_search.PeakSearch.first` / ``second`` for every case of ``rows`` that
    follows a transient; where each returns True (it found an onset or a peak)."""
    phase = a[f"{t}_phase"][rows]
    cand = a[f"{t}_cand"][rows]
    cand_k = a[f"{t}_cand_k"][rows]
    peak1 = a[f"{t}_peak1"][rows]
    # Phase 0: the onset. Phase 1: a new running maximum, or the first peak confirmed.
    onset = fol & (phase == 0) & (v > a["thr_onset"][rows])
    rise1 = fol & (phase == 1) & (v > cand)
    peak = (
        fol
        & (phase == 1)
        & ~(v > cand)
        & (cand > a["thr_peak"][rows])
        & (v < cand - np.maximum(det.prominence * cand, a["prom"][rows]))
    )
    # Phase 2, early enough for a second peak: the trough, a rise out of it, a new maximum, the
    # second peak confirmed or a ripple.
    early = fol & (phase == 2) & (k <= det._second_n)
    rising = a[f"{t}_rising"][rows]
    trough = a[f"{t}_trough"][rows]
    prom2 = np.maximum(det.prominence * peak1, a["prom"][rows])
    lower = early & ~rising & (v < trough)
    start = early & ~rising & ~(v < trough) & (v > trough + prom2)
    higher = early & rising & (v > cand)
    fall = early & rising & ~(v > cand) & (v < cand - prom2)
    second = fall & (cand > det.second_peak_min * peak1)
    ripple = fall & ~second
    new_max = onset | rise1 | start | higher
    a[f"{t}_phase"][rows] = np.where(onset, 1, np.where(peak, 2, np.where(second, 3, phase)))
    a[f"{t}_onset"][rows] = np.where(onset, k, a[f"{t}_onset"][rows])
    a[f"{t}_peak1"][rows] = np.where(peak, cand, peak1)
    a[f"{t}_peak1_k"][rows] = np.where(peak, cand_k, a[f"{t}_peak1_k"][rows])
    a[f"{t}_peak2"][rows] = np.where(second, cand, a[f"{t}_peak2"][rows])
    a[f"{t}_peak2_k"][rows] = np.where(second, cand_k, a[f"{t}_peak2_k"][rows])
    a[f"{t}_cand"][rows] = np.where(new_max, v, np.where(peak | ripple, -math.inf, cand))
    a[f"{t}_cand_k"][rows] = np.where(new_max, k, cand_k)
    a[f"{t}_trough"][rows] = np.where(lower | ripple | peak, v, trough)
    a[f"{t}_rising"][rows] = ~peak & (rising | start) & ~ripple
    moved: np.ndarray = onset | peak | second
    return moved
