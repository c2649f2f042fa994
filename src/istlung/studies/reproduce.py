"""Reproduce the paper's studies and write a self-contained HTML report.

:func:`reproduce` runs, with the tidal method, Morris, the regression, the
heterogeneity populations, the comparison of the synthetic pigs
(:func:`~istlung.datasets.make_example_dataset`), an investigation of the
choices the paper does not state (:func:`investigate`) and the readings of its
Table 1, then writes ``report.html`` beside the studies' folders
(docs/studies.md, Reproduce). ``quick=True`` runs every step small (:data:`QUICK`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from istlung.runner import Failure
from istlung.studies import _common as cm
from istlung.studies.engine import (
    check_output,
    fingerprint,
    provenance,
    study_output,
    study_workers,
    write_json,
    write_table,
)

#: Study sizes of the paper (and of the investigation).
FULL = dict(trajectories=1000, samples=1000, per_group=100, inv_subjects=300, inv_model=30)

#: Small sizes for ``quick=True``.
QUICK = dict(trajectories=4, samples=12, per_group=3, inv_subjects=8, inv_model=3)

#: Seed of the synthetic pig dataset (the one shipped in examples/compare).
EXAMPLE_SEED = 2024

#: Investigation variants: (name, what it changes, protocol changes, analysis changes).
VARIANTS = (
    ("baseline", "as the studies: equilibrated start, discard 180 s + window 360 s, "
     "Bohr VD, tidal method, no noise", {}, {}),
    ("initial state: washin", "tracer-free start instead of equilibrated",
     {"initial": "washin"}, {}),
    ("window: discard 60 s, window 480 s", "shorter transient, longer window", {},
     {"discard": 60.0, "window": 480.0}),
    ("window: discard 360 s, window 360 s", "longer settling (recording 720 s)", {},
     {"discard": 360.0, "window": 360.0}),
    ("window: discard 180 s, window 180 s", "one 180 s period only", {},
     {"discard": 180.0, "window": 180.0}),
    ("deadspace: true VD", "the simulated VD passed to the analysis instead of Bohr", {},
     {"vd": "truth"}),
    ("method: sinusoid", "continuous-ventilation amplitude/phase method", {},
     {"method": "sinusoid"}),
    ("method: model", "forward model fitted to the recording (sampled subset)", {},
     {"method": "model"}),
    ("noise SD 0.001", "Gaussian noise on N2O, SD 0.001", {"noise_f": 0.001}, {}),
    ("noise SD 0.005", "Gaussian noise on N2O, SD 0.005", {"noise_f": 0.005}, {}),
)


@dataclass
class ReproduceResult:
    """Results of :func:`reproduce`.

    Attributes
    ----------
    comparison : DataFrame
        Headline values: section, quantity, paper, ours, verdict, note.
    morris_comparison : DataFrame
        Per factor and output: paper's and our rank and class.
    investigation : DataFrame
        One row per variant: what moves the headline numbers.
    reach : DataFrame
        Per headline metric: range over the variants and whether any variant
        reaches the paper's value (:func:`investigation_reach`).
    studies : dict
        The study results (``morris``, ``regression``, ``heterogeneity``, ``compare``).
    table1 : DataFrame
        Every reading of the paper's Table 1 and its ratios
        (:func:`~istlung.studies.table1.investigate_table1`).
    provenance : dict
        Version, seeds, sizes, parameters, run time [s], date.
    table1_verdict : list of str
        :func:`~istlung.studies.table1.verdict` of ``table1``, and
        ``table1_reach`` its tolerance (relative).
    labels : dict
        ``factors`` and ``outputs``: the Morris factor and output labels, in order.
    out : Path or None
        Output folder.
    """

    comparison: pd.DataFrame
    morris_comparison: pd.DataFrame
    investigation: pd.DataFrame
    reach: pd.DataFrame
    studies: dict
    provenance: dict
    out: Path | None = None
    table1: pd.DataFrame = field(default_factory=pd.DataFrame)
    table1_verdict: list = field(default_factory=list)
    table1_reach: float = float("nan")
    labels: dict = field(default_factory=dict)
    tables: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.tables = {"comparison": self.comparison,
                       "morris_comparison": self.morris_comparison,
                       "investigation": self.investigation,
                       "investigation_reach": self.reach}
        if not self.table1.empty:
            self.tables["table1_readings"] = self.table1


def spread_order(slow: list[bool]) -> list[int]:
    """An order of the items that spreads the slow ones evenly among the others.

    Parameters
    ----------
    slow : list of bool
        Per item (in its original order): True for an expensive item.

    Returns
    -------
    list of int
        The original positions in the new order. The slow items keep their
        relative order, and so do the others; the first slow item comes first
        (expensive work is started early), the others at even intervals.
    """
    fast = [j for j, s in enumerate(slow) if not s]
    heavy = [j for j, s in enumerate(slow) if s]
    if not heavy or not fast:
        return fast + heavy
    out: list[int] = []
    step = len(fast) / len(heavy)
    k = 0
    for h_i, h in enumerate(heavy):
        stop = round((h_i + 1) * step) if h_i + 1 < len(heavy) else len(fast)
        out.append(h)
        out.extend(fast[k:stop])
        k = stop
    return out


def investigate(n_subjects: int, n_model: int, seed: int, *, n_workers=None,
                progress: bool = True, variants=VARIANTS, scheduler: str | None = None,
                store=None, executor=None) -> pd.DataFrame:
    """Which unstated choices move the headline numbers (the report's investigation table).

    Parameters
    ----------
    n_subjects : int
        Subjects sampled from the Morris ranges (as the regression study, period 180 s).
    n_model : int
        Subjects (the first ``n_model``) used for the slow ``model`` method.
    seed : int
        Seed of the subject draw and noise.
    n_workers : int, optional
        Worker processes.
    progress : bool
        Show a progress bar.
    variants : sequence
        ``(name, description, protocol changes, analysis changes)``.
    scheduler : str, optional
        Dask scheduler ``tcp://HOST:PORT`` (default: the local process pool).
    store : ChunkStore, optional
        Where the runs are kept and resumed from (see :func:`~istlung.runner.run_tasks`).
    executor : WorkerPool or concurrent.futures.Executor, optional
        Where the runs go (see :func:`~istlung.runner.run_tasks`); not with
        ``n_workers``.

    Returns
    -------
    DataFrame
        Per variant: ``n``, ``n_failed``, ``vd_error_pct``, ``elv_error_pct``,
        ``qp_error_pct`` (means), ``elv_bias_l``, ``qp_bias_l_min``,
        ``va_slope``, ``qp_slope`` (linregress of recovered on input),
        ``emphysema_elv_ratio`` and ``embolism_qp_ratio`` (nominal subjects,
        60 s / 180 s), ``available`` and ``note``.
    """
    from istlung.runner import run_tasks
    from istlung.studies.regression import sample_subjects

    subjects = sample_subjects(n_subjects, seed)
    items, where = _investigation_items(subjects, n_model, seed, variants)
    res = run_tasks(cm.simulate_analyse, items, n_workers=n_workers, executor=executor,
                    progress=progress, chunk_size=None,
                    description="Investigation of unstated choices",
                    scheduler=scheduler, store=store)
    rows = []
    for v_i, (name, desc, _, _) in enumerate(variants):
        got = [(w, v) for w, v in zip(where, res.values, strict=True) if w[0] == v_i]
        rows.append(dict(dict(variant=name, description=desc, available=True, note=""),
                         **_variant_values(subjects, got)))
    cols = ["variant", "description", "available", "n", "n_failed", "vd_error_pct",
            "elv_error_pct", "qp_error_pct", "elv_bias_l", "qp_bias_l_min", "va_slope",
            "qp_slope", "emphysema_elv_ratio", "embolism_qp_ratio", "note"]
    return pd.DataFrame(rows).reindex(columns=cols)


def _investigation_items(subjects: list, n_model: int, seed: int, variants) -> tuple:
    """The runs of the investigation, the model fits spread out, and where each belongs."""
    from istlung.parameters import SUBJECTS

    nominal = {g: {k: v for k, v in SUBJECTS[g].items() if k != "source"} | {"name": g}
               for g in ("emphysema", "embolism")}
    items, where = [], []
    for v_i, (_, _, proto, ana) in enumerate(variants):
        discard = float(ana.get("discard", cm.DISCARD))
        window = float(ana.get("window", cm.WINDOW))
        n_here = min(n_model, len(subjects)) if ana.get("method") == "model" else len(subjects)
        runs = [("sample", i, s, 180.0, [seed, 11, i]) for i, s in enumerate(subjects[:n_here])]
        runs += [(g, 0, nominal[g], p, [seed, 12, j, k]) for j, g in enumerate(nominal)
                 for k, p in enumerate((60.0, 180.0))]
        for kind, i, s, period, item_seed in runs:
            a = dict(method="tidal", discard=discard, window=window)
            a.update({k: v for k, v in ana.items() if k not in ("discard", "window")})
            if a.get("vd") == "truth":
                a["vd"] = float(s["vd"])
            items.append(dict(subject=s, protocol=dict(proto, period=period,
                                                       duration=discard + window),
                              seed=item_seed, analyses=[a]))
            where.append((v_i, kind, i, period))
    # the model fits cost some 30 simulate-and-analyse runs each: spread them over the
    # chunks (instead of one chunk of them, computed last by one worker)
    order = spread_order([it["analyses"][0].get("method") == "model" for it in items])
    return [items[j] for j in order], [where[j] for j in order]


def _variant_values(subjects: list, got: list) -> dict:
    """The investigation's numbers of one variant from its runs ``(where, value)``."""
    from scipy.stats import linregress

    samp = [(subjects[w[2]], v) for w, v in got if w[1] == "sample"]
    ok = [(s, v) for s, v in samp if not isinstance(v, Failure)]
    row = dict(n=len(samp), n_failed=len(samp) - len(ok))
    if len(ok) >= 3:
        truth = [cm.truth_of(s) for s, _ in ok]
        tv, ta, tq = (np.array([t[k] for t in truth]) for k in ("vd", "va", "qp"))
        rv, ra, rq = (np.array([v[k] for _, v in ok]) for k in ("vd", "elv", "qp"))
        row.update(vd_error_pct=float(np.mean(100 * (rv - tv) / tv)),
                   elv_error_pct=float(np.mean(100 * (ra - ta) / ta)),
                   qp_error_pct=float(np.mean(100 * (rq - tq) / tq)),
                   elv_bias_l=float(np.mean(ra - ta)), qp_bias_l_min=float(np.mean(rq - tq)),
                   va_slope=float(linregress(ta, ra).slope),
                   qp_slope=float(linregress(tq, rq).slope))
    else:
        row["note"] = f"only {len(ok)} successful runs: no regression"
    nom = {(w[1], w[3]): v for w, v in got if w[1] != "sample"}
    for key, group, q in (("emphysema_elv_ratio", "emphysema", "elv"),
                          ("embolism_qp_ratio", "embolism", "qp")):
        short, long_ = nom.get((group, 60.0)), nom.get((group, 180.0))
        if isinstance(short, dict) and isinstance(long_, dict):
            row[key] = short[q] / long_[q]
    return row


def reproduce(out, quick: bool = False, seed: int = 1, *, overwrite: bool = False,
              n_workers: int | None = None, progress: bool = True,
              noise: float | None = None, scheduler: str | None = None,
              resume: bool = False) -> ReproduceResult:
    """Run every study at the paper's size (or small) and write ``report.html``.

    Parameters
    ----------
    out : path-like
        Output folder: ``report.html``, ``comparison``, ``morris_comparison``,
        ``investigation`` (CSV + Parquet), ``provenance.json`` and one
        sub-folder per study (``morris``, ``regression``, ``heterogeneity``,
        ``compare``, ``compare-data``). Written atomically.
    quick : bool
        Small sizes (:data:`QUICK`) instead of the paper's (:data:`FULL`).
    seed : int
        Seed of every study (the synthetic pig data use :data:`EXAMPLE_SEED`).
    overwrite : bool
        Replace an existing ``out`` after success.
    n_workers : int, optional
        Worker processes (default: all cores).
    progress : bool
        Show progress bars.
    noise : float, optional, [fraction]
        Noise SD of the regression study (default
        :data:`~istlung.studies.regression.DEFAULT_NOISE`).
    scheduler : str, optional
        Dask scheduler ``tcp://HOST:PORT`` for every study (default: the local
        process pool).
    resume : bool
        Continue a reproduction stored in an existing ``out``: each study
        continues its sub-folder (finished ones are only re-read), the
        investigation its ``chunks/``.

    Returns
    -------
    ReproduceResult

    Raises
    ------
    IstlungError
        Bad options, an existing ``out`` (without ``overwrite`` / ``resume``),
        a folder of another study or size to resume, or a study that fails.
    RunError
        The Dask cluster cannot be reached or was lost (stored chunks are kept).
    """
    import datetime

    from istlung.datasets import make_example_dataset
    from istlung.report.comparison import (
        headline_comparison,
        investigation_reach,
        morris_comparison,
    )
    from istlung.report.html import write_report
    from istlung.studies import table1
    from istlung.studies.compare import compare_study
    from istlung.studies.heterogeneity import heterogeneity_study
    from istlung.studies.morris import FACTOR_LABELS, FACTORS, OUTPUT_LABELS, OUTPUTS, morris_study
    from istlung.studies.regression import DEFAULT_NOISE, regression_study

    seed = cm.check_seed(seed)
    noise = DEFAULT_NOISE if noise is None else cm.check_fraction("noise", noise, 0.0, 0.5)
    if n_workers is not None:
        n_workers = cm.check_count("workers", n_workers, 1)
    check_output(out, overwrite, resume)
    scheduler = cm.check_scheduler(scheduler)
    sizes = QUICK if quick else FULL
    fp = fingerprint("reproduce", seed, quick=bool(quick), sizes=dict(sizes), noise_f=noise,
                     example_seed=EXAMPLE_SEED)
    started = datetime.datetime.now(datetime.UTC)
    t0 = time.perf_counter()
    timings = {}
    with study_output(out, overwrite=overwrite, resume=resume, fingerprint=fp,
                      last=("provenance.json",)) as folder, \
            study_workers(None, n_workers, scheduler) as workers:  # one pool for every stage
        kw = dict(workers, progress=progress, scheduler=scheduler, resume=True)
        tmp = folder.root

        def timed(name: str, call):
            t = time.perf_counter()
            value = call()
            timings[name] = time.perf_counter() - t
            return value

        morris = timed("morris", lambda: morris_study(
            sizes["trajectories"], seed, "tidal", out=tmp / "morris", **kw))
        regression = timed("regression", lambda: regression_study(
            sizes["samples"], noise, seed, "tidal", out=tmp / "regression", **kw))
        het = timed("heterogeneity", lambda: heterogeneity_study(
            sizes["per_group"], 0.1, seed, "tidal", out=tmp / "heterogeneity", **kw))

        def compare():
            make_example_dataset(tmp / "compare-data", seed=EXAMPLE_SEED)
            return compare_study(tmp / "compare-data" / "manifest.csv", out=tmp / "compare",
                                 **kw)

        cmp = timed("compare", compare)
        inv = timed("investigation", lambda: investigate(
            sizes["inv_subjects"], sizes["inv_model"], seed, progress=progress,
            scheduler=scheduler, store=folder.store, **workers))
        readings = timed("table1_readings", table1.investigate_table1)
        comparison = headline_comparison(morris, regression, het, cmp, inv)
        mcomp = morris_comparison(morris.table)
        prov = provenance(
            seed=seed, quick=bool(quick), sizes=dict(sizes), method="tidal",
            regression_noise_f=noise, heterogeneity_jitter=0.1, example_seed=EXAMPLE_SEED,
            n_workers=morris.summary["n_workers"], started=started.isoformat(
                timespec="seconds"),
            window={"discard_s": cm.DISCARD, "window_s": cm.WINDOW},
            failures={"morris": morris.summary["n_failed"],
                      "regression": regression.summary["n_failed"],
                      "heterogeneity": het.summary["n_failed_runs"],
                      "compare": cmp.summary["n_failed"],
                      "investigation": int(inv["n_failed"].fillna(0).sum())},
            timings_s=timings)
        result = ReproduceResult(comparison=comparison, morris_comparison=mcomp,
                                 investigation=inv, reach=investigation_reach(inv),
                                 studies=dict(morris=morris, regression=regression,
                                              heterogeneity=het, compare=cmp),
                                 provenance=prov, table1=readings,
                                 table1_verdict=table1.verdict(readings),
                                 table1_reach=table1.REACH,
                                 labels=dict(factors={f: FACTOR_LABELS[f] for f in FACTORS},
                                             outputs={o: OUTPUT_LABELS[o] for o in OUTPUTS}))
        for name, df in result.tables.items():
            write_table(df, folder.final, name)
        prov["run_time_s"] = time.perf_counter() - t0
        write_report(result, folder.final / "report.html", figures_from=tmp)
        write_json(prov, folder.final / "provenance.json")
    result.out = Path(out)
    for name, r in result.studies.items():
        r.out = Path(out) / name
    return result
