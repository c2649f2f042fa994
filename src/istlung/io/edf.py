"""EDF and EDF+ recordings, read with the optional library ``edfio``.

Channels are chosen by label (``Flow``, ``N2O`` ...) like the columns of a
table; the physical dimension of each signal is its unit. Needs the optional
extra ``pip install 'istlung[formats]'``.
"""

from __future__ import annotations

import warnings
from os import PathLike
from pathlib import Path

from istlung.errors import IstlungError
from istlung.io.tables import INSTALL, channels_to_recording, optional_library
from istlung.recording import Recording

__all__ = ["INSTALL", "read_edf"]


def read_edf(path: str | PathLike, **options) -> Recording:
    """Read an EDF/EDF+ file; options as :func:`istlung.io.read_recording`.

    Parameters
    ----------
    path : str or path-like
        ``.edf`` file (EDF or continuous EDF+).
    **options
        The reading options of :func:`istlung.io.read_recording` but
        ``time_col`` and ``time_unit``; the column options name channel labels.

    Returns
    -------
    Recording
        Its time [s] starts at 0, sampled at the rate of the flow channel.

    Raises
    ------
    IstlungError
        ``edfio`` not installed, unreadable or discontinuous file, channels
        missing or ambiguous.
    """
    edfio = optional_library("edfio", "EDF")
    p = Path(path)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            edf = edfio.read_edf(p)
            signals = list(edf.signals)
            for sig in signals:
                _ = sig.data  # decode now, inside the error handling
    except Exception as exc:  # edfio raises ValueError, OSError, struct errors ...
        raise IstlungError(f"{p.name}: not a readable EDF file ({exc})".replace("\n", " ")) \
            from None
    notes = [f"EDF: {w.message}" for w in caught]
    if not getattr(edf, "is_continuous", True):
        raise IstlungError(f"{p.name}: discontinuous EDF+ (EDF+D) is not supported; export "
                           "the recording as one continuous segment")
    meta: dict = {}
    try:
        meta["start"] = edf.startdatetime.isoformat()
    except Exception:  # anonymised or missing start date
        pass
    read = {"format": "edf", "warnings": notes}
    return channels_to_recording([s.label.strip() for s in signals],
                                 [s.physical_dimension.strip() for s in signals],
                                 [float(s.sampling_frequency) for s in signals],
                                 lambda k: signals[k].data, options, source=p.name, meta=meta,
                                 read=read)
