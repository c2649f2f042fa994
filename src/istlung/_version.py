"""The version of istlung, and the provenance of a result (versions, date)."""

import datetime
import platform
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("istlung")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.1.0"


def versions() -> dict:
    """Package -> version of the code that computes results: istlung, numpy, scipy, numba,
    dask and Python (a chunk store's fingerprint; what every Dask worker must match)."""
    # deferred: numba costs 310 ms at import (read once per study, by the chunk store
    # that every study command imports; dask's version from its metadata: importing dask
    # costs 130 ms, for a cluster only)
    import numba
    import numpy
    import scipy

    return {"istlung": __version__, "numpy": numpy.__version__, "scipy": scipy.__version__,
            "numba": numba.__version__, "dask": version("dask"),
            "python": platform.python_version()}


def provenance(seed=None, **params) -> dict:
    """Versions of istlung and of what it runs on, the date, ``seed`` and ``params``.

    Returns
    -------
    dict
        ``istlung``, ``numpy``, ``scipy``, ``SALib``, ``python``, ``platform``,
        ``date`` (UTC, ISO 8601, seconds), ``seed`` and ``params``.
    """
    # deferred: numpy costs 60 ms at import
    import numpy as np
    import scipy

    try:
        salib = version("SALib")
    except PackageNotFoundError:  # pragma: no cover - SALib metadata missing
        salib = "unknown"
    return {
        "istlung": __version__, "numpy": np.__version__, "scipy": scipy.__version__,
        "SALib": salib, "python": platform.python_version(), "platform": platform.platform(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "seed": seed, **params,
    }
