"""The paper's tables: layout, bold only for significant winners (paired vehicle bootstrap), intervals and
seed spread in every format, empty subsets as "n = 0" / "—"."""

from __future__ import annotations

import csv
import io
import json

import numpy as np

from trajpool.evaluate import tables as T
from trajpool.evaluate.bootstrap import interval_json, rmse_ci
from trajpool.evaluate.metrics import rmse_from_sums
from trajpool.evaluate.samples import SUBSETS, SampleErrors


def _result(base: float, merge: bool = True) -> dict:
    def entry(off: float, n: int) -> dict:
        if n == 0:
            return {"n": 0, "rmse": [None] * 5, "nll": [None] * 5, "ade": None, "fde": None, "min_ade": None,
                    "min_fde": None}
        return {"n": n, "rmse": [base + off + k for k in range(5)], "nll": [0.0] * 5, "ade": 1.0, "fde": 2.0,
                "min_ade": 1.0, "min_fde": 2.0}
    return {"model": "x", "horizon": "deo", "maneuver_accuracy": None,
            "subsets": {"overall": entry(0, 100), "keep": entry(0.1, 90), "merge": entry(0.2, 4 if merge else 0),
                        "left": entry(0.3, 3), "right": entry(0.4, 3 if merge else 0)}}


def results(merge: bool = True) -> dict:
    out = {name: _result(0.5 + 0.01 * i, merge) for i, name in enumerate(T.FIVE)}
    out["polar_vr"] = _result(0.25, merge)  # the best everywhere
    out["slstm_nomaneuver"] = _result(0.2, merge)  # better than slstm w/ in Table I
    out["csp_nomaneuver"] = _result(0.9, merge)
    return out


# --- results made from per-sample errors (so intervals and paired tests agree with the values) ----------

def base_errors(n_vehicles: int = 60, per_vehicle: int = 8, seed: int = 0) -> SampleErrors:
    rng = np.random.default_rng(seed)
    group = np.repeat(np.arange(n_vehicles), per_vehicle)
    n = len(group)
    level = rng.gamma(3.0, 1.0, n_vehicles)[group, None]
    sq = (level * rng.uniform(0.8, 1.2, (n, 25)) * np.arange(1, 26)).astype(np.float32)
    cls = np.where(np.arange(n) % 8 == 0, 2, 0)  # a left sample per vehicle, the rest keep
    return SampleErrors(np.arange(n), cls, group, sq, n_split=np.bincount(cls, minlength=4))


def variant(e: SampleErrors, factor: float, noise: float, seed: int) -> SampleErrors:
    rng = np.random.default_rng(seed)
    sq = e.sq_err * factor * np.clip(1 + noise * rng.standard_normal(e.sq_err.shape), 0.1, None)
    return SampleErrors(e.index, e.cls, e.group, sq.astype(np.float32), e.keep_weight, e.n_split)


def result_of(e: SampleErrors, std: float | None = None) -> dict:
    subsets = {}
    for name in SUBSETS:
        rows = e.rows(name)
        sq = e.sq_err[rows].astype(np.float64)
        rmse = [None if not np.isfinite(v) else float(v)
                for v in rmse_from_sums(np.nansum(sq, 0), (~np.isnan(sq)).sum(0))] if rows.any() else [None] * 5
        subsets[name] = {"n": int(rows.sum()), "rmse": rmse, "nll": [None] * 5, "ade": None, "fde": None,
                         "min_ade": None, "min_fde": None, "n_split": int(rows.sum()), "vehicles": e.vehicles(name),
                         "rmse_ci": interval_json(rmse_ci(e, name, n_boot=300), rmse)}
        if std is not None:
            subsets[name]["rmse_std"] = [None if v is None else std for v in rmse]
    return {"model": "x", "horizon": "deo", "maneuver_accuracy": None, "subsets": subsets}


def significant_setup() -> tuple[dict, dict]:
    """polar_vr clearly best (30 % lower squared error); polar the same as csp up to noise."""
    base = base_errors()
    errs = {name: variant(base, 1.0 + 0.05 * i, 0.1, seed=i) for i, name in enumerate(T.FIVE)}
    errs["csp"] = variant(base, 1.0, 0.1, seed=1)
    errs["polar"] = variant(base, 1.0, 0.1, seed=2)  # csp's twin: the same in expectation
    errs["polar_vr"] = variant(base, 0.7, 0.1, seed=9)
    errs["slstm_nomaneuver"] = variant(base, 1.0, 0.1, seed=21)  # about the same as slstm (w/)
    return {k: result_of(e) for k, e in errs.items()}, errs


def _row(md: str, horizon: int) -> str:
    """The Markdown line of ``horizon`` s (found by its first cell, not by position)."""
    return next(line for line in md.splitlines() if line.startswith(f"| {horizon} |"))


def test_table1_layout_and_no_bold_without_errors() -> None:
    t = T.table1(results())
    assert [g.label for g in t.groups] == ["S-LSTM", "CSP", "S-GAN"]
    assert all(g.columns == ["w/", "w/o"] for g in t.groups)
    assert t.groups[2].values[1] == [None] * 5  # sgan_nomaneuver not run → missing, not 0
    md = T.to_markdown(t)
    first = _row(md, 1)
    assert first.startswith("| 1 |")
    cells = [c.strip() for c in first.strip("|").split("|")]
    # lower values (S-LSTM w/o 0.20, CSP w/ 0.51) are not bold: nothing was tested
    assert cells[1:] == ["0.50", "0.20", "0.51", "0.90", "0.52", "—"]
    assert "**0." not in md and "no per-sample errors were given" in md


def test_table2_and_3_groups_and_empty_class() -> None:
    res = results(merge=False)
    res["cv"] = _result(3.0, merge=False)
    t2, t3 = T.table2(res), T.table3(res)
    assert [g.label for g in t2.groups] == ["overall", "keep"]
    assert [g.label for g in t3.groups] == ["merge", "left", "right"]
    assert t2.groups[0].columns == ["S-LSTM", "CSP", "S-GAN", "Polar", "Polar-Vr", "CV"]
    assert t2.groups[0].best(0) == set()  # lowest is Polar-Vr, but untested
    merge = t3.groups[0]
    assert merge.n == 0 and merge.header == "merge (n = 0)" and merge.best(0) == set()
    md = T.to_markdown(t3)
    assert "merge: S-LSTM" in md and "merge (n = 0)" in md.split("| Prediction")[0]  # counts once, above
    row = _row(md, 1).strip("|").split("|")
    assert [c.strip() for c in row[1:7]] == ["—"] * 6  # never zeros
    assert "0.00" not in md
    tex = T.to_latex(t3)
    assert r"\multicolumn{6}{c|}{merge (n = 0)}" in tex and r"Polar-\(V_r\)" in tex
    assert r"\textbf" not in tex and "0.55" in tex
    assert tex.count(r"\\") == 2 + 5


def test_bold_only_for_a_significant_winner() -> None:
    res, errs = significant_setup()
    t2 = T.table2(res, errs)
    overall = t2.groups[0]
    pvr = overall.columns.index("Polar-Vr")
    assert all(overall.best(r) == {pvr} for r in range(5))
    md = T.to_markdown(t2)
    assert "Bold: lowest in its group and significantly below" in md
    row = [c.strip() for c in _row(md, 1).strip("|").split("|")]
    assert row[1 + pvr].startswith("**") and sum(c.startswith("**") for c in row) == 2  # overall and keep
    # "± half-width" of each result's own interval
    lo, hi = res["polar_vr"]["subsets"]["overall"]["rmse_ci"][0]
    assert row[1 + pvr] == f"**{res['polar_vr']['subsets']['overall']['rmse'][0]:.2f}** ± {(hi - lo) / 2:.2f}"
    # the paired test is what decides: the winner's interval against each other column excludes zero
    for c in range(len(overall.columns)):
        if c != pvr:
            assert (overall.difference_ci(pvr, c)[:, 1] < 0).all()
    # Table I: S-LSTM w/ vs w/o are the same model up to noise → plain; CSP and S-GAN have one column
    t1 = T.table1(res, errs)
    assert all(g.best(r) == set() for g in t1.groups for r in range(5))


def test_near_tie_stays_plain_and_missing_errors_are_not_bold() -> None:
    res, errs = significant_setup()
    only = {k: res[k] for k in ("csp", "polar")}  # twins up to noise: one is lower, not significantly
    t = T.table2(only, {k: errs[k] for k in only})
    g = t.groups[0]
    cols = [g.columns.index("CSP"), g.columns.index("Polar")]
    assert all(g.best(r) == set() for r in range(5))
    assert all(g.difference_ci(*cols)[r, 0] < 0 < g.difference_ci(*cols)[r, 1] for r in range(5))
    partial = {k: v for k, v in errs.items() if k != "csp"}  # one column cannot be tested → no bold
    assert all(T.table2(res, partial).groups[0].best(r) == set() for r in range(5))


def test_seed_spread_vehicle_counts_and_the_csv_json_forms() -> None:
    res, errs = significant_setup()
    res["csp"] = result_of(errs["csp"], std=0.04)
    t = T.table2(res, errs)
    overall = t.groups[0]
    assert overall.header == f"overall (n = {len(errs['csp'])}, 60 vehicles)"
    md = T.to_markdown(t)
    assert "(sd 0.04)" in md and "sd: standard deviation over training seeds" in md
    rows = list(csv.DictReader(io.StringIO(T.to_csv(t))))
    assert len(rows) == 2 * 5 * 5
    assert set(rows[0]) >= {"rmse_m", "best", "n", "rmse_low", "rmse_high", "rmse_std", "vehicles"}
    pv = [r for r in rows if r["group"] == "overall" and r["column"] == "Polar-Vr" and r["horizon_s"] == "5"][0]
    lo, hi = res["polar_vr"]["subsets"]["overall"]["rmse_ci"][4]
    assert pv["best"] == "True" and pv["rmse_low"] == f"{lo:.4f}" and pv["rmse_high"] == f"{hi:.4f}"
    assert pv["rmse_std"] == "" and pv["vehicles"] == "60"
    csp = [r for r in rows if r["group"] == "overall" and r["column"] == "CSP" and r["horizon_s"] == "1"][0]
    assert csp["rmse_std"] == "0.0400" and csp["best"] == "False"
    j = T.to_json(t)
    json.dumps(j, allow_nan=False)
    g = j["groups"][0]
    assert g["rmse_ci"][4][4] == [lo, hi] and g["rmse_std"][1][0] == 0.04 and g["vehicles"] == 60
    assert g["best"][0] == [4] and j["significance"].startswith("paired vehicle bootstrap")
    tex = T.to_latex(t)
    assert r"\textbf{" in tex and r"{\scriptsize$\pm$" in tex and r"95 \%" in tex


def test_stratified_header_and_old_results_still_render() -> None:
    res = results()
    for r in res.values():
        r["subsets"]["keep"]["n_split"] = 900
        r["subsets"]["keep"]["vehicles"] = 12
    t = T.table2(res)
    assert t.groups[1].header == "keep (n = 90 of 900, 12 vehicles, ⚠ fewer than 30 vehicles: never bold)"
    assert "±" not in T.to_markdown(t)  # results without rmse_ci: plain values
    rows = list(csv.DictReader(io.StringIO(T.to_csv(t))))
    pv = [r for r in rows if r["group"] == "overall" and r["column"] == "Polar-Vr" and r["horizon_s"] == "5"]
    assert pv[0]["rmse_m"] == "4.2500" and pv[0]["best"] == "False" and pv[0]["n"] == "100"
    assert pv[0]["rmse_low"] == "" and pv[0]["rmse_high"] == ""


def test_write_tables(tmp_path) -> None:
    res, errs = significant_setup()
    files = T.write_tables(T.paper_tables(res, errs), tmp_path)
    assert len(files) == 12 and all((tmp_path / f).exists() for f in files)
    assert "**" in (tmp_path / "table2.md").read_text()
    T.write_tables(T.paper_tables(results()), tmp_path / "plain")
