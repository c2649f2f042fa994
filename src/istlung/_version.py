"""The version of istlung, and the provenance of a result (versions, date)."""

import datetime
import platform
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("istlung")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.1.0"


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
