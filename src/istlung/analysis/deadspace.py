"""Serial deadspace by the Bohr equation across breaths (docs/model.md §10.3)."""

from __future__ import annotations

import math

import numpy as np

from istlung.analysis import _kernels
from istlung.errors import IstlungError


def bohr_deadspace(table) -> tuple[float, float]:
    """Deadspace from a regression of the Bohr equation over breaths.

    For every valid breath n,

    .. math:: V_{E,n} (F_{E'n} - F_{\\bar E,n}) = V_D (F_{E'n} - F_{I,end,n}),

    which says that the first ``V_D`` litres expired are the gas inspired last
    and the rest is alveolar gas at the end-tidal level. With the inspired
    sinusoid the right-hand factor crosses zero, so instead of averaging
    per-breath ratios, ``V_D`` is the least-squares slope through the origin of
    ``y_n = V_E,n (F_E'n - F_Ē,n)`` on ``x_n = F_E'n - F_I,end,n``:
    ``V_D = Σ x y / Σ x²``.

    Parameters
    ----------
    table : DataFrame
        A :func:`~istlung.analysis.breaths.breath_table`; columns ``ve_l`` [L],
        ``fet``, ``fe_mixed``, ``fi_end`` [fraction] and ``valid``. Invalid
        breaths and rows with non-finite values are ignored.

    Returns
    -------
    vd : float, [L]
        Serial deadspace.
    se : float, [L]
        Its standard error, ``sqrt(s² / Σ x²)`` with the residual variance
        ``s² = Σ (y - V_D x)² / (n - 1)``.

    Raises
    ------
    IstlungError
        Fewer than 2 usable breaths, or no concentration contrast
        (``Σ x² = 0``: inspired and end-tidal gas never differ).

    References
    ----------
    Bohr C., Skand Arch Physiol 1891; docs/model.md §10.3.
    """
    # the terms in one compiled pass (the elementwise NumPy expressions); the sums
    # stay NumPy's (BLAS dot products)
    cols = [np.ascontiguousarray(table[c], dtype=float)
            for c in ("ve_l", "fet", "fe_mixed", "fi_end")]
    cols.append(np.ascontiguousarray(table["valid"], dtype=bool))
    if any(c.shape != cols[0].shape or c.ndim != 1 for c in cols):
        # columns of other shapes broadcast as in NumPy's expressions (or are refused
        # there); the kernel reads each at every row
        cols = [np.ascontiguousarray(c) for c in np.broadcast_arrays(*cols)]
    x, y = _kernels.bohr_terms(*cols)
    if x.size < 2:
        raise IstlungError(f"the Bohr deadspace regression has {x.size} usable breath(s): it "
                           "needs at least 2")
    # np.dot: the BLAS dot product of `@`, with less dispatch
    sxx = float(np.dot(x, x))
    if sxx <= 0.0:
        raise IstlungError("the Bohr deadspace regression has no contrast: end-tidal and "
                           "end-inspired concentrations are equal in every breath")
    vd = float(np.dot(x, y)) / sxx
    resid = y - vd * x
    s2 = float(np.dot(resid, resid)) / (x.size - 1)
    return vd, math.sqrt(s2 / sxx)
