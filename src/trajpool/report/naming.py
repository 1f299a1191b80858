"""How the report names, orders and groups the variants it shows, and how it writes a count.

A benchmark holds some twenty variants; a figure of all of them is unreadable, so every figure shows a
*group* of at most ``MAX_LINES``: first the paper's five poolings with maneuver recognition (and,
added by the figure, the strongest physics baseline), then the same poolings without it and V-LSTM,
the physics baselines, the ensembles of seeds, and anything else, each in chunks of ``MAX_LINES``.
"""

from __future__ import annotations

import re
from typing import Iterable, Sequence

from trajpool.evaluate.tables import DISPLAY, FIVE, PHYSICS
from trajpool.formatting import DASH

MAX_LINES = 6  # lines (or bars) a plot holds and stays readable
NOMANEUVER = "_nomaneuver"  # the recipes' suffix of a variant without maneuver recognition
_ENSEMBLE = re.compile(r"^(?P<base>.+)_ens(?P<members>\d+)$")  # benchmark.layout.ensemble_name


def base_name(name: str) -> str:
    """The model a variant is made of: ``polar_vr`` for ``polar_vr_nomaneuver`` and ``polar_vr_ens3``."""
    m = _ENSEMBLE.match(name)
    if m:
        name = m["base"]
    return name[: -len(NOMANEUVER)] if name.endswith(NOMANEUVER) else name


def ensemble_members(name: str) -> int | None:
    m = _ENSEMBLE.match(name)
    return int(m["members"]) if m else None


def display(name: str) -> str:
    """The reader's name of a variant: "Polar-Vr", "S-LSTM w/o maneuvers", "CSP, ensemble of 3"."""
    if name in DISPLAY:
        return DISPLAY[name]
    members = ensemble_members(name)
    inner = name.removesuffix(f"_ens{members}") if members else name
    base = base_name(name)
    text = DISPLAY.get(base, base) + (" w/o maneuvers" if inner.endswith(NOMANEUVER) else "")
    return f"{text}, ensemble of {members}" if members else text


def is_physics(name: str) -> bool:
    return name in PHYSICS


def _rank(name: str) -> tuple[int, int, str]:
    """Sort key: the five, V-LSTM, the five without maneuvers, the physics baselines, ensembles, others."""
    known = list(FIVE) + ["vlstm"]
    if name in FIVE:
        return 0, FIVE.index(name), name
    if name == "vlstm":
        return 1, 0, name
    if name.endswith(NOMANEUVER) and base_name(name) in known:
        return 2, known.index(base_name(name)), name
    if name in PHYSICS:
        return 3, PHYSICS.index(name), name
    if ensemble_members(name) is not None:
        base = base_name(name)
        return 4, known.index(base) if base in known else len(known), name
    return 5, 0, name


def ordered(names: Iterable[str]) -> list[str]:
    return sorted(dict.fromkeys(names), key=_rank)


def main_models(names: Iterable[str]) -> list[str]:
    """The models of the first figure: the five with maneuver recognition that are present, else the
    first trained variants (a folder of other runs), at most ``MAX_LINES`` − 1 (room for a baseline)."""
    names = ordered(names)
    five = [n for n in names if n in FIVE]
    return five or [n for n in names if not is_physics(n)][: MAX_LINES - 1]


def groups(names: Iterable[str]) -> list[tuple[str, list[str]]]:
    """(title, variants) of every group after the first (``main_models``), each at most ``MAX_LINES``."""
    names = ordered(names)
    first = set(main_models(names))
    families: dict[str, list[str]] = {}
    for n in names:
        if n in first:
            continue
        rank = _rank(n)[0]
        title = {1: "V-LSTM and the five without maneuver recognition",
                 2: "V-LSTM and the five without maneuver recognition",
                 3: "the physics baselines", 4: "the ensembles of training seeds"}.get(rank, "other variants")
        families.setdefault(title, []).append(n)
    out: list[tuple[str, list[str]]] = []
    for title, members in families.items():
        chunks = [members[i:i + MAX_LINES] for i in range(0, len(members), MAX_LINES)]
        out += [(title if len(chunks) == 1 else f"{title} ({k + 1} of {len(chunks)})", chunk)
                for k, chunk in enumerate(chunks)]
    return out


def count(n: int | None) -> str:
    """A count with thousands separators ("1,303"); ``DASH`` without one."""
    return DASH if n is None else f"{int(n):,}"


def names_list(names: Sequence[str]) -> str:
    """"S-LSTM, CSP and Polar-Vr"."""
    shown = [display(n) for n in names]
    if len(shown) < 2:
        return "".join(shown)
    return ", ".join(shown[:-1]) + " and " + shown[-1]
