"""How a number is written in every table and summary trajpool prints or writes (Markdown, HTML, the
terminal): ``fmt``, with ``DASH`` where there is no value."""

from __future__ import annotations

import math

DASH = "—"  # a missing value (a subset with no samples, a model not run): never printed as 0


def fmt(v: float | None, digits: int = 2) -> str:
    """``v`` with ``digits`` decimals; ``DASH`` where there is no value (None, NaN, ±inf)."""
    if v is None or not math.isfinite(v):
        return DASH
    return f"{v:.{digits}f}"
