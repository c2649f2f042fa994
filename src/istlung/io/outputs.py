"""Writers of result tables: a DataFrame as CSV and Parquet."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_table(df, folder, name: str) -> None:
    """Write ``df`` as ``name.csv`` and ``name.parquet`` in ``folder``.

    Parameters
    ----------
    df : pandas.DataFrame
        The table; in Parquet a column of mixed objects (not all text, not all
        booleans) is written as text (None as "").
    folder : path-like
        An existing folder.
    name : str
        The file name without its extension.
    """
    folder = Path(folder)
    df.to_csv(folder / f"{name}.csv", index=False)
    pq = df.copy()
    for c in pq.columns:  # Parquet needs one type per column: mixed objects become text
        if pq[c].dtype == object and not all(isinstance(v, str) for v in pq[c]):
            if not all(isinstance(v, (bool, np.bool_)) for v in pq[c]):
                pq[c] = [v if isinstance(v, str) else ("" if v is None else str(v))
                         for v in pq[c]]
    pq.to_parquet(folder / f"{name}.parquet", index=False)
