"""Statistics of group studies: one-way ANOVA and Tukey's HSD, paired and unpaired t-tests.

:func:`group_statistics` compares ratios between several groups (the
heterogeneity study, paper Fig. 3a-b), :func:`group_tests` between two (the
comparison of recorded groups, Fig. 3c-d, their ratios per subject by
:func:`ratio_table`); both refuse too few or non-finite
values with an :class:`~istlung.errors.IstlungError` (docs/studies.md).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import f_oneway, ttest_ind, ttest_rel, tukey_hsd

from istlung.errors import IstlungError

#: Ratios of the heterogeneity study: (column, label).
HETEROGENEITY_RATIOS = (("elv_ratio", "ELV60/ELV180"), ("qp_ratio", "Qp60/Qp180"))

#: Ratios of the group comparison: (column, label).
COMPARE_RATIOS = (("elv_ratio", "ELV ratio"), ("qp_ratio", "Qp ratio"))


def group_statistics(table: pd.DataFrame, groups, *, group_col: str = "group",
                     ratios=HETEROGENEITY_RATIOS) -> tuple[pd.DataFrame, ...]:
    """One-way ANOVA, Tukey HSD and group summaries of the ratios.

    Parameters
    ----------
    table : DataFrame
        Per-subject table with ``group_col``, ``status`` and the ratio columns.
    groups : sequence of str
        Groups in order.
    group_col : str
        Column holding the group label.
    ratios : sequence of (column, label)
        Ratio columns to test.

    Returns
    -------
    anova, tukey, groups : DataFrame

    Raises
    ------
    IstlungError
        A group with fewer than 2 subjects with finite ratios.
    """
    ok = table[table["status"] == "ok"]
    a_rows, t_rows, g_rows = [], [], []
    for col, label in ratios:
        samples = []
        for g in groups:
            x = ok.loc[ok[group_col] == g, col].to_numpy(float)
            if not np.all(np.isfinite(x)):
                raise IstlungError(f"non-finite {label} in group {g!r}")
            if x.size < 2:
                raise IstlungError(f"group {g!r} has {x.size} subject(s) with {label}: the "
                                   "ANOVA needs at least 2 per group")
            samples.append(x)
            g_rows.append(dict(ratio=col, label=label, group=g, n=int(x.size),
                               mean=float(x.mean()), sd=float(x.std(ddof=1)),
                               median=float(np.median(x)), min=float(x.min()),
                               max=float(x.max())))
        res = f_oneway(*samples)
        n = sum(s.size for s in samples)
        a_rows.append(dict(ratio=col, label=label, F=float(res.statistic),
                           p_value=float(res.pvalue), df_between=len(samples) - 1,
                           df_within=n - len(samples), n=n,
                           **{f"mean_{g}": float(s.mean())
                              for g, s in zip(groups, samples, strict=True)}))
        hsd = tukey_hsd(*samples)
        ci = hsd.confidence_interval(0.95)
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                t_rows.append(dict(ratio=col, label=label, group_a=groups[i],
                                   group_b=groups[j],
                                   mean_difference=float(hsd.statistic[i, j]),
                                   p_value=float(hsd.pvalue[i, j]),
                                   ci_low=float(ci.low[i, j]), ci_high=float(ci.high[i, j])))
    return pd.DataFrame(a_rows), pd.DataFrame(t_rows), pd.DataFrame(g_rows)


def group_tests(ratios: pd.DataFrame, groups: list, paired: bool,
                labels=COMPARE_RATIOS) -> pd.DataFrame:
    """Paired or unpaired t-tests of each ratio between the two groups.

    Parameters
    ----------
    ratios : DataFrame
        One row per (subject, group) with ``subject``, ``group`` and the ratio columns.
    groups : list of str
        The two groups, ``a`` then ``b``.
    paired : bool
        Paired t-test on the subjects in both groups, else Student's t-test.
    labels : sequence of (column, label)
        Ratio columns to test.

    Returns
    -------
    DataFrame
        Per ratio: ``test``, ``statistic``, ``p_value``, ``df``, group sizes and means.

    Raises
    ------
    IstlungError
        Fewer than 2 pairs (paired) or 2 subjects per group (unpaired), or non-finite values.
    """
    a_name, b_name = groups
    rows = []
    for col, label in labels:
        a = ratios[ratios["group"] == a_name].set_index("subject")[col]
        b = ratios[ratios["group"] == b_name].set_index("subject")[col]
        if paired:
            common = [s for s in a.index if s in b.index]
            if len(common) < 2:
                raise IstlungError(f"the paired t-test of the {label} needs at least 2 subjects "
                                   f"with ratios in both groups; found {len(common)}")
            x, y = a.loc[common].to_numpy(float), b.loc[common].to_numpy(float)
            res = ttest_rel(x, y)
            df = len(common) - 1
        else:
            x, y = a.to_numpy(float), b.to_numpy(float)
            if x.size < 2 or y.size < 2:
                raise IstlungError(f"the t-test of the {label} needs at least 2 subjects per "
                                   f"group; found {x.size} ({a_name}) and {y.size} ({b_name})")
            res = ttest_ind(x, y, equal_var=True)
            df = x.size + y.size - 2
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise IstlungError(f"non-finite {label} values reached the t-test")
        rows.append(dict(ratio=col, label=label, test="paired" if paired else "unpaired",
                         scipy_function="ttest_rel" if paired else "ttest_ind",
                         group_a=a_name, group_b=b_name, n_a=int(x.size), n_b=int(y.size),
                         mean_a=float(x.mean()), mean_b=float(y.mean()),
                         mean_difference=float(x.mean() - y.mean()),
                         statistic=float(res.statistic), p_value=float(res.pvalue), df=df))
    return pd.DataFrame(rows)


def ratio_table(recs: pd.DataFrame, short: float, long_: float) -> pd.DataFrame:
    """ELV and Qp ratios (short / long period) per (subject, group) with both periods.

    Parameters
    ----------
    recs : DataFrame
        One row per recording: ``subject``, ``group``, ``period`` [s], ``status``,
        ``elv`` [L] and ``qp`` [L/min].
    short, long_ : float, [s]
        The two periods.

    Returns
    -------
    DataFrame
        One row per (subject, group) with one successful recording at each period
        and finite ratios: ``elv_short``, ``elv_long``, ``qp_short``, ``qp_long``,
        ``elv_ratio``, ``qp_ratio`` (the input for :func:`group_tests`).
    """
    ok = recs[recs["status"] == "ok"]
    rows = []
    for (subject, group), _g in recs.groupby(["subject", "group"], sort=False):
        a = ok[(ok["subject"] == subject) & (ok["group"] == group)]
        s, lg = a[a["period"] == short], a[a["period"] == long_]
        if len(s) != 1 or len(lg) != 1:
            continue
        s, lg = s.iloc[0], lg.iloc[0]
        er, qr = s["elv"] / lg["elv"], s["qp"] / lg["qp"]
        if not (np.isfinite(er) and np.isfinite(qr)):
            continue
        rows.append(dict(subject=subject, group=group, elv_short=s["elv"],
                         elv_long=lg["elv"], qp_short=s["qp"], qp_long=lg["qp"],
                         elv_ratio=er, qp_ratio=qr))
    cols = ["subject", "group", "elv_short", "elv_long", "qp_short", "qp_long", "elv_ratio",
            "qp_ratio"]
    return pd.DataFrame(rows, columns=cols)
