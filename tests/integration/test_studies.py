"""Study commands end to end at small sizes: outputs checked for content, bad input refused.

Sizes are small so the file runs in well under 3 minutes; the paper-size run
is ``istlung reproduce --out DIR`` (timed in benchmarks/, not here).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from typer.testing import CliRunner

from istlung.cli import app
from istlung.errors import IstlungError
from istlung.studies.morris import FACTORS

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "compare" / "manifest.csv"


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_ok(res):
    assert res.exit_code == 0, (res.exit_code, res.output, res.exception)


def assert_clean_error(res, *words):
    """Exit 2, exactly one stderr line 'error: ...' naming ``words``, no traceback."""
    assert res.exit_code == 2, (res.exit_code, res.output)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ")
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert "Traceback" not in res.output


def assert_nothing_written(out: Path):
    """Neither the output folder nor a temporary folder beside it exists."""
    assert not out.exists()
    left = [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    assert left == [], left


def read_both(folder: Path, name: str) -> pd.DataFrame:
    """The CSV table, checked to hold the same numbers as its Parquet twin."""
    csv = pd.read_csv(folder / f"{name}.csv")
    pq = pd.read_parquet(folder / f"{name}.parquet")
    assert list(csv.columns) == list(pq.columns)
    assert len(csv) == len(pq)
    for c in csv.columns:
        if pd.api.types.is_numeric_dtype(pq[c]) and not pd.api.types.is_bool_dtype(pq[c]):
            np.testing.assert_allclose(csv[c].to_numpy(float), pq[c].to_numpy(float),
                                       rtol=1e-12, equal_nan=True)
    return csv


def is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _elementary_effects(runs: pd.DataFrame, ranges: dict, output: str) -> dict:
    """Per factor, the elementary effects of ``output`` in the complete trajectories.

    Computed from the runs table alone (Morris 1991): each step of a trajectory moves one
    factor; its effect is the change of the output per unit of the normalised range.
    The ``vd`` column holds the recovered VD, so the factor's value is ``truth_vd``.
    """
    x_cols = ["truth_vd" if f == "vd" else f for f in FACTORS]
    ee: dict = {f: [] for f in FACTORS}
    for _, t in runs.groupby("trajectory"):
        if not (t["status"] == "ok").all():
            continue
        t = t.sort_values("step")
        x, y = t[x_cols].to_numpy(float), t[output].to_numpy(float)
        for k in range(1, len(t)):
            (j,) = np.flatnonzero(x[k] != x[k - 1])
            lo, hi = ranges[FACTORS[j]]
            ee[FACTORS[j]].append((y[k] - y[k - 1]) / ((x[k, j] - x[k - 1, j]) / (hi - lo)))
    return ee


# ---------------------------------------------------------------------------- morris


def test_morris_command_writes_a_complete_table2(tmp_path):
    out = tmp_path / "morris"
    res = run("morris", "--trajectories", 4, "--seed", 1, "--method", "tidal", "--out", out)
    assert_ok(res)
    assert "failed runs" in res.stdout
    t = read_both(out, "table2")
    runs = read_both(out, "runs")
    s = json.loads((out / "summary.json").read_text())
    assert set(t["output"]) == {"vd", "elv", "qp"}
    for o, sub in t.groupby("output"):
        assert sorted(sub["factor"]) == sorted(FACTORS), o
        assert sorted(sub["rank"]) == list(range(1, 10)), o
        assert np.isfinite(sub["mu_star_conf"]).all()
        # mu, mu* and sigma are those of the elementary effects of the written runs
        ee = _elementary_effects(runs, s["ranges"], o)
        by = sub.set_index("factor")
        for f in FACTORS:
            np.testing.assert_allclose(
                by.loc[f, ["mu", "mu_star", "sigma"]].to_numpy(float),
                [np.mean(ee[f]), np.mean(np.abs(ee[f])), np.std(ee[f], ddof=1)],
                rtol=1e-9, atol=1e-12, err_msg=f"{o} {f}")  # the same sums, other order
        # the rank is by mu_star
        assert sub.sort_values("rank")["mu_star"].is_monotonic_decreasing
        # the class follows sigma / mu_star
        ratio = sub["sigma"] / sub["mu_star"]
        expect = np.select([ratio < 0.1, ratio < 0.5, ratio < 1.0], ["L", "M", "AM"], "NM")
        assert (sub["relationship"].to_numpy() == expect).all()
        assert np.isfinite(sub["mean_error_pct"]).all()
    sens = read_both(out, "sensitivity")
    assert set(sens["output"]) == {"vd", "elv", "qp", "vd_error_pct", "elv_error_pct",
                                   "qp_error_pct"}
    # every combination of the default ranges is a valid subject: no run is "invalid"
    assert len(runs) == 40 and not (runs["status"] == "invalid").any()
    assert s["n_runs"] == 40 and isinstance(s["n_failed"], int)
    assert s["n_failed"] == int((runs["status"] != "ok").sum())
    complete = runs.groupby("trajectory")["status"].apply(lambda x: (x == "ok").all())
    assert s["trajectories_kept"] == int(complete.sum())
    assert s["trajectories_dropped"] == 4 - int(complete.sum())
    assert s["provenance"]["istlung"] and s["seed"] == 1
    md = (out / "table2.md").read_text()
    assert "Table 2" in md and all(w in md for w in ("Tidal volume", "| VD rank"))
    assert is_png(out / "morris_mu_sigma.png")


# ---------------------------------------------------------------------------- regression


def test_regression_command_fits_both_noise_conditions(tmp_path):
    out = tmp_path / "reg"
    res = run("regression", "--samples", 8, "--noise", 0.002, "--seed", 3, "--out", out)
    assert_ok(res)
    fits = read_both(out, "fits")
    assert len(fits) == 6
    assert set(fits["quantity"]) == {"VD", "VA", "Qp"}
    assert fits["condition"].nunique() == 2
    assert ((fits["n"] + fits["n_failed"]) == 8).all()
    runs = read_both(out, "runs")
    assert len(runs) == 16
    # every written fit is linregress of the written runs
    columns = {"VD": ("truth_vd", "vd"), "VA": ("truth_va", "elv"), "Qp": ("truth_qp", "qp")}
    for r in fits.itertuples():
        ok = runs[(runs["status"] == "ok") & (runs["condition"] == r.condition)]
        lr = stats.linregress(*(ok[c] for c in columns[r.quantity]))
        np.testing.assert_allclose([r.slope, r.intercept, r.r2, r.p_value],
                                   [lr.slope, lr.intercept, lr.rvalue ** 2, lr.pvalue],
                                   rtol=1e-12)
    # what the model implies: ELV and Qp are recovered within a few % (docs/studies.md),
    # against inputs spread by about +-17 % (VA 1.75-3.25 L, Qp about 2.75-6.5 L/min), so
    # without noise the fit explains most of the spread and its slope is near 1
    clean = fits[fits["condition"] == "no noise"].set_index("quantity")
    for q in ("VA", "Qp"):
        assert clean.loc[q, "r2"] > 0.9, clean.loc[q]
        assert abs(clean.loc[q, "slope"] - 1.0) < 0.15, clean.loc[q]
    s = json.loads((out / "summary.json").read_text())
    assert s["period_s"] == 180.0 and "n_failed" in s and s["noise_f"] == 0.002
    assert is_png(out / "regression.png")


# ---------------------------------------------------------------------------- heterogeneity


def test_heterogeneity_anova_agrees_with_scipy_on_the_written_table(tmp_path):
    out = tmp_path / "het"
    res = run("heterogeneity", "--per-group", 3, "--jitter", 0.1, "--seed", 2, "--out", out)
    assert_ok(res)
    subj = read_both(out, "subjects")
    assert len(subj) == 9 and sorted(subj["group"].unique()) == ["embolism", "emphysema",
                                                                   "normal"]
    anova = read_both(out, "anova").set_index("ratio")
    ok = subj[subj["status"] == "ok"]
    for col in ("elv_ratio", "qp_ratio"):
        samples = [ok.loc[ok["group"] == g, col].to_numpy() for g in
                   ("normal", "emphysema", "embolism")]
        direct = stats.f_oneway(*samples)
        assert anova.loc[col, "F"] == pytest.approx(direct.statistic, rel=1e-9)
        assert anova.loc[col, "p_value"] == pytest.approx(direct.pvalue, rel=1e-9)
        # the ratio is the ratio of the written per-period values
        q = col.split("_")[0]
        np.testing.assert_allclose(ok[col], ok[f"{q}_60"] / ok[f"{q}_180"], rtol=1e-12)
        hsd = stats.tukey_hsd(*samples)
        tk = read_both(out, "tukey").query("ratio == @col")
        np.testing.assert_allclose(tk["p_value"], [hsd.pvalue[0, 1], hsd.pvalue[0, 2],
                                                   hsd.pvalue[1, 2]], rtol=1e-9)
    s = json.loads((out / "summary.json").read_text())
    # jitter 0.1 moves every parameter by at most 20 % (truncation at 2 SD), and every
    # such corner of the three built-in subjects is a valid subject: no draw is redrawn
    assert s["n_subjects"] == 9 and s["redraws_total"] == 0
    assert (subj["redraws"] == 0).all() and (subj["status"] == "ok").all()
    assert "n_failed_runs" in s and "truncated" in s["rule"]
    assert is_png(out / "heterogeneity.png")


def test_heterogeneity_fits_every_subjects_lung_beside_the_truth(tmp_path):
    out = tmp_path / "het_fit"
    res = run("heterogeneity", "--per-group", 2, "--jitter", 0.1, "--seed", 3,
              "--fit-compartments", 1, "--out", out)
    assert_ok(res)
    fits = read_both(out, "lung_fits")
    subj = read_both(out, "subjects").set_index("subject")
    assert len(fits) == 6 and (fits["status"] == "ok").all()
    # one compartment fitted: its fractions are 1 by construction, and the true ones
    # only where the subject has one compartment (the normal population)
    assert np.allclose(fits["fit_volume_fraction_1"], 1.0)
    normal = fits[fits["group"] == "normal"]
    assert (normal["true_compartments"] == 1).all()
    assert np.allclose(normal["true_volume_fraction_1"], 1.0)
    assert fits.loc[fits["group"] != "normal", "true_volume_fraction_1"].isna().all()
    # a homogeneous lung fitted as one: the model-based accuracy on noise-free
    # recordings (well inside 3 %), and no spread
    for _, row in normal.iterrows():
        truth = subj.loc[row["subject"]]
        assert row["fit_elv"] == pytest.approx(truth["truth_va"], rel=0.03)
        assert row["fit_qp"] == pytest.approx(truth["truth_qp"], rel=0.03)
    assert np.allclose(fits["fit_sd_log_sv"], 0.0) and np.allclose(normal["true_sd_log_sv"], 0)
    # the heterogeneous truths have a spread (emphysema: three compartments)
    assert (fits.loc[fits["group"] == "emphysema", "true_sd_log_sv"] > 0.5).all()
    assert json.loads((out / "summary.json").read_text())["fit_compartments"] == 1
    assert is_png(out / "lung_fits.png")


def test_heterogeneity_without_lung_fits_writes_none(tmp_path):
    from istlung.studies.heterogeneity import heterogeneity_study

    res = heterogeneity_study(per_group=2, groups=("normal", "embolism"), seed=4,
                              out=tmp_path / "h", n_workers=1, progress=False)
    assert res.lung_fits is None and not (tmp_path / "h" / "lung_fits.csv").exists()
    with pytest.raises(IstlungError, match="fit_compartments"):
        heterogeneity_study(per_group=2, fit_compartments=4, progress=False)


def test_spread_indices_of_known_lungs():
    from istlung.analysis.compartments import spread_indices

    # equal ventilation into a quarter and three quarters of the volume: specific
    # ventilations 2 and 2/3, half the ventilation each -> SD of their logs = ln(3) / 2
    sd_sv, sd_vq = spread_indices((0.25, 0.75), (0.5, 0.5), (0.5, 0.5))
    assert sd_sv == pytest.approx(math.log(3.0) / 2.0, rel=1e-12)
    assert sd_vq == pytest.approx(0.0, abs=1e-12)   # V/Q equal in both
    assert spread_indices((1.0,), (1.0,), (1.0,)) == (0.0, 0.0)


def test_group_statistics_tell_a_known_difference_from_a_known_equality():
    from istlung.analysis.groups import group_statistics

    base = 1.0 + 0.01 * np.random.default_rng(0).standard_normal(6)
    table = pd.DataFrame(dict(group=["a"] * 6 + ["b"] * 6 + ["c"] * 6, status="ok",
                              elv_ratio=np.r_[base, base, base + 0.5],
                              qp_ratio=np.r_[base, base, base + 0.5]))
    # a and b hold the same values: F = 0, p = 1 (exactly, up to rounding of the sums)
    anova, _, _ = group_statistics(table, ["a", "b"])
    np.testing.assert_allclose(anova["p_value"], 1.0, rtol=1e-12)
    # c lies 50 SD above: the ANOVA and Tukey's a-c and b-c comparisons find it, a-b not
    anova, tukey, _ = group_statistics(table, ["a", "b", "c"])
    assert (anova["p_value"] < 1e-10).all()
    t = tukey[tukey["ratio"] == "elv_ratio"].set_index(["group_a", "group_b"])["p_value"]
    assert t[("a", "b")] == pytest.approx(1.0, rel=1e-9)
    assert t[("a", "c")] < 1e-6 and t[("b", "c")] < 1e-6


# ---------------------------------------------------------------------------- compare


def test_group_tests_tell_a_known_difference_from_a_known_equality():
    from istlung.analysis.groups import group_tests

    rng = np.random.default_rng(0)
    base = 1.0 + 0.01 * rng.standard_normal(6)
    moved = base + 0.5 + 0.01 * rng.standard_normal(6)

    def ratios(a, b, subjects_b):
        return pd.DataFrame(dict(subject=[f"s{i}" for i in range(6)] + subjects_b,
                                 group=["a"] * 6 + ["b"] * 6, elv_ratio=np.r_[a, b],
                                 qp_ratio=np.r_[a, b]))

    others = [f"t{i}" for i in range(6)]
    # the same values in two groups of different subjects: t = 0, p = 1
    same = group_tests(ratios(base, base, others), ["a", "b"], paired=False)
    assert (same["statistic"] == 0.0).all() and (same["p_value"] == 1.0).all()
    # shifted by 50 SD: both designs find it
    unpaired = group_tests(ratios(base, moved, others), ["a", "b"], paired=False)
    paired = group_tests(ratios(base, moved, [f"s{i}" for i in range(6)]), ["a", "b"],
                         paired=True)
    assert (unpaired["p_value"] < 1e-10).all() and (paired["p_value"] < 1e-6).all()
    assert (paired["df"] == 5).all() and (unpaired["df"] == 10).all()


def test_shipped_example_is_small_synthetic_and_paired(tmp_path):
    folder = EXAMPLE.parent
    size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    assert size < 10e6
    assert "SYNTHETIC" in (folder / "README.md").read_text()
    m = pd.read_csv(EXAMPLE)
    assert len(m) == 20 and set(m["group"]) == {"control", "injured"}
    assert (m.groupby("group")["subject"].nunique() == 5).all()
    out = tmp_path / "cmp"
    res = run("compare", EXAMPLE, "--out", out)
    assert_ok(res)
    recs = read_both(out, "recordings")
    assert len(recs) == 20 and (recs["status"] == "ok").all()
    assert np.allclose(recs["delay_s"], 0.3)
    ratios = read_both(out, "ratios")
    assert len(ratios) == 10
    tests = read_both(out, "tests").set_index("ratio")
    assert (tests["test"] == "paired").all()
    # the injured state is built more heterogeneous (examples/compare/README.md): lower
    # ELV ratio, higher Qp ratio in every animal, so both paired tests find it
    assert tests.loc["elv_ratio", "mean_b"] < tests.loc["elv_ratio", "mean_a"]
    assert tests.loc["qp_ratio", "mean_b"] > tests.loc["qp_ratio", "mean_a"]
    assert (tests["p_value"] < 0.05).all()
    a = ratios[ratios["group"] == "control"].set_index("subject").sort_index()
    b = ratios[ratios["group"] == "injured"].set_index("subject").sort_index()
    for col in ("elv_ratio", "qp_ratio"):
        direct = stats.ttest_rel(a[col], b[col])
        assert tests.loc[col, "p_value"] == pytest.approx(direct.pvalue, rel=1e-9)
    assert is_png(out / "compare.png")


def _manifest(tmp_path, rows, name="manifest.csv", header="subject,group,period,path"):
    p = tmp_path / name
    p.write_text(header + "\n" + "\n".join(rows) + "\n")
    return p


def _example_rows(rename_injured=False):
    m = pd.read_csv(EXAMPLE)
    rows = []
    for r in m.itertuples():
        subj = f"{r.subject}b" if rename_injured and r.group == "injured" else r.subject
        rows.append(f"{subj},{r.group},{r.period},{EXAMPLE.parent / r.path}")
    return rows


def test_compare_uses_an_unpaired_test_for_different_subjects(tmp_path):
    man = _manifest(tmp_path, _example_rows(rename_injured=True))
    out = tmp_path / "cmp"
    res = run("compare", man, "--out", out, "--delay", "0.3")
    assert_ok(res)
    tests = read_both(out, "tests").set_index("ratio")
    ratios = read_both(out, "ratios")
    assert (tests["test"] == "unpaired").all()
    for col in ("elv_ratio", "qp_ratio"):
        direct = stats.ttest_ind(ratios.loc[ratios["group"] == "control", col],
                                 ratios.loc[ratios["group"] == "injured", col])
        assert tests.loc[col, "p_value"] == pytest.approx(direct.pvalue, rel=1e-9)


# ---------------------------------------------------------------------------- bad input


def test_manifest_with_missing_files(tmp_path):
    rows = _example_rows()
    rows[3] = "pig1,injured,180,data/nowhere.parquet"
    rows[7] = "pig2,injured,180,data/gone.parquet"
    out = tmp_path / "out"
    res = run("compare", _manifest(tmp_path, rows), "--out", out)
    assert_clean_error(res, "2 recording file(s) not found", "nowhere.parquet")
    assert_nothing_written(out)


@pytest.mark.parametrize("groups, words", [
    (("control", "injured", "sham"), ("3 group(s)", "'sham'", "exactly two")),
    (("control", "control", "control"), ("1 group(s)", "'control'", "exactly two")),
])
def test_manifest_needs_exactly_two_groups(tmp_path, groups, words):
    rows = _example_rows()[:12]
    g = list(groups)
    rows = [",".join([r.split(",")[0], g[i // 4], *r.split(",")[2:]]) for i, r in
            enumerate(rows)]
    out = tmp_path / "out"
    res = run("compare", _manifest(tmp_path, rows), "--out", out)
    assert_clean_error(res, *words)
    assert_nothing_written(out)


def test_manifest_with_duplicate_rows(tmp_path):
    rows = _example_rows()
    rows.append(rows[5])
    out = tmp_path / "out"
    res = run("compare", _manifest(tmp_path, rows), "--out", out)
    assert_clean_error(res, "duplicate", "pig2", "lines 7, 22")
    assert_nothing_written(out)


@pytest.mark.parametrize("header, rows, words", [
    ("subject,group,path", ["a,b,c"], ("lacks column(s) period",)),
    ("subject,group,period,path", [], ("has no rows",)),
    ("subject,group,period,path", ["a,control,sixty,x.parquet"], ("period", "'sixty'")),
])
def test_manifest_structure_errors(tmp_path, header, rows, words):
    out = tmp_path / "out"
    res = run("compare", _manifest(tmp_path, rows, header=header), "--out", out)
    assert_clean_error(res, *words)
    assert_nothing_written(out)


def test_missing_manifest(tmp_path):
    res = run("compare", tmp_path / "none.csv", "--out", tmp_path / "out")
    assert_clean_error(res, "does not exist")


@pytest.mark.parametrize("args, words", [
    (("morris", "--trajectories", 0), ("trajectories = 0", ">= 2")),
    (("regression", "--samples", 0, "--noise", 0.001, "--seed", 1), ("samples = 0",)),
    (("heterogeneity", "--per-group", 0, "--seed", 1), ("per_group = 0",)),
    (("morris", "--trajectories", 4, "--method", "magic"), ("method", "tidal")),
    (("regression", "--samples", 5, "--noise", -1, "--seed", 1), ("noise",)),
    (("morris", "--trajectories", 4, "--workers", 0), ("workers = 0",)),
])
def test_zero_sizes_and_bad_options_are_refused(tmp_path, args, words):
    out = tmp_path / "out"
    res = run(*args, "--out", out)
    assert_clean_error(res, *words)
    assert_nothing_written(out)


@pytest.mark.parametrize("cmd", [
    ("morris", "--trajectories", 2),
    ("regression", "--samples", 3, "--noise", 0.001, "--seed", 1),
    ("heterogeneity", "--per-group", 2, "--seed", 1),
    ("compare", EXAMPLE),
    ("reproduce", "--quick"),
])
def test_existing_output_is_refused_without_overwrite(tmp_path, cmd):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old results")
    res = run(*cmd, "--out", out)
    assert_clean_error(res, "already exists", "--overwrite")
    assert (out / "keep.txt").read_text() == "old results"
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_overwrite_replaces_the_folder_only_after_success(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old results")
    # a failing run with --overwrite leaves the old folder untouched
    bad = _manifest(tmp_path, ["a,control,60,nowhere.parquet"], name="bad.csv")
    res = run("compare", bad, "--out", out, "--overwrite")
    assert res.exit_code == 2
    assert (out / "keep.txt").is_file()
    res = run("morris", "--trajectories", 2, "--out", out, "--overwrite")
    assert_ok(res)
    assert not (out / "keep.txt").exists() and (out / "table2.csv").is_file()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.")] == []


def test_a_study_that_fails_after_running_leaves_nothing(tmp_path):
    # every recording exists but is unreadable: the runs fail, the study cannot test
    data = tmp_path / "data"
    data.mkdir()
    rows = []
    for s in ("a", "b"):
        for g in ("control", "injured"):
            for p in (60, 180):
                f = data / f"{s}{g}{p}.parquet"
                f.write_bytes(b"not parquet")
                rows.append(f"{s},{g},{p},data/{f.name}")
    out = tmp_path / "out"
    res = run("compare", _manifest(tmp_path, rows), "--out", out)
    assert_clean_error(res, "paired t-test", "found 0")
    assert_nothing_written(out)


# ---------------------------------------------------------------------------- reproduce


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "quick"
    res = run("reproduce", "--out", out, "--quick", "--seed", 1)
    assert_ok(res)
    assert "run time" in res.stdout
    return out


def test_reproduce_quick_writes_a_self_contained_report(quick_report):
    out = quick_report
    html = (out / "report.html").read_text(encoding="utf-8")
    assert html.startswith("<!DOCTYPE html>")
    for w in ("Headline comparison", "Provenance", "Table 2", "Investigation",
              "SYNTHETIC", "0.96", "0.87", "5.8", "0.58"):
        assert w in html, w
    assert "http://" not in html and "https://" not in html and "<script" not in html.lower()
    assert html.count("data:image/png;base64,") == 4
    comp = read_both(out, "comparison")
    assert set(comp["verdict"]) <= {"agrees", "differs", "not comparable"}
    assert (comp["verdict"] == "not comparable").sum() == 4
    mc = read_both(out, "morris_comparison")
    assert len(mc) == 27 and sorted(mc.loc[mc["output"] == "elv", "ours_rank"]) == list(
        range(1, 10))
    inv = read_both(out, "investigation")
    assert {"baseline", "initial state: washin", "method: sinusoid", "method: model"} <= set(
        inv["variant"])
    ran = inv[inv["available"].astype(bool)]
    assert "deadspace: true VD" in set(ran["variant"])  # analyse(..., vd=) runs it
    assert np.isfinite(ran.loc[ran["variant"] != "method: model", "va_slope"]).all()
    # the readings of Table 1: 24 per heterogeneous subject, and the report says which
    # reach the paper's ratios (the swapped tidal/volume rows reach 0.58; nothing 5.8)
    t1 = read_both(out, "table1_readings")
    assert len(t1) == 48 and set(t1["subject"]) == {"emphysema", "embolism"}
    assert "Readings of Table 1" in html
    assert "none reaches 5.8" in html
    emph = t1[(t1["subject"] == "emphysema") & t1["reaches"].astype(bool)]
    assert set(emph["tidal_row"]) == {"volume"}
    prov = json.loads((out / "provenance.json").read_text())
    for k in ("istlung", "seed", "run_time_s", "date", "sizes", "quick"):
        assert k in prov, k
    assert prov["quick"] is True and prov["run_time_s"] > 0
    for sub in ("morris", "regression", "heterogeneity", "compare", "compare-data"):
        assert (out / sub).is_dir(), sub


def _chromium() -> str | None:
    for name in ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def test_report_renders_in_headless_chromium(quick_report, tmp_path):
    chromium = _chromium()
    if chromium is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed but CI is set: install it "
                        "(apt-get install chromium)")
        pytest.skip("chromium not installed (outside CI)")
    png = tmp_path / "shot.png"
    cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={png}",
           "--window-size=1200,2000", (quick_report / "report.html").resolve().as_uri()]
    subprocess.run(cmd, check=True, timeout=120, capture_output=True)
    from matplotlib.image import imread

    img = imread(png)
    assert img.shape[0] >= 1000 and img.shape[1] >= 1000
    rgb = (img[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
    distinct = np.unique(rgb, axis=0).shape[0]
    assert distinct > 50, distinct  # text, table shading and figures, not a blank page
    assert (rgb < 200).any(axis=1).mean() > 0.01  # some dark pixels (text)
