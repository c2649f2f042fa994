"""WFDB records (PhysioNet format), read with the optional library ``wfdb``.

The path is the record's ``.hea`` header (or its ``.dat`` signal file);
channels are chosen by signal name like the columns of a table and the
header's units are their units. Needs ``pip install 'istlung[formats]'``.
"""

from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np

from istlung.errors import IstlungError
from istlung.io.tables import INSTALL, channels_to_recording, optional_library
from istlung.recording import Recording

__all__ = ["INSTALL", "read_wfdb"]


def read_wfdb(path: str | PathLike, **options) -> Recording:
    """Read a WFDB record; options as :func:`istlung.io.read_recording`.

    Parameters
    ----------
    path : str or path-like
        The record's ``.hea`` file (or the ``.dat`` beside it).
    **options
        ``flow_col``, ``volume_col``, ``fn2o_col`` (signal names), unit
        options and ``inspiration_sign``.

    Returns
    -------
    Recording
        Time from the flow signal's sampling rate [s], starting at 0.

    Raises
    ------
    IstlungError
        ``wfdb`` not installed, unreadable record, signals missing or ambiguous.
    """
    wfdb = optional_library("wfdb", "WFDB")
    p = Path(path)
    name = str(p.with_suffix(""))
    try:
        rec = wfdb.rdrecord(name, smooth_frames=False)
    except Exception as exc:  # wfdb raises many kinds on a bad record
        raise IstlungError(f"{p.name}: not a readable WFDB record ({exc})".replace("\n", " ")) \
            from None
    if rec.e_p_signal is None or not rec.sig_name:
        raise IstlungError(f"{p.name}: the WFDB record holds no signals")
    spf = rec.samps_per_frame or [1] * len(rec.sig_name)
    rates = [float(rec.fs) * int(k) for k in spf]
    meta: dict = {}
    if rec.base_datetime is not None:
        meta["start"] = rec.base_datetime.isoformat()
    read = {"format": "wfdb", "warnings": []}
    return channels_to_recording(list(rec.sig_name), list(rec.units or [""] * len(rates)), rates,
                                 lambda k: np.asarray(rec.e_p_signal[k], dtype=np.float64),
                                 options, source=p.name, meta=meta, read=read)
