"""Why an asked-for (vehicle, frame) has no prediction, in words a user can act on: the vehicle is not in
the file, not present at that frame, its row was dropped by cleaning (which rule, which column), or its
track has less than 3 s of history there (and why it starts where it does). ``Predictor`` and the
streaming predictor put these entries in a result's ``skipped``.
"""

from __future__ import annotations

from collections import Counter
from functools import partial
from typing import Any, Callable, Sequence

import numpy as np

from trajpool.constants import HIST_FRAMES, RAW_RATE_HZ
from trajpool.data.cleaning import MAX_GAP, _first_violation, _impossible
from trajpool.data.tracks import TrackTable

# the unit each checked column is in, for the words of a dropped row
SI_UNITS = {"x": "m", "y": "m", "speed": "m/s", "accel": "m/s²", "length": "m", "width": "m", "lane": ""}


def explain_skips(raw: TrackTable, table: TrackTable, pairs: np.ndarray, vehicles: Sequence[int] | None,
                  triples: np.ndarray, own: Callable[[int, int], float]) -> list[dict[str, Any]]:
    """Per asked-for (vehicle, frame) without a prediction: {recording, vehicle, frame, reason, detail, …}.

    ``raw``: the table as read, ``table``: cleaned; ``own(recording, frame)`` the frame number the user
    sees. Asked for: ``vehicles`` at every pair (a vehicle in no recording: ``not_in_file`` once per
    frame), else every vehicle with a row at a pair. Reasons: ``not_in_file``, ``not_present`` (no row
    at that frame), ``dropped_by_cleaning`` (its row there had an impossible value: ``rule``),
    ``short_history`` (fewer than 3 s at it: ``history_s``).
    """
    done = {tuple(t) for t in triples.tolist()}
    names = [r.name for r in raw.recordings]
    in_file = set(np.unique(raw.vehicle).tolist()) if vehicles is not None else set()
    out: list[dict[str, Any]] = []
    for r, k in pairs.tolist():
        if vehicles is None:
            at_k = np.concatenate((raw.vehicle[(raw.recording == r) & (raw.frame == k)],
                                   table.vehicle[(table.recording == r) & (table.frame == k)]))
            want = np.unique(at_k).tolist()
        else:
            want = list(dict.fromkeys(int(v) for v in vehicles))
        for v in want:
            if (r, v, k) in done:
                continue
            f = own(r, k)
            entry: dict[str, Any] = {"recording": names[r], "vehicle": v, "frame": int(f) if f.is_integer() else f}
            lo, hi = _block(raw, r, v)
            if v not in in_file and vehicles is not None:
                entry.update(recording=None, reason="not_in_file",
                             detail="not in the tracks (no row of this vehicle in any recording)")
                if entry not in out:
                    out.append(entry)
            elif hi > lo:  # else a vehicle of another recording only: not asked for in this one
                out.append({**entry, **_why(raw, table, r, v, k, partial(own, r))})
    return out


def describe_skips(skipped: list[dict[str, Any]], limit: int, rest: str = " (all in the output's 'skipped')") -> str:
    """The first ``limit`` skipped pairs in words, and how many more there are (listed where ``rest`` says)."""
    several = len({s["recording"] for s in skipped} - {None}) > 1
    words = [f"vehicle {s['vehicle']} at frame {s['frame']}"
             + (f" of {s['recording']}" if several and s["recording"] else "") + f": {s['detail']}"
             for s in skipped[:limit]]
    more = len(skipped) - limit
    return "; ".join(words) + (f"; and {more} more{rest}" if more > 0 else "")


def _why(raw: TrackTable, table: TrackTable, r: int, v: int, k: int, own: Callable[[int], float]) -> dict[str, Any]:
    """The reason vehicle ``v`` of recording ``r`` has no prediction at 10 Hz frame ``k``."""
    lo, hi = _block(table, r, v)
    frames = table.frame[lo:hi]  # cleaned
    rlo, rhi = _block(raw, r, v)
    rf = raw.frame[rlo:rhi]  # as read
    j = int(np.searchsorted(frames, k))
    if j < len(frames) and frames[j] == k:
        breaks = np.flatnonzero(np.diff(frames[: j + 1]) != 1)
        start = int(frames[int(breaks[-1]) + 1 if len(breaks) else 0])
        have = (k - start) / RAW_RATE_HZ
        return {"reason": "short_history", "history_s": round(have, 1),
                "detail": f"{have:.1f} s of history at this frame, {HIST_FRAMES / RAW_RATE_HZ:g} s needed: "
                          + _track_start(raw, rlo + np.flatnonzero((rf >= k - HIST_FRAMES) & (rf < start)), frames,
                                         rf[rf < start], start, own)}
    at_k = rlo + np.flatnonzero(rf == k)
    if len(at_k):
        rule = _rules(raw, at_k[:1]).most_common(1)[0][0]
        column, value, valid = _first_violation(raw, int(at_k[0]))
        unit = f" {SI_UNITS[column]}" if SI_UNITS.get(column) else ""
        what = f"{column} is {value:g}" if valid == "finite" else f"{column} {value:g}{unit} is outside {valid}{unit}"
        return {"reason": "dropped_by_cleaning", "rule": rule,
                "detail": f"its row at this frame was dropped by cleaning ({rule}: {what})"}
    if k < rf[0]:
        where = f"its rows start at frame {own(int(rf[0])):g}"
    elif k > rf[-1]:
        where = f"its rows end at frame {own(int(rf[-1])):g}"
    else:
        b = int(np.searchsorted(rf, k))
        where = f"a gap in its rows, from frame {own(int(rf[b - 1])):g} to {own(int(rf[b])):g}"
    return {"reason": "not_present", "detail": f"not present at this frame ({where})"}


def _track_start(raw: TrackTable, window: np.ndarray, frames: np.ndarray, before: np.ndarray, start: int,
                 own: Callable[[int], float]) -> str:
    """Why a cleaned track (``frames``) starts at ``start``: rows as read in the 3 s before it (``window``)
    that cleaning dropped, or a gap after the ``before`` rows, or none before."""
    dropped = window[~np.isin(raw.frame[window], frames)]
    if len(dropped):
        rules = ", ".join(f"{rule} {n}" for rule, n in _rules(raw, dropped).most_common())
        return f"{len(dropped)} of its rows before frame {own(start):g} were dropped by cleaning ({rules})"
    if len(before):
        return (f"its track restarts at frame {own(start):g} after {(start - before[-1]) / RAW_RATE_HZ:.1f} s without "
                f"rows (gaps of more than {MAX_GAP} frames are not filled)")
    return f"its track starts at frame {own(start):g}"


def _rules(raw: TrackTable, rows: np.ndarray) -> Counter[str]:
    """How many of ``rows`` each cleaning rule drops (the first rule that applies, as ``clean`` counts)."""
    masks = _impossible(raw.take(rows))
    return Counter({rule: int(m.sum()) for rule, m in masks.items() if m.any()})


def _block(t: TrackTable, r: int, v: int) -> tuple[int, int]:
    """[lo, hi) of the rows of (recording ``r``, vehicle ``v``) in the sorted table ``t``."""
    lo_r, hi_r = np.searchsorted(t.recording, r, "left"), np.searchsorted(t.recording, r, "right")
    veh = t.vehicle[lo_r:hi_r]
    return int(lo_r + np.searchsorted(veh, v, "left")), int(lo_r + np.searchsorted(veh, v, "right"))
