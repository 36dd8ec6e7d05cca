"""The one table writer (ems_core.outputs): CSV at full precision, Markdown rounded for people,
several tables in one file, long exports streamed and gzipped; and the Table I writer of the
report, which goes through it."""

from __future__ import annotations

import csv
import gzip
import json
import re

import numpy as np
import pytest

from ems_core import outputs, paths, report, tuning
from ems_core.assess import METRICS, AssessmentResult
from ems_core.station import default_station, load_station

ROWS = [{"name": "a", "x": 1 / 3, "n": 12_345}, {"name": "b", "x": np.float64(2.5e-7), "extra": True}]


def _read_csv(path, opener=open):
    with opener(path, "rt", newline="") as f:
        return list(csv.reader(f))


def test_csv_keeps_every_digit_and_every_column(tmp_path):
    csv_path, md_path = outputs.write_table(tmp_path / "t", ROWS)
    head, *body = _read_csv(csv_path)
    assert head == ["name", "x", "n", "extra"]  # the union of the rows' keys, in order of first appearance
    assert float(body[0][1]) == 1 / 3 and float(body[1][1]) == 2.5e-7  # repr round-trips a float exactly
    assert body[0][3] == "" and body[1][2] == ""  # a row without a column leaves its cell empty


def test_markdown_rounds_to_the_digits_asked_and_writes_thousands_whole(tmp_path):
    _, md_path = outputs.write_table(tmp_path / "t", ROWS, digits=2, preamble="Two rows.")
    lines = md_path.read_text().splitlines()
    assert lines[:2] == ["Two rows.", ""]
    assert lines[2] == "| name | x | n | extra |" and lines[3] == "|---|---|---|---|"
    assert lines[4] == "| a | 0.33 | 12,345 |  |"
    assert lines[5] == "| b | 2.5e-07 |  | yes |"


def test_columns_choose_and_order_what_is_written(tmp_path):
    csv_path, md_path = outputs.write_table(tmp_path / "t", ROWS, columns=["x", "name"])
    assert _read_csv(csv_path)[0] == ["x", "name"]
    assert md_path.read_text().splitlines()[0] == "| x | name |"


def test_a_table_without_rows_is_refused(tmp_path):
    with pytest.raises(ValueError, match="at least one row"):
        outputs.write_table(tmp_path / "t", [])


def test_a_long_export_is_streamed_and_gzipped(tmp_path):
    rows = ([i, i * 0.5] for i in range(1000))  # a generator: never a list
    path = outputs.write_csv(tmp_path / "long.csv.gz", rows, ["i", "half"])
    body = _read_csv(path, gzip.open)
    assert body[0] == ["i", "half"] and len(body) == 1001 and body[-1] == ["999", "499.5"]


def test_sections_share_one_csv_and_one_markdown_file(tmp_path):
    sections = [("first", [{"a": 1.0, "b": 2}], ["a", "b"]), ("second", [{"c": "x"}, {"c": "y"}], ["c"])]
    csv_path, md_path = outputs.write_sections(tmp_path / "s", sections, title="Both", meta={"seed": 7})
    head, *body = _read_csv(csv_path)
    assert head == ["section", "a", "b", "c"]
    assert body == [["first", "1.0", "2", ""], ["second", "", "", "x"], ["second", "", "", "y"]]
    md = md_path.read_text()
    assert md.startswith("# Both\n\n## first\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    assert "## second\n\n| c |\n|---|\n| x |\n| y |\n" in md
    assert json.loads(md.split("```json\n")[1].split("```")[0]) == {"seed": 7}


ROW = {"strategy": "SDPA", "scenarios": 1200, "offline_time": "3.0 s", "online_time_ms": 0.0123,
       "money_savings_eur": -74.04, "money_savings_std_eur": 4.871, "pm10_mean_ugm3": 106.2, "pm10_std_ugm3": 0.113,
       "energy_savings_kwh": -1049.6, "energy_savings_std_kwh": 69.83, "failed_solves": 0, "fallback_decisions": 2,
       "clipped_decisions": 1, "switches_per_day_mean": 4.94, "switches_per_day_max": 11,
       "throughput_kwh_per_day": 131.6, "cycles_per_day": 1.1749, "switch_cost_eur": 0.0, "wear_cost_eur": 0.0}
META = {"profile": "quick", "n_assessment": 1200, "seed": 1, "pm10_price": 0.002}


def test_the_results_table_is_one_markdown_table_with_the_papers_figures():
    md = report.table_markdown([ROW], META)
    lines = md.splitlines()
    assert lines[0].startswith("| strategy | scenarios | offline time | online time (ms) | money savings (€/day, < 0 saves) |")
    assert lines[1] == "|" + "|".join(["---"] * 11) + "|"
    p = report.PAPER_TABLE["sdpa"]
    assert lines[2] == (f"| SDPA | 1,200 | 3.0 s | 0.0123 | -74.0 ± 4.87 | 106.2 ± 0.11 | -1050 ± 69.8 | 4.9 / 11 | 132 (1.17) | 0 / 2 / 1 | "
                        f"{p['money'][0]} ± {p['money'][1]} / {p['pm10'][0]} / {p['energy'][0]} ± {p['energy'][1]} |")
    assert "1,200 assessment scenarios" in md
    assert "charges switches" not in md  # the paper's model: no operating charges to report
    charged = report.table_markdown([ROW | {"switch_cost_eur": 0.012, "wear_cost_eur": 1.5}], META)
    assert "SDPA 0.01 € switching, 1.50 € wear" in charged


def _result(strategies: list[str], n: int = 5) -> AssessmentResult:
    """An assessment of ``strategies`` on ``n`` scenarios, each costing less than the one before it."""
    metrics = {}
    for i, s in enumerate(strategies):
        m = {k: np.zeros(n) for k in METRICS}
        m["cost_eur"] = m["objective"] = 100.0 - 5 * i + np.arange(n)
        metrics[s] = m
    controls = {s: (np.zeros((n, 1)), np.zeros((n, 1), dtype=np.int8)) for s in strategies}
    return AssessmentResult("quick", strategies, metrics, controls, {s: 0.0 for s in strategies}, np.zeros((n, 2)), np.arange(n))


def test_the_report_of_another_station_names_its_own_folder_and_leaves_the_papers_column_out(tmp_path):
    small = load_station(paths.PROJECT_DIR / "examples" / "small_station.toml")
    shipped = tuning.with_pm10_price(default_station(), 0.002)  # tuned by the assessment: still the paper's station
    assert not report.is_paper_station(small) and report.is_paper_station(shipped)
    res, folder = _result(["reference", "mpc", "sdpo", "sdpa", "perfect_foresight"]), "build/quick/small-1234abcd/figures"
    for st, out in ((small, tmp_path / "small"), (shipped, tmp_path / "shipped")):
        report.write_all(st, res, out, META, folder_label=folder)
    small_md, shipped_md = ((tmp_path / d / "results.md").read_text() for d in ("small", "shipped"))
    assert "paper" not in small_md.splitlines()[0] and "paper: money" in shipped_md.splitlines()[0]
    assert f"`{folder}/foresight_bracket.md`" in small_md and "`figures/" not in small_md
    wins = (tmp_path / "small" / "win_counts.md").read_text()
    assert f"`{folder}/win_counts.csv`" in wins and "The paper" not in wins
    assert "SDPA cheaper than MPC on 9,967" in (tmp_path / "shipped" / "win_counts.md").read_text()


def test_another_station_has_no_paper_column_and_its_links_point_into_its_folder():
    folder = "build/quick/small-1234abcd/figures"
    rows = [ROW, ROW | {"strategy": report.LABELS["perfect_foresight"]}]
    md = report.table_markdown(rows, META, folder, paper_station=False)
    head = md.splitlines()[0]
    assert "paper" not in head and head.count("|") == 11  # ten columns: the paper's is gone
    assert f"`{folder}/foresight_bracket.md`" in md and "figures/foresight_bracket.md`" not in md.replace(folder, "")
    assert "paper: money" in report.table_markdown(rows, META, folder).splitlines()[0]


_NUMBER = re.compile(r"[-+−]?\d[\d,]*(?:\.\d+)?(?:e[-+]\d+)?")


def significant_digits(token: str) -> int:
    """The significant digits a number as written shows (the trailing zeros of a whole number are not)."""
    mantissa = token.lstrip("+-−").split("e")[0].replace(",", "")
    digits = mantissa.replace(".", "").lstrip("0")
    return len(digits if "." in mantissa else digits.rstrip("0")) or 1


def assert_readable(header: list[str], cells: list[list[str]], whole: set[str] = frozenset()) -> None:
    """No empty column, and no number of more than four significant digits outside the ``whole`` (count) columns."""
    for j, name in enumerate(header):
        assert any(row[j].strip() for row in cells), f"column {name!r} is empty"
        if name in whole:
            continue
        for row in cells:
            for token in _NUMBER.findall(row[j]):
                assert significant_digits(token) <= 4, f"{token!r} in column {name!r}"


def _markdown_cells(md: str) -> tuple[list[str], list[list[str]]]:
    lines = [ln for ln in md.splitlines() if ln.startswith("|")]
    split = [[c.strip() for c in ln.strip()[1:-1].split("|")] for ln in lines]
    return split[0], split[2:]


def test_the_digit_counter_counts_what_a_reader_sees():
    assert [significant_digits(t) for t in ("66.19", "0.000262", "12,350", "-1050", "2.5e-07", "1.0", "0")] == [4, 3, 4, 3, 2, 2, 1]


def test_every_formatted_table_has_no_empty_column_and_no_long_float():
    rng = np.random.default_rng(20)  # floats of every magnitude and sign, a column of NaN, another of None
    rows = [{"name": f"r{i}", "x_eur": float(x), "y_kwh": float(y), "paper": np.nan, "note": None, "n": int(n)}
            for i, (x, y, n) in enumerate(zip(rng.normal(0, 1, 40) * 10.0 ** rng.integers(-6, 7, 40),
                                               rng.lognormal(0, 5, 40), rng.integers(0, 10**6, 40)))]
    md_header, md_cells = _markdown_cells(outputs.markdown_table(rows, digits=4))
    assert md_header == ["name", "x (€)", "y (kWh)", "n"]  # units in the headers, the empty columns gone
    assert_readable(md_header, md_cells, whole={"n"})
    shown = outputs.display_table(rows)
    assert list(shown.columns) == ["x (€)", "y (kWh)", "n"] and shown.index.name == "name"
    assert_readable(list(shown.columns), shown.to_numpy().tolist(), whole={"n"})
    table = report.table_markdown([ROW, ROW | {"strategy": "MPC"}], META, paper_station=False)
    assert_readable(*_markdown_cells(table), whole={"scenarios", "failed solves / fallback decisions / clips"})


def test_a_saving_says_which_way_it_counts():
    assert outputs.column_header("money_savings_eur") == "money savings (€, < 0 saves)"  # Table I: cost − reference
    assert outputs.column_header("bill_saving_eur") == "bill saving (€, > 0 saves)"  # the studies: reference − cost
    assert outputs.column_header("mean_pm10_ugm3") == "mean PM10 (µg/m³)"


def test_the_win_counts_fold_into_a_matrix_with_the_papers_counts():
    wins = [{"metric": m, "a": a, "b": b, "scenarios": 10, "a_wins": aw, "b_wins": 10 - aw, "ties": 0,
             "mean_a_minus_b_eur": d, "ci95_low_eur": d - 1, "ci95_high_eur": d + 1, "paper_a_wins_of_10000": p}
            for m in ("objective", "cost_eur")
            for a, b, aw, d, p in (("SDPA", "MPC", 9, -1.16543, 9967), ("SDPA", "SDPO", 4, 0.0067, 8221),
                                   ("SDPO", "MPC", 10, -1.2, 10000))]
    matrix = report.win_matrix(wins, "cost_eur")
    assert [r["strategy"] for r in matrix] == ["MPC", "SDPO", "SDPA"]  # Table I's order, not the pairs'
    assert list(matrix[0]) == ["strategy", "MPC", "SDPO", "SDPA"]
    by = {r["strategy"]: r for r in matrix}
    assert by["SDPA"]["MPC"] == "9 (-1.17 €)" and by["MPC"]["SDPA"] == "1 (1.17 €)" and by["MPC"]["MPC"] == "–"
    md = report.win_counts_markdown(wins, "build/x/figures")
    assert md.count("| strategy |") == 2 and "`build/x/figures/win_counts.csv`" in md
    assert "SDPA cheaper than MPC on 9,967" in md
    assert "9,967" not in report.win_counts_markdown(wins, "build/x/figures", paper_station=False)
    for table in md.split("**")[2::2]:
        assert_readable(*_markdown_cells(table))


def test_a_dict_of_single_values_shows_as_named_settings():
    shown = outputs.display_table({"horizon_steps": 30, "solve_median_ms": 0.0898765, "solver": "enum-dp"})
    assert shown.index.name == "setting" and shown.index.tolist() == ["horizon (steps)", "solve median (ms)", "solver"]
    assert shown["value"].tolist() == ["30", "0.08988", "enum-dp"]


def test_strategies_have_one_name_in_every_table():
    md = outputs.markdown_table([{"strategy": "perfect_foresight", "step_from": "sdpa"}, {"strategy": "SDPA, dwell 10"}])
    assert md.splitlines()[2:] == ["| Perfect foresight | SDPA |", "| SDPA, dwell 10 |  |"]
    assert report.LABELS is outputs.STRATEGY_NAMES


def test_every_saving_the_project_writes_says_which_way_it_counts():
    """The columns of the generated tables (figures/*.csv) named a saving or a gain each have a sign in their header."""
    names = set()
    for path in sorted((paths.PROJECT_DIR / "figures").glob("*.csv")):
        with open(path, newline="") as f:
            names |= set(next(csv.reader(f)))
    savings = {n for n in names if re.search(r"saving|gain", n) and not re.search(r"std|ci95", n)}
    assert savings and savings <= set(outputs.SAVING_SIGNS), sorted(savings - set(outputs.SAVING_SIGNS))
    assert all(outputs.column_header(n).endswith(f"{outputs.SAVING_SIGNS[n]})") for n in savings)
