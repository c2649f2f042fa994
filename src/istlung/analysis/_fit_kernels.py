"""Compiled kernels of the classic fits: the sine fit, the tidal breath-pair
regression and the per-breath sinusoid solution, each with the recirculation
fixed point of :func:`~istlung.analysis.recirculation.solve_with_recirculation`.

:func:`~istlung.analysis.tidal.tidal_fit` and
:func:`~istlung.analysis.sinusoid.sinusoid_fit` (the per-breath lung model)
document the methods; these kernels compute their default paths in one call
each, on the hundred-odd breaths of a window, instead of a few hundred small
NumPy operations. Every kernel returns a status: 0 when it computed the
result, otherwise the Python code runs instead and raises or warns as it
always did (too few breaths, an ill-conditioned or singular design, no
oscillation, a ``Q_P <= 0`` or a fixed point that does not converge).

Arithmetic: the same floating-point numbers as the NumPy code. Elementwise
expressions are written in the order of the NumPy formulation (no fast-math);
NumPy's complex multiply (its AVX2 and AVX-512 loops) rounds each part once
with a fused multiply-add, so :func:`_cmul` does too (the kernels run only
where NumPy does so, :data:`AVAILABLE`), while Python's scalar complex arithmetic
(:func:`_cprod`, :func:`_cquot`) does not. Sums and means that NumPy takes
with ``np.sum`` / ``np.mean`` use its pairwise summation
(:func:`pairwise_sum`), the body's transfer function the order of
:func:`~istlung.analysis.recirculation._transfer`. The products and inverses
(``@``, ``np.linalg.inv``) call the very BLAS and LAPACK routines NumPy calls,
with its arguments (:func:`_numpy_blas`): their summation order belongs to the
library and the processor, so it is not written again here. The bits matter:
the per-breath standard errors are central differences with a relative step
of 1e-6, which turn a rounding difference of the sine coefficients into one of
1e-10 in the errors.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import sys
from fractions import Fraction

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from istlung.analysis._kernels import _np_sum, per_breath_rows, tidal_rows
from istlung.analysis.recirculation import MAX_ITERATIONS, QP_TOL

#: Frobenius condition bound ``|A|_F |A⁻¹|_F`` below which a sine fit's normal matrix is
#: taken as conditioned without its eigenvalues (100 times below the limit of 1e12: the
#: computed inverse is accurate to far better than that); above it the Python fit
#: decides (:func:`~istlung.analysis.sinusoid._conditioned_inverse`).
FROBENIUS_BOUND = 1e10

#: Statuses of the kernels: computed, or why the Python code must decide.
OK, FEW, SINGULAR, NO_OSCILLATION, FIXED_POINT = 0, 1, 2, 3, 4

_NO_OTHERS = np.zeros(0)


# --------------------------------------------------------------------------- NumPy's BLAS

#: CBLAS enumerations.
ROW_MAJOR, COL_MAJOR, NO_TRANS, TRANS, UPPER = 101, 102, 111, 112, 121


def _numpy_blas() -> dict:
    """Addresses of the BLAS and LAPACK routines NumPy's own ``@``, ``np.dot`` and
    ``np.linalg.inv`` call (the OpenBLAS of NumPy's wheels, 64-bit integers), so that
    the kernels' products and inverses are NumPy's, bit for bit; empty when NumPy
    was built with another library (the Python code then computes the fits)."""
    blas = np.__config__.CONFIG.get("Build Dependencies", {}).get("blas", {})
    if blas.get("name") != "scipy-openblas" or "USE64BITINT" not in str(
            blas.get("openblas configuration", "")):
        return {}
    libs = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    found = sorted(glob.glob(os.path.join(libs, "libscipy_openblas64_*.so")))
    if len(found) != 1:
        return {}
    try:
        # the library NumPy loaded, or none (RTLD_NOLOAD: never a second copy)
        lib = ctypes.CDLL(found[0], mode=getattr(os, "RTLD_NOLOAD", 0) | ctypes.RTLD_LOCAL)
        return {name: ctypes.cast(getattr(lib, symbol), ctypes.c_void_p).value
                for name, symbol in (("ddot", "scipy_cblas_ddot64_"),
                                     ("dgemv", "scipy_cblas_dgemv64_"),
                                     ("dsyrk", "scipy_cblas_dsyrk64_"),
                                     ("dgesv", "scipy_dgesv_64_"))}
    except (OSError, AttributeError):
        return {}


def _numpy_multiplies_fused() -> bool:
    """Whether NumPy multiplies a complex scalar into a complex array with one fused
    multiply-add per part (its AVX2 and AVX-512 loops do; others round twice), as
    :func:`_cmul` does: checked on values where the two roundings differ, against
    the exact products (fractions)."""
    rng = np.random.default_rng(0)
    for n in (5, 100):
        z = rng.standard_normal(n) + 1j * rng.standard_normal(n)
        h = complex(0.1 + 1e-9, -0.3 - 1e-9)
        got = h * z
        for zk, gk in zip(z.tolist(), got.tolist(), strict=True):
            re = float(Fraction(h.real) * Fraction(zk.real) - Fraction(h.imag * zk.imag))
            im = float(Fraction(h.real) * Fraction(zk.imag) + Fraction(h.imag * zk.real))
            if (re, im) != (gk.real, gk.imag):
                return False
    return True


_BLAS = _numpy_blas()

#: Whether the kernels can run: NumPy's BLAS is bound, NumPy's complex products are
#: fused (:func:`_numpy_multiplies_fused`), and Python's mixed real-complex
#: arithmetic is that of Python 3.11-3.13 (a float promoted to a complex with a zero
#: imaginary part, which :func:`_cprod` and :func:`_cquot` follow; Python 3.14
#: follows the C rules instead); else the Python code runs, with the same numbers.
AVAILABLE = len(_BLAS) == 4 and sys.version_info < (3, 14) and _numpy_multiplies_fused()

#: The routines' addresses, passed to the kernels (0 when not bound).
BLAS = np.array([_BLAS.get(k, 0) for k in ("ddot", "dgemv", "dsyrk", "dgesv")],
                dtype=np.int64)


def _data(context, builder, ty, value):
    """The data pointer (``double*`` or ``int64*``) of an array argument."""
    ptr = context.make_array(ty)(context, builder, value).data
    return builder.bitcast(ptr, context.get_value_type(ty.dtype).as_pointer())


def _c_array(ty, dtype) -> bool:
    return isinstance(ty, types.Array) and ty.layout == "C" and ty.dtype == dtype


@intrinsic
def _ddot(typingctx, addr, n, x, incx, y, incy):
    """``cblas_ddot(n, x, incx, y, incy)`` at ``addr``."""
    if not (_c_array(x, types.float64) and _c_array(y, types.float64)):
        return None
    sig = types.float64(types.int64, types.int64, x, types.int64, y, types.int64)

    def codegen(context, builder, signature, args):
        i64, dp = ir.IntType(64), ir.DoubleType().as_pointer()
        fnty = ir.FunctionType(ir.DoubleType(), [i64, dp, i64, dp, i64])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(fn, [args[1], _data(context, builder, signature.args[2], args[2]),
                                 args[3], _data(context, builder, signature.args[4], args[4]),
                                 args[5]])

    return sig, codegen


@intrinsic
def _dgemv(typingctx, addr, order, trans, m, n, a, lda, x, y):
    """``cblas_dgemv(order, trans, m, n, 1.0, a, lda, x, 1, 0.0, y, 1)`` at ``addr``."""
    if not all(_c_array(v, types.float64) for v in (a, x, y)):
        return None
    i = types.int64
    sig = types.void(i, i, i, i, i, a, i, x, y)

    def codegen(context, builder, signature, args):
        i32, i64, d = ir.IntType(32), ir.IntType(64), ir.DoubleType()
        dp = d.as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [i32, i32, i64, i64, d, dp, i64, dp, i64, d,
                                               dp, i64])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        one = ir.Constant(i64, 1)
        builder.call(fn, [builder.trunc(args[1], i32), builder.trunc(args[2], i32), args[3],
                          args[4], ir.Constant(d, 1.0),
                          _data(context, builder, signature.args[5], args[5]), args[6],
                          _data(context, builder, signature.args[7], args[7]), one,
                          ir.Constant(d, 0.0),
                          _data(context, builder, signature.args[8], args[8]), one])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _dsyrk(typingctx, addr, n, k, a, c):
    """``cblas_dsyrk(RowMajor, Upper, Trans, n, k, 1.0, a, n, 0.0, c, n)`` at ``addr``:
    the upper triangle of ``aᵀa`` for ``a`` of ``k`` rows and ``n`` columns."""
    if not (_c_array(a, types.float64) and _c_array(c, types.float64)):
        return None
    i = types.int64
    sig = types.void(i, i, i, a, c)

    def codegen(context, builder, signature, args):
        i32, i64, d = ir.IntType(32), ir.IntType(64), ir.DoubleType()
        dp = d.as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [i32, i32, i32, i64, i64, d, dp, i64, d, dp,
                                               i64])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [ir.Constant(i32, ROW_MAJOR), ir.Constant(i32, UPPER),
                          ir.Constant(i32, TRANS), args[1], args[2], ir.Constant(d, 1.0),
                          _data(context, builder, signature.args[3], args[3]), args[1],
                          ir.Constant(d, 0.0),
                          _data(context, builder, signature.args[4], args[4]), args[1]])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _dgesv(typingctx, addr, ints, a, ipiv, b):
    """LAPACK ``dgesv(n, nrhs, a, lda, ipiv, b, ldb, info)`` at ``addr``, with
    ``ints`` = ``[n, nrhs, lda, ldb, info]`` (int64)."""
    if not (_c_array(ints, types.int64) and _c_array(a, types.float64)
            and _c_array(ipiv, types.int64) and _c_array(b, types.float64)):
        return None
    sig = types.void(types.int64, ints, a, ipiv, b)

    def codegen(context, builder, signature, args):
        i64p, dp = ir.IntType(64).as_pointer(), ir.DoubleType().as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [i64p, i64p, dp, i64p, i64p, dp, i64p, i64p])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        p = _data(context, builder, signature.args[1], args[1])
        at = [builder.gep(p, [ir.Constant(ir.IntType(64), j)]) for j in range(5)]
        builder.call(fn, [at[0], at[1], _data(context, builder, signature.args[2], args[2]),
                          at[2], _data(context, builder, signature.args[3], args[3]),
                          _data(context, builder, signature.args[4], args[4]), at[3], at[4]])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``fma``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@njit(cache=True, error_model="numpy", inline="always")
def _cmul(ar, ai, br, bi):
    """``(ar + i ai) (br + i bi)`` as NumPy multiplies complex arrays in its AVX2 and
    AVX-512 loops (each part one fused multiply-add; the kernels run only where
    NumPy does so, see :data:`AVAILABLE`)."""
    return _fma(ar, br, -(ai * bi)), _fma(ar, bi, ai * br)


@njit(cache=True, error_model="numpy", inline="always")
def _cprod(ar, ai, br, bi):
    """``(ar + i ai) (br + i bi)`` as Python multiplies complex numbers."""
    return ar * br - ai * bi, ar * bi + ai * br


@njit(cache=True, error_model="numpy", inline="always")
def _cquot(ar, ai, br, bi):
    """``(ar + i ai) / (br + i bi)`` as Python divides complex numbers (CPython's
    ``_Py_c_quot``; the denominator is not zero here)."""
    if abs(br) >= abs(bi):
        ratio = bi / br
        denom = br + bi * ratio
        return (ar + ai * ratio) / denom, (ai - ar * ratio) / denom
    ratio = br / bi
    denom = br * ratio + bi
    return (ar * ratio + ai) / denom, (ai * ratio - ar) / denom


# --------------------------------------------------------------------------- sums


#: NumPy's ``np.sum`` of a contiguous float64 array, bit for bit: the breath
#: kernels' pairwise sum (:func:`istlung.analysis._kernels._np_sum`).
pairwise_sum = _np_sum


@njit(cache=True, error_model="numpy")
def centred_squares(y):
    """``np.sum((y - y.mean()) ** 2)``, the same bits."""
    m = pairwise_sum(y) / y.size
    d = np.empty(y.size)
    for k in range(y.size):
        d[k] = (y[k] - m) ** 2
    return pairwise_sum(d)


@njit(cache=True, error_model="numpy", inline="always")
def _dot(blas, a, b):
    """``a @ b`` of two contiguous 1-D arrays as NumPy's ``DOUBLE_dot`` computes it:
    ``0.0 + cblas_ddot``."""
    return 0.0 + _ddot(blas[0], a.size, a, 1, b, 1)


@njit(cache=True, error_model="numpy")
def _gram(blas, x):
    """``x.T @ x`` of a C-ordered matrix as NumPy's ``@`` computes it: ``dsyrk`` of
    the upper triangle, copied to the lower."""
    n, p = x.shape
    g = np.zeros((p, p))
    _dsyrk(blas[2], p, n, x, g)
    for i in range(p):
        for j in range(i + 1, p):
            g[j, i] = g[i, j]
    return g


@njit(cache=True, error_model="numpy", inline="always")
def _tmatvec(blas, x, y):
    """``x.T @ y`` (``x`` C-ordered ``n × p``) as NumPy's ``@``: row-major ``dgemv``."""
    n, p = x.shape
    out = np.zeros(p)
    _dgemv(blas[1], ROW_MAJOR, TRANS, n, p, x, p, y, out)
    return out


@njit(cache=True, error_model="numpy", inline="always")
def _matvec(blas, a, v):
    """``a @ v`` (``a`` C-ordered ``m × p``) as NumPy's ``@``: column-major ``dgemv``."""
    m, p = a.shape
    out = np.zeros(m)
    _dgemv(blas[1], COL_MAJOR, TRANS, p, m, a, p, v, out)
    return out


@njit(cache=True, error_model="numpy")
def _inv(blas, a):
    """``(ok, np.linalg.inv(a))`` of a symmetric matrix as NumPy computes it (LAPACK
    ``dgesv`` on the identity); ``ok`` False where NumPy raises (a zero pivot)."""
    p = a.shape[0]
    lu = a.T.copy()                   # column-major, as NumPy hands it to LAPACK
    b = np.zeros((p, p))
    for i in range(p):
        b[i, i] = 1.0
    ints = np.array([p, p, p, p, 0], dtype=np.int64)
    ipiv = np.zeros(p, dtype=np.int64)
    _dgesv(blas[3], ints, lu, ipiv, b)
    return ints[4] == 0, b.T.copy()


@njit(cache=True, error_model="numpy")
def _complex_parts_sum(x):
    """The sum of up to 64 floats in the order of NumPy's pairwise sum of a complex
    array's parts (:func:`~istlung.analysis.recirculation._pairwise`)."""
    m = x.size
    if m < 4:
        tot = -0.0
        for v in x:
            tot += v
        return tot
    r0, r1, r2, r3 = x[0], x[1], x[2], x[3]
    i = 4
    stop = m - m % 4
    while i < stop:
        r0 += x[i]
        r1 += x[i + 1]
        r2 += x[i + 2]
        r3 += x[i + 3]
        i += 4
    tot = (r0 + r1) + (r2 + r3)
    while i < m:
        tot += x[i]
        i += 1
    return tot


# --------------------------------------------------------------------------- body transfer


@njit(cache=True, error_model="numpy", inline="always")
def _quotient(ar, ai, br, bi):
    """:func:`~istlung.analysis.recirculation._quotient`: Smith's division as NumPy
    divides complex arrays."""
    if abs(br) >= abs(bi):
        rat = bi / br
        scl = 1.0 / (br + bi * rat)
        return (ar + ai * rat) * scl, (ai - ar * rat) * scl
    rat = br / bi
    scl = 1.0 / (bi + br * rat)
    return (ar * rat + ai) * scl, (ai * rat - ar) * scl


@njit(cache=True, error_model="numpy")
def transfer(omega, qp, frac, vstar):
    """``H(ω)`` [-] at ``qp`` [L/min] as ``(Re, Im)``: the bits of
    :func:`~istlung.analysis.recirculation._transfer` (checked arguments, at most
    64 compartments with flow)."""
    s = qp / 60.0
    re = np.empty(frac.size)
    im = np.empty(frac.size)
    for k in range(frac.size):
        q = frac[k]
        re[k], im[k] = _quotient(q, 0.0, 1.0, omega * (vstar[k] / (q * s)))
    return _complex_parts_sum(re), _complex_parts_sum(im)


@njit(cache=True, error_model="numpy")
def transfer_slope(omega, qp, frac, vstar):
    """``dH/dQ_P`` [1/(L/min)] as ``(Re, Im)``: the bits of
    :func:`~istlung.analysis.recirculation.body_transfer_slope` (checked
    arguments, at most 64 compartments with flow)."""
    s = qp / 60.0
    re = np.empty(frac.size)
    im = np.empty(frac.size)
    for k in range(frac.size):
        wt = omega * (vstar[k] / (frac[k] * s))
        re[k], im[k] = _quotient(0.0, frac[k] * wt, 1.0 - wt * wt, wt + wt)
    # complex / float as Python 3.11 divides: by the complex (qp, 0)
    return _cquot(_complex_parts_sum(re), _complex_parts_sum(im), qp, 0.0)


# --------------------------------------------------------------------------- linear algebra


@njit(cache=True, error_model="numpy", inline="always")
def _lu_2x2(a00, a01, a10, a11):
    """:func:`~istlung.analysis.sinusoid._lu_2x2` (dgetrf's steps); ``ok`` False
    for a zero pivot."""
    swap = abs(a10) > abs(a00)
    if swap:
        a00, a01, a10, a11 = a10, a11, a00, a01
    lo = 0.0
    u11 = 0.0
    ok = a00 != 0.0
    if ok:
        lo = a10 * (1.0 / a00)
        u11 = a11 - lo * a01
        ok = u11 != 0.0
    return ok, swap, a00, a01, lo, u11


@njit(cache=True, error_model="numpy", inline="always")
def _solve_2x2(a00, a01, a10, a11, b0, b1):
    """:func:`~istlung.analysis.sinusoid.solve_2x2`, the same bits; ``ok`` False
    where it raises."""
    ok, swap, u00, u01, lo, u11 = _lu_2x2(a00, a01, a10, a11)
    if swap:
        b0, b1 = b1, b0
    if not ok:
        return False, 0.0, 0.0
    x1 = (b1 - lo * b0) / u11
    return True, (b0 - u01 * x1) / u00, x1


@njit(cache=True, error_model="numpy", inline="always")
def _inverse_diagonal_2x2(a00, a01, a10, a11):
    """The diagonal of :func:`~istlung.analysis.sinusoid.inverse_2x2`, the same
    bits; ``ok`` False where it raises."""
    ok, swap, u00, u01, lo, u11 = _lu_2x2(a00, a01, a10, a11)
    if not ok:
        return False, 0.0, 0.0
    d0, d1 = 1.0 / u00, 1.0 / u11
    # first unit column: (1, 0), or (0, 1) after a row swap
    b0, b1 = (0.0, 1.0) if swap else (1.0, 0.0)
    x1 = (b1 - lo * b0) * d1
    c00 = (b0 - u01 * x1) * d0
    b0, b1 = (1.0, 0.0) if swap else (0.0, 1.0)
    c11 = (b1 - lo * b0) * d1
    return True, c00, c11


@njit(cache=True, error_model="numpy", inline="always")
def _det_2x2(s00, s01, s11):
    """:func:`~istlung.analysis.tidal._det_2x2`; NaN for a singular matrix."""
    half = 0.5 * (s00 + s11)
    disc = math.hypot(0.5 * (s00 - s11), s01)
    lo = half - disc
    if not (lo > 0.0 and (half + disc) / lo <= 1e14):
        return math.nan
    return s00 * s11 - s01 * s01


# --------------------------------------------------------------------------- sine fit


@njit(cache=True, error_model="numpy")
def _design(t, omega, drift, others):
    """Design matrix of :func:`~istlung.analysis.sinusoid.fit_sine`."""
    n = t.size
    p = (4 if drift else 3) + 2 * others.size
    x = np.empty((n, p))
    tm = pairwise_sum(t) / n if drift else 0.0
    for k in range(n):
        tk = t[k]
        x[k, 0] = 1.0
        x[k, 1] = math.sin(omega * tk)
        x[k, 2] = math.cos(omega * tk)
        j = 3
        if drift:
            x[k, 3] = tk - tm
            j = 4
        for w in others:
            x[k, j] = math.sin(w * tk)
            x[k, j + 1] = math.cos(w * tk)
            j += 2
    return x


@njit(cache=True, error_model="numpy")
def sine_fit(blas, t, y, omega, drift, others):
    """Least squares of :func:`~istlung.analysis.sinusoid.fit_sine`, with NumPy's
    products and inverse (the same bits).

    Returns ``(status, coef, unit, rss, sst)``: the coefficients, ``(XᵀX)⁻¹``,
    the residual and the centred sums of squares. Status :data:`FEW` for
    ``t.size <= p``, :data:`SINGULAR` when ``XᵀX`` has a zero pivot or a
    Frobenius condition bound of :data:`FROBENIUS_BOUND` or more (the Python
    fit decides from the eigenvalues then).
    """
    n = t.size
    p = (4 if drift else 3) + 2 * others.size
    coef = np.zeros(p)
    unit = np.zeros((p, p))
    if n <= p:
        return FEW, coef, unit, math.nan, math.nan
    x = _design(t, omega, drift, others)
    xtx = _gram(blas, x)
    ok, unit = _inv(blas, xtx)
    if not ok:
        return SINGULAR, coef, unit, math.nan, math.nan
    # np.vdot of the matrices: dot products of their flattened values
    bound = math.sqrt(_dot(blas, xtx.ravel(), xtx.ravel()) * _dot(blas, unit.ravel(),
                                                                   unit.ravel()))
    if not bound < FROBENIUS_BOUND:
        return SINGULAR, coef, unit, math.nan, math.nan
    coef = _matvec(blas, unit, _tmatvec(blas, x, y))
    resid = y - _matvec(blas, x, coef)
    return OK, coef, unit, _dot(blas, resid, resid), centred_squares(y)


# --------------------------------------------------------------------------- tidal fit


@njit(cache=True, error_model="numpy")
def contiguous_pairs(valid, i_end, i_insp):
    """Row positions n whose breath and predecessor are valid and contiguous
    (``i_end[n-1] == i_insp[n]``): :func:`~istlung.analysis.tidal.tidal_pairs`."""
    out = np.empty(max(valid.size - 1, 0), dtype=np.int64)
    m = 0
    for k in range(1, valid.size):
        if valid[k] and valid[k - 1] and i_end[k - 1] == i_insp[k]:
            out[m] = k
            m += 1
    return out[:m]


@njit(cache=True, error_model="numpy")
def _venous_phasors(blas, valid, fet, ts, te, n, omega):
    """``M_A`` and the phasors ``â_A e^{iω t_n}`` (real, imaginary parts) at the rows
    ``n`` of :func:`~istlung.analysis.tidal._venous_sine`; status of its sine fit."""
    keep = np.flatnonzero(valid & np.isfinite(fet) & np.isfinite(te))
    st, coef, _, _, _ = sine_fit(blas, te[keep], fet[keep], omega, True, _NO_OTHERS)
    zr = np.empty(n.size)
    zi = np.empty(n.size)
    # amp = b - i a times exp(i ω t_mid), whose argument NumPy forms as (0, ω t_mid)
    ar, ai = coef[2], -coef[1]
    for k in range(n.size):
        arg = omega * (0.5 * (ts[n[k]] + te[n[k]]))
        zr[k], zi[k] = _cmul(ar, ai, math.cos(arg), math.sin(arg))
    return st, coef[0], zr, zi


@njit(cache=True, error_model="numpy")
def _gram5(blas, c0, c1, c2, c3, c4):
    """``g.T @ g`` of ``g = np.column_stack((c0, c1, c2, c3, c4))``."""
    g = np.empty((c0.size, 5))
    g[:, 0], g[:, 1], g[:, 2], g[:, 3], g[:, 4] = c0, c1, c2, c3, c4
    return _gram(blas, g)


@njit(cache=True, error_model="numpy", inline="always")
def _normal_sums_qp(g, hr, hi):
    """:func:`~istlung.analysis.tidal._normal_sums_solver`'s ``solve(h)`` [L/min]
    from the Gram matrix ``g``; NaN for a singular system."""
    a, b = hr, -hi
    s00, r0 = g[0, 0], g[0, 4]
    s01 = g[0, 1] + a * g[0, 2] + b * g[0, 3]
    s11 = (g[1, 1] + a * a * g[2, 2] + b * b * g[3, 3]
           + 2.0 * (a * g[1, 2] + b * g[1, 3] + a * b * g[2, 3]))
    r1 = g[1, 4] + a * g[2, 4] + b * g[3, 4]
    det = _det_2x2(s00, s01, s11)
    return (s00 * r1 - s01 * r0) / det * 60.0


@njit(cache=True, error_model="numpy")
def fixed_point_tidal(g, omega, frac, vstar):
    """The iteration of :func:`~istlung.analysis.recirculation.solve_with_recirculation`
    on :func:`_normal_sums_qp`: ``(status, qp, Re H, Im H, iterations)``, status
    :data:`SINGULAR` or :data:`FIXED_POINT` where the Python code decides."""
    hr, hi = 0.0, 0.0
    qp = _normal_sums_qp(g, hr, hi)
    for it in range(2, MAX_ITERATIONS + 1):
        if math.isnan(qp):
            return SINGULAR, qp, hr, hi, it
        if not (math.isfinite(qp) and qp > 0.0):
            return FIXED_POINT, qp, hr, hi, it
        hr, hi = transfer(omega, qp, frac, vstar)
        new = _normal_sums_qp(g, hr, hi)
        if math.isnan(new):
            return SINGULAR, qp, hr, hi, it
        if abs(new - qp) < QP_TOL:
            return OK, new, hr, hi, it
        qp = new
    return FIXED_POINT, qp, hr, hi, MAX_ITERATIONS


@njit(cache=True, error_model="numpy")
def _recirculating_venous(blas, valid, fet, ts, te, n, omega, lam_dur, fet_n, col0, y, frac,
                          vstar):
    """The mixed-venous levels ``F_v̄,n = M_A + Re{H z_n}`` of the rows ``n`` at the
    fixed point of the correction (:func:`~istlung.analysis.tidal.tidal_fit`, its
    iteration on the normal sums): ``(status, fv, Re H, Im H, iterations, z)``."""
    st, m_a, zr, zi = _venous_phasors(blas, valid, fet, ts, te, n, omega)
    fv = np.empty(n.size)
    if st != OK:
        return st, fv, 0.0, 0.0, 0, zr, zi
    g = _gram5(blas, col0, lam_dur * (m_a - fet_n), lam_dur * zr, lam_dur * zi, y)
    st, _, hr, hi, it = fixed_point_tidal(g, omega, frac, vstar)
    for k in range(n.size):
        fv[k] = m_a + _cmul(hr, hi, zr[k], zi[k])[0]
    return st, fv, hr, hi, it, zr, zi


@njit(cache=True, error_model="numpy")
def tidal_kernel(blas, valid, i_end, i_insp, fresh, fet, ve, ts, te, dur, vd, ostwald, omega,
                 frac, vstar, standard):
    """:func:`~istlung.analysis.tidal.tidal_fit` at one forcing period, with the
    standard recirculation (``standard``) or none.

    Returns ``(status, out)`` with ``out`` = ``elv`` [L], ``qp`` [L/min],
    ``elv_se`` [L], ``qp_se`` [L/min], ``r2``, ``rmse``, ``n``, ``fv``,
    ``Re H``, ``Im H``, iterations.
    """
    out = np.full(11, math.nan)
    n, y, col0 = tidal_rows(contiguous_pairs(valid, i_end, i_insp), fresh, fet, ve, vd)
    m = n.size
    if m < 3:
        return FEW, out
    lam_dur = ostwald * dur[n]
    fet_n = fet[n]
    if standard:
        st, fv, hr, hi, it, zr, zi = _recirculating_venous(
            blas, valid, fet, ts, te, n, omega, lam_dur, fet_n, col0, y, frac, vstar)
        if st != OK:
            return st, out
        fv_mean = pairwise_sum(fv) / m
    else:
        # the classic constant: np.mean of the valid breaths' end-tidal values
        known = fet[valid & np.isfinite(fet)]
        fv_mean = pairwise_sum(known) / known.size
        fv = np.full(m, fv_mean)
        hr, hi, it = 0.0, 0.0, 1
        zr = zi = np.zeros(m)
    # the last fit on the arrays, for its residuals
    col1 = lam_dur * (fv - fet_n)
    s00, r0 = _dot(blas, col0, col0), _dot(blas, col0, y)
    s01, s11, r1 = _dot(blas, col0, col1), _dot(blas, col1, col1), _dot(blas, col1, y)
    det = _det_2x2(s00, s01, s11)
    if math.isnan(det):
        return SINGULAR, out
    c0 = (s11 * r0 - s01 * r1) / det
    c1 = (s00 * r1 - s01 * r0) / det
    ok, u00, u11 = _tidal_covariance(blas, c0, c1, col0, col1, zr, zi, dur[n], s00, s01, s11,
                                     det, hr, hi, ostwald, omega, frac, vstar)
    if not ok:
        return SINGULAR, out
    resid = y - (col0 * c0 + col1 * c1)
    rss = _dot(blas, resid, resid)
    s2 = rss / (m - 2)
    sst = centred_squares(y)
    out[0], out[1] = c0, c1 * 60.0
    out[2], out[3] = math.sqrt(s2 * u00), math.sqrt(s2 * u11) * 60.0
    out[4] = 1.0 - rss / sst if sst > 0.0 else math.nan
    out[5], out[6], out[7] = math.sqrt(rss / m), m, fv_mean
    out[8], out[9], out[10] = hr, hi, it
    return OK, out


@njit(cache=True, error_model="numpy")
def _tidal_covariance(blas, c0, c1, col0, col1, zr, zi, dur, s00, s01, s11, det, hr, hi, ostwald,
                      omega, frac, vstar):
    """Diagonal of the unit covariance of :func:`~istlung.analysis.tidal.tidal_fit`:
    Gauss-Newton with ``dF_v̄/dQ_P`` through ``H`` (``h != 0``), else that of the
    design. ``ok`` False where the Python code raises."""
    if hr == 0.0 and hi == 0.0:
        return True, s11 / det, s00 / det
    qp = 60.0 * c1
    if not (math.isfinite(qp) and qp > 0.0):
        return False, 0.0, 0.0
    sr, si = transfer_slope(omega, qp, frac, vstar)
    hpr, hpi = _cprod(60.0, 0.0, sr, si)     # 60.0 * complex, as Python multiplies
    f = c1 * ostwald
    jac1 = np.empty(col0.size)
    for k in range(col0.size):
        jac1[k] = col1[k] + f * dur[k] * _cmul(hpr, hpi, zr[k], zi[k])[0]
    s0j = _dot(blas, col0, jac1)
    return _inverse_diagonal_2x2(s00, s0j, s0j, _dot(blas, jac1, jac1))


# --------------------------------------------------------------------------- sinusoid fit


@njit(cache=True, error_model="numpy", inline="always")
def _rhs(p, vt, shift_r, shift_i, back_r, back_i):
    """``rhs_of`` of :func:`~istlung.analysis.sinusoid._per_breath_fit` for
    ``p = (aE, bE, aI, bI, vd)``, in Python's complex arithmetic."""
    qr, qi = _cquot(p[3], -p[2], p[1], -p[0])
    zr, zi = _cprod(qr, qi, shift_r, shift_i)
    x = vt - p[4]
    ar, ai = _cprod(x, 0.0, zr, zi)
    dr, di = _cprod(p[4], 0.0, back_r, back_i)
    return (ar - vt) + dr, (ai - 0.0) + di


@njit(cache=True, error_model="numpy", inline="always")
def _solution(rr, ri, hr, hi, k, half_r, half_i, c0r, c0i):
    """``solution(rhs, h)`` of :func:`~istlung.analysis.sinusoid._per_breath_fit`:
    ``(ok, V_A [L], Q_P [L/s])``; ``k = λ T``."""
    pr, pi = _cprod(hr, hi, half_r, half_i)
    c1r, c1i = _cprod(k, 0.0, 1.0 - pr, 0.0 - pi)
    return _solve_2x2(c0r, c1r, c0i, c1i, rr, ri)


@njit(cache=True, error_model="numpy")
def _se(blas, g, cov_e, cov_f, var_vd):
    """``sqrt(g @ cov @ g)`` of the block covariance of (aE, bE, aI, bI, vd), the
    products as NumPy's ``@`` computes them (``g @ cov`` a row-major ``dgemv``)."""
    cov = np.zeros((5, 5))
    cov[0:2, 0:2] = cov_e
    cov[2:4, 2:4] = cov_f
    cov[4, 4] = var_vd
    gc = np.zeros(5)
    _dgemv(blas[1], ROW_MAJOR, TRANS, 5, 5, cov, 5, g, gc)
    return math.sqrt(_dot(blas, gc, g))


@njit(cache=True, error_model="numpy")
def _per_breath_series(blas, valid, t_start, t_exp, t_end, fet, vi, dur, fresh, vd, omega, drift):
    """The two sine fits of the per-breath sinusoid method and the breath means:
    ``(status, fe, ff, stats)``, ``fe`` and ``ff`` = ``(coef, s² unit[1:3, 1:3])``
    and ``stats`` = ``tb, vt, δ, rss_e, sst_e, n_e, rss_f, sst_f, n_f``."""
    rows, t_fresh, f_fresh = per_breath_rows(valid, t_start, t_exp, t_end, fet, vi, dur,
                                             fresh, vd)
    te = t_end[rows]
    st_e, ce, ue, rss_e, sst_e = sine_fit(blas, te, fet[rows], omega, drift, _NO_OTHERS)
    st_f, cf, uf, rss_f, sst_f = sine_fit(blas, t_fresh, f_fresh, omega, drift, _NO_OTHERS)
    p = ce.size
    stats = np.full(9, math.nan)
    st = st_e if st_e != OK else st_f
    if st != OK:
        return st, (ce, np.zeros((2, 2))), (cf, np.zeros((2, 2))), stats
    stats[0] = pairwise_sum(dur[rows]) / rows.size
    stats[1] = pairwise_sum(vi[rows]) / rows.size
    stats[2] = pairwise_sum(te - t_fresh) / rows.size
    stats[3], stats[4], stats[5] = rss_e, sst_e, te.size
    stats[6], stats[7], stats[8] = rss_f, sst_f, t_fresh.size
    cov_e = rss_e / (te.size - p) * ue[1:3, 1:3]
    cov_f = rss_f / (t_fresh.size - p) * uf[1:3, 1:3]
    return OK, (ce, cov_e), (cf, cov_f), stats


@njit(cache=True, error_model="numpy")
def per_breath_kernel(blas, valid, t_start, t_exp, t_end, fet, vi, dur, fresh, vd, omega, ostwald,
                      drift, var_vd, standard, frac, vstar):
    """:func:`~istlung.analysis.sinusoid.sinusoid_fit` with ``lung_model="per_breath"``
    and one forcing period.

    Returns ``(status, out)`` with ``out`` = ``elv`` [L], ``qp`` [L/s],
    ``elv_se`` [L], ``qp_se`` [L/min], ``Re H``, ``Im H``, iterations, then
    ``aE, bE, aI, bI`` and the ``stats`` of :func:`_per_breath_series`.
    """
    out = np.full(20, math.nan)
    st, fe, ff, stats = _per_breath_series(blas, valid, t_start, t_exp, t_end, fet, vi, dur, fresh,
                                           vd, omega, drift)
    if st != OK:
        return st, out
    ce, cf = fe[0], ff[0]
    if math.hypot(ce[1], ce[2]) <= 0.0 or math.hypot(cf[1], cf[2]) <= 0.0:
        return NO_OSCILLATION, out
    tb, vt, delta = stats[0], stats[1], stats[2]
    theta = omega * tb
    back_r, back_i = math.cos(theta), -math.sin(theta)
    half_r, half_i = math.cos(theta / 2), -math.sin(theta / 2)
    c0r, c0i = 1.0 - back_r, 0.0 - back_i
    shift_r, shift_i = math.cos(omega * delta), -math.sin(omega * delta)
    k = ostwald * tb
    p0 = np.array([ce[1], ce[2], cf[1], cf[2], vd])
    rr, ri = _rhs(p0, vt, shift_r, shift_i, back_r, back_i)
    ok, hr, hi, it = _fixed_point_per_breath(rr, ri, k, half_r, half_i, c0r, c0i, omega,
                                             standard, frac, vstar)
    if not ok:
        return FIXED_POINT, out
    ok, elv, qp = _solution(rr, ri, hr, hi, k, half_r, half_i, c0r, c0i)
    grads = np.zeros((2, 5))
    for j in range(5):
        step = 1e-6 * max(abs(p0[j]), 1e-6)
        up, dn = p0.copy(), p0.copy()
        up[j] += step
        dn[j] -= step
        ur, ui = _rhs(up, vt, shift_r, shift_i, back_r, back_i)
        dr, di = _rhs(dn, vt, shift_r, shift_i, back_r, back_i)
        ok_u, ua, ub = _solution(ur, ui, hr, hi, k, half_r, half_i, c0r, c0i)
        ok_d, da, db = _solution(dr, di, hr, hi, k, half_r, half_i, c0r, c0i)
        if not (ok_u and ok_d):
            return SINGULAR, out
        grads[0, j] = (ua - da) / (2 * step)
        grads[1, j] = (ub - db) / (2 * step)
    out[0], out[1] = elv, qp
    out[2] = _se(blas, grads[0].copy(), fe[1], ff[1], var_vd)
    out[3] = _se(blas, grads[1].copy(), fe[1], ff[1], var_vd) * 60.0
    out[4], out[5], out[6] = hr, hi, it
    out[7], out[8], out[9], out[10] = ce[1], ce[2], cf[1], cf[2]
    out[11:] = stats
    return OK, out


@njit(cache=True, error_model="numpy")
def _fixed_point_per_breath(rr, ri, k, half_r, half_i, c0r, c0i, omega, standard, frac,
                            vstar):
    """The iteration of :func:`~istlung.analysis.recirculation.solve_with_recirculation`
    on the per-breath solution: ``(ok, Re H, Im H, iterations)``; ``ok`` False where
    the Python code decides (a zero pivot, ``Q_P <= 0``, no convergence)."""
    hr, hi = 0.0, 0.0
    ok, _, x = _solution(rr, ri, hr, hi, k, half_r, half_i, c0r, c0i)
    qp = 60.0 * x
    if not ok:
        return False, hr, hi, 1
    if not standard:
        return True, hr, hi, 1
    for it in range(2, MAX_ITERATIONS + 1):
        if not (math.isfinite(qp) and qp > 0.0):
            return False, hr, hi, it
        hr, hi = transfer(omega, qp, frac, vstar)
        ok, _, x = _solution(rr, ri, hr, hi, k, half_r, half_i, c0r, c0i)
        new = 60.0 * x
        if not ok:
            return False, hr, hi, it
        if abs(new - qp) < QP_TOL:
            return True, hr, hi, it
        qp = new
    return False, hr, hi, MAX_ITERATIONS
