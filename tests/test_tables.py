"""The paper's tables: layout, bold best per row and group, empty subsets as "n = 0" / "—", formats."""

from __future__ import annotations

import csv
import io
import json

from trajpool.evaluate import tables as T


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


def test_table1_layout_and_bold() -> None:
    t = T.table1(results())
    assert [g.label for g in t.groups] == ["S-LSTM", "CSP", "S-GAN"]
    assert all(g.columns == ["w/", "w/o"] for g in t.groups)
    assert t.groups[2].values[1] == [None] * 5  # sgan_nomaneuver not run → missing, not 0
    md = T.to_markdown(t)
    first = md.splitlines()[4]
    assert first.startswith("| 1 |")
    cells = [c.strip() for c in first.strip("|").split("|")]
    # S-LSTM: w/ 0.50, w/o 0.20 → w/o bold; CSP: w/ 0.51 bold; S-GAN: only one value → no bold
    assert cells[1:] == ["0.50", "**0.20**", "**0.51**", "0.90", "0.52", "—"]


def test_table2_and_3_groups_best_and_empty_class() -> None:
    res = results(merge=False)
    res["cv"] = _result(3.0, merge=False)
    t2, t3 = T.table2(res), T.table3(res)
    assert [g.label for g in t2.groups] == ["overall", "keep"]
    assert [g.label for g in t3.groups] == ["merge", "left", "right"]
    assert t2.groups[0].columns == ["S-LSTM", "CSP", "S-GAN", "Polar", "Polar-Vr", "CV"]
    assert t2.groups[0].best(0) == {4}  # Polar-Vr
    merge = t3.groups[0]
    assert merge.n == 0 and merge.header == "merge (n = 0)" and merge.best(0) == set()
    md = T.to_markdown(t3)
    assert "merge (n = 0): S-LSTM" in md
    row = md.splitlines()[4].strip("|").split("|")
    assert [c.strip() for c in row[1:7]] == ["—"] * 6  # never zeros
    assert "0.00" not in md
    tex = T.to_latex(t3)
    assert r"\multicolumn{6}{c|}{merge (n = 0)}" in tex and r"Polar-\(V_r\)" in tex and r"\textbf{0.55}" in tex
    assert tex.count(r"\\") == 2 + 5


def test_csv_and_json_forms() -> None:
    t = T.table2(results())
    rows = list(csv.DictReader(io.StringIO(T.to_csv(t))))
    assert len(rows) == 2 * 5 * 5
    pv = [r for r in rows if r["group"] == "overall" and r["column"] == "Polar-Vr" and r["horizon_s"] == "5"]
    assert pv[0]["rmse_m"] == "4.2500" and pv[0]["best"] == "True" and pv[0]["n"] == "100"
    j = T.to_json(t)
    json.dumps(j, allow_nan=False)
    assert j["groups"][1]["label"] == "keep" and j["groups"][1]["best"][0] == [4]


def test_write_tables(tmp_path) -> None:
    files = T.write_tables(T.paper_tables(results()), tmp_path)
    assert len(files) == 12 and all((tmp_path / f).exists() for f in files)
