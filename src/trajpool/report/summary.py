"""The report's first lines: its title (recipe, data, seeds) and which model is best against the
strongest physics baseline, per class at 3 s and 5 s, with intervals, and what the paired tests say.

Inputs are the benchmark's own files where it wrote them: ``ratio_to_baseline.json`` (the strongest
physics baseline per subset and horizon, ``benchmark.stats.ratio_to_baseline``) and ``pairs.json``
(each pair's RMSE difference, its 95 % interval from the two-level bootstrap over training seeds and
vehicles, the Holm-adjusted p-value and the verdict). A ratio's interval is the pair's difference
interval over the baseline's RMSE, 1 + [low, high] / RMSE(baseline): it excludes 1 exactly when the
difference's interval excludes 0 (the baseline's RMSE is held at its value, the difference carries the
paired resampling of both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from trajpool.evaluate.tables import FIVE, MIN_VEHICLES
from trajpool.formatting import fmt
from trajpool.report.figures import SUBSETS, subset_counts, subset_stats
from trajpool.report.naming import NOMANEUVER, count, display, is_physics, ordered

HEADLINE_HORIZONS = (3, 5)

Evaluations = Mapping[str, Mapping[str, Any]]


def title(benchmark: Mapping[str, Any] | None, config: Mapping[str, Any] | None, recordings: int | None,
          data: str | Path | None, fallback: str) -> str:
    """"trajpool recipe · data-15minx4 (4 recordings) · 3 seeds" for a benchmark (its ``benchmark.json``),
    "Polar-Vr · data-15minx4 (4 recordings) · seed 0" for a run (its ``config.json``), else ``fallback``;
    ``data``: the dataset found (default: the one the file names), ``recordings`` its recordings."""
    train: Mapping[str, Any] = {}
    if config is not None:
        train = config["train"] if isinstance(config.get("train"), dict) else config
    data = data or (benchmark or {}).get("data") or train.get("data")
    data_part = None
    if data:
        data_part = Path(str(data)).name + (f" ({recordings} recording{'s' if recordings != 1 else ''})"
                                            if recordings else "")
    if benchmark is not None:
        spec = benchmark.get("spec") or {}
        recipe = spec.get("recipe")
        seeds = benchmark.get("seeds") or spec.get("seeds") or []
        parts = [f"{Path(str(recipe)).stem} recipe" if recipe else "trajpool benchmark", data_part,
                 f"{len(seeds)} seed{'s' if len(seeds) != 1 else ''}" if seeds else None]
        return " · ".join(p for p in parts if p)
    if config is not None:
        model = str(train.get("model") or fallback)
        args: Mapping[str, Any] = train["model_args"] if isinstance(train.get("model_args"), dict) else {}
        name = model + (NOMANEUVER if args.get("maneuvers") is False and not is_physics(model) else "")
        seed = train.get("seed")
        return " · ".join(p for p in (display(name), data_part, None if seed is None else f"seed {seed}") if p)
    return fallback


@dataclass(frozen=True)
class Versus:
    """One model against the strongest physics baseline of a subset at one horizon."""

    subset: str
    horizon: int
    baseline: str | None
    rmse: float | None  # the model's (m)
    base_rmse: float | None  # the baseline's (m)
    ratio_ci: tuple[float, float] | None  # 1 + the pair's difference interval / the baseline's RMSE
    verdict: str | None  # "better", "worse", "tie" (the pairs table's, from the model's side); None: untested
    vehicles: int | None  # distinct vehicles of the subset

    @property
    def small(self) -> bool:
        """Fewer than ``MIN_VEHICLES`` vehicles: flagged, never called different."""
        return self.vehicles is not None and self.vehicles < MIN_VEHICLES

    @property
    def ratio(self) -> float | None:
        if self.rmse is None or not self.base_rmse:
            return None
        return self.rmse / self.base_rmse

    def text(self, with_baseline: bool = True) -> str:
        """"0.62 [0.60, 0.64] × CV (speed at t)"."""
        ci = f" [{fmt(self.ratio_ci[0])}, {fmt(self.ratio_ci[1])}]" if self.ratio_ci else ""
        return fmt(self.ratio) + ci + (f" × {display(self.baseline)}" if with_baseline and self.baseline else "")


def _value(ev: Mapping[str, Any] | None, subset: str, h: int) -> float | None:
    if ev is None:
        return None
    _, rmse = subset_stats(ev, subset)
    v = rmse[h - 1]
    return float(v) if math.isfinite(v) else None


def find_pair(pairs: Sequence[Mapping[str, Any]] | None, subset: str, h: int, a: str,
              b: str) -> tuple[float, tuple[float, float], str] | None:
    """(difference a − b (m), its interval, verdict from a's side: better / worse / tie) from the pairs
    table, whichever way round the pair was written; None where it was not tested."""
    for row in pairs or ():
        if row.get("subset") != subset or row.get("horizon_s") != h or {row.get("a"), row.get("b")} != {a, b}:
            continue
        d, ci, verdict = row.get("difference_m"), row.get("ci"), row.get("verdict")
        if not isinstance(d, (int, float)) or not isinstance(ci, (list, tuple)) or len(ci) != 2:
            return None
        side = {"a better": "better", "b better": "worse"}.get(str(verdict), "tie")
        if row.get("a") == a:
            return float(d), (float(ci[0]), float(ci[1])), side
        flipped = {"better": "worse", "worse": "better"}.get(side, side)
        return -float(d), (-float(ci[1]), -float(ci[0])), flipped
    return None


def versus(evals: Evaluations, strongest: Mapping[str, Sequence[str | None]], pairs: Sequence[Mapping[str, Any]] | None,
           model: str, subset: str, h: int) -> Versus:
    names = strongest.get(subset) or []
    base = names[h - 1] if len(names) >= h else None
    _, vehicles = subset_counts(evals, subset)
    rmse, base_rmse = _value(evals.get(model), subset, h), _value(evals.get(base) if base else None, subset, h)
    found = find_pair(pairs, subset, h, model, base) if base else None
    ratio_ci, verdict = None, None
    if found is not None and base_rmse:
        _, (lo, hi), verdict = found
        ratio_ci = (1 + lo / base_rmse, 1 + hi / base_rmse)
    return Versus(subset, h, base, rmse, base_rmse, ratio_ci, verdict, vehicles)


def best_model(evals: Evaluations, candidates: Sequence[str] | None = None) -> str | None:
    """The lowest overall RMSE at 5 s among ``candidates`` (default: the five with maneuver recognition
    present, else every trained variant)."""
    pool = list(candidates) if candidates is not None else [n for n in FIVE if n in evals] or \
        [n for n in ordered(evals) if not is_physics(n)]
    scored = [(v, n) for n in pool if (v := _value(evals.get(n), "overall", 5)) is not None]
    return min(scored)[1] if scored else None


def _class_clause(subset: str, pair: list[Versus]) -> str:
    """"merge 0.85 [0.80, 0.90] / 0.80 [0.75, 0.86] × CV (2-point) at 3 / 5 s (a tie at 3 s)"."""
    present = [v for v in pair if v.ratio is not None]
    if not present:
        return f"{subset}: no baseline to compare with"
    if len({v.baseline for v in present}) == 1:
        text = (f"{subset} " + " / ".join(v.text(with_baseline=False) for v in present)
                + f" × {display(present[0].baseline or '')} at " + " / ".join(str(v.horizon) for v in present) + " s")
    else:
        text = f"{subset} " + ", ".join(f"{v.text()} at {v.horizon} s" for v in present)
    if present[0].small:
        v = present[0].vehicles
        return text + f" (⚠ {v} vehicle{'s' if v != 1 else ''}: too few to call a difference)"
    ties = [v for v in present if v.verdict == "tie"]
    worse = [v for v in present if v.verdict == "worse"]
    notes = []
    if ties:
        notes.append(f"a tie with {display(ties[0].baseline or '')} at " + " and ".join(f"{v.horizon} s" for v in ties))
    if worse:
        notes.append("worse than the baseline at " + " and ".join(f"{v.horizon} s" for v in worse))
    return text + (f" ({'; '.join(notes)})" if notes else "")


def headline(evals: Evaluations, strongest: Mapping[str, Sequence[str | None]],
             pairs: Sequence[Mapping[str, Any]] | None) -> list[str]:
    """The summary lines: "Best: Polar-Vr — overall 0.71 […] / 0.62 […] × CV (speed at t) at 3 / 5 s;
    keep …", then how it stands against the next best and whether another variant is lower still."""
    best = best_model(evals)
    if best is None:
        return []
    among = [n for n in FIVE if n in evals]
    clauses = []
    for subset in SUBSETS:
        if subset_counts(evals, subset)[0] == 0:
            continue
        clauses.append(_class_clause(subset, [versus(evals, strongest, pairs, best, subset, h)
                                              for h in HEADLINE_HORIZONS]))
    trained = [n for n in evals if not is_physics(n)]
    who = ("Best of the five poolings with maneuver recognition: " if best in FIVE and len(among) > 1 else
           "" if len(trained) == 1 else "Best: ")  # a single run is not "best" of anything
    lines = []
    if strongest:
        lines.append(f"**{who}{display(best)}** — RMSE relative to the strongest physics baseline of each class "
                     "(95 % interval): " + "; ".join(clauses) + ".")
    else:
        _, rmse = subset_stats(evals[best], "overall")
        lines.append(f"**{who}{display(best)}** — overall RMSE {fmt(rmse[2])} / {fmt(rmse[4])} m at 3 / 5 s "
                     "(no physics baseline was evaluated to compare with).")
    pool = among if best in FIVE else [n for n in ordered(evals) if not is_physics(n)]
    rest = [n for n in pool if n != best]
    second = best_model(evals, rest) if rest else None
    if second is not None:
        found = find_pair(pairs, "overall", 5, best, second)
        if found is None:
            lines.append(f"Next best: {display(second)} ({fmt(_value(evals[second], 'overall', 5))} against "
                         f"{fmt(_value(evals[best], 'overall', 5))} m at 5 s overall; not tested in pairs).")
        elif _small(evals, "overall"):
            d, (lo, hi), _ = found
            lines.append(f"At 5 s overall {display(best)} − {display(second)}: {fmt(d)} m [{fmt(lo)}, {fmt(hi)}], "
                         f"too few vehicles to call a difference.")
        else:
            d, (lo, hi), verdict = found
            if verdict == "better":  # said as a distance below: the interval of −d
                d, lo, hi = -d, -hi, -lo
            what = {"better": f"below the next best, {display(second)}, by", "tie": f"a tie with the next best, "
                    f"{display(second)}:", "worse": f"above the next best, {display(second)}, by"}[verdict]
            lines.append(f"At 5 s overall {display(best)} is {what} {fmt(d)} m [{fmt(lo)}, {fmt(hi)}] "
                         "(paired test, Holm-adjusted).")
    lowest = best_model(evals, [n for n in evals if not is_physics(n)])
    if lowest is not None and lowest != best:
        low, top = _value(evals[lowest], "overall", 5), _value(evals[best], "overall", 5)
        lines.append(f"Lowest of all variants at 5 s overall: {display(lowest)} ({fmt(low)} m against {fmt(top)}).")
    return lines


def _small(evals: Evaluations, subset: str) -> bool:
    _, vehicles = subset_counts(evals, subset)
    return vehicles is not None and vehicles < MIN_VEHICLES


def headline_table(evals: Evaluations, strongest: Mapping[str, Sequence[str | None]],
                   pairs: Sequence[Mapping[str, Any]] | None) -> tuple[list[str], list[list[str]]] | None:
    """Per class: samples, vehicles, the best model's RMSE and the strongest baseline's at 3 s and 5 s,
    their ratio with its interval and the paired verdict."""
    best = best_model(evals)
    if best is None or not strongest:
        return None
    header = ["class", "samples", "vehicles"] + [
        col for h in HEADLINE_HORIZONS for col in (f"{h} s: {display(best)} / the strongest baseline (m)",
                                                  f"{h} s: ratio [95 %]", f"{h} s: verdict")]
    rows = []
    for subset in SUBSETS:
        n, vehicles = subset_counts(evals, subset)
        if n == 0:
            continue
        row = [subset, count(n), count(vehicles) + (" ⚠" if vehicles is not None and vehicles < MIN_VEHICLES else "")]
        for h in HEADLINE_HORIZONS:
            v = versus(evals, strongest, pairs, best, subset, h)
            ci = _interval_text(evals.get(best), subset, h)
            base = f" / {fmt(v.base_rmse)} {display(v.baseline)}" if v.baseline else ""
            row += [fmt(v.rmse) + ci + base, v.text(with_baseline=False),
                    "too few vehicles" if v.small else (v.verdict or "not tested")]
        rows.append(row)
    return header, rows


def _interval_text(ev: Mapping[str, Any] | None, subset: str, h: int) -> str:
    raw = ((ev or {}).get("subsets", {}).get(subset) or {}).get("rmse_ci") or []
    c = raw[h - 1] if len(raw) >= h else None
    return f" [{fmt(c[0])}, {fmt(c[1])}]" if isinstance(c, (list, tuple)) and len(c) == 2 else ""


def ratio_table(ratio: Mapping[str, Any], names: Sequence[str]) -> tuple[list[str], list[list[str]]] | None:
    """RMSE / the strongest physics baseline at 3 s / 5 s per variant and subset, the baseline named in
    each column's header (``ratio_to_baseline``'s object)."""
    strongest, ratios = ratio.get("baseline") or {}, ratio.get("ratio") or {}
    subsets = [s for s in SUBSETS if any(strongest.get(s) or [])]
    if not subsets:
        return None

    def named(s: str) -> str:
        b = strongest[s]
        b3, b5 = (display(b[2]) if b[2] else "—"), (display(b[4]) if b[4] else "—")
        return f"{s} (÷ {b3}" + ("" if b3 == b5 else f" / {b5}") + ")"

    header = ["variant"] + [named(s) for s in subsets]
    rows = [[display(v)] + [f"{fmt(ratios[v][s][2])} / {fmt(ratios[v][s][4])}" if s in ratios[v] else "—"
                            for s in subsets] for v in names if v in ratios]
    return header, rows


def pairs_table(pairs: Sequence[Mapping[str, Any]], model: str,
                others: Sequence[str]) -> tuple[list[str], list[list[str]]] | None:
    """``model`` against each of ``others`` per subset at 3 s and 5 s: the RMSE difference (m) with its
    interval, **bold** where the pair is called different (Holm-adjusted over the table)."""
    cols = [(s, h) for s in SUBSETS for h in HEADLINE_HORIZONS
            if any(r.get("subset") == s and r.get("horizon_s") == h for r in pairs)]
    rows = []
    for other in others:
        cells = []
        for s, h in cols:
            found = find_pair(pairs, s, h, model, other)
            if found is None:
                cells.append("—")
                continue
            d, (lo, hi), verdict = found
            text = f"{d:+.2f} [{lo:+.2f}, {hi:+.2f}]"
            cells.append(f"**{text}**" if verdict != "tie" else text)
        if any(c != "—" for c in cells):
            rows.append([display(other)] + cells)
    if not rows:
        return None
    return [f"{display(model)} − …"] + [f"{s} {h} s" for s, h in cols], rows
