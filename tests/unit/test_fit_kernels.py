"""The compiled classic fits (istlung.analysis._fit_kernels) against NumPy and Python.

The kernels compute the default tidal and per-breath sinusoid fits in one call
each. Their elementwise arithmetic follows the NumPy expressions operation for
operation, their sums NumPy's pairwise summation, and their products and
inverses call the BLAS and LAPACK routines NumPy itself calls, so every
result must have the same bits as the NumPy code, which still runs where the
kernels are not available (``_fit_kernels.AVAILABLE`` False) and wherever
they hand a case back (too few breaths, a singular design, no convergence).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import istlung
from istlung.analysis import _fit_kernels as fk
from istlung.analysis import api
from istlung.analysis import recirculation as rc
from istlung.analysis.sinusoid import fit_sine, sinusoid_fit
from istlung.analysis.tidal import tidal_fit, tidal_pairs
from istlung.errors import IstlungError
from istlung.parameters import standard_body

needs_blas = pytest.mark.skipif(not fk.AVAILABLE, reason="NumPy's BLAS is not bound")


def _same(a, b) -> bool:
    """Equal values and types, NaN and signed zeros included (repr of the items)."""
    return repr(a) == repr(b)


@pytest.fixture
def numpy_only(monkeypatch):
    """Run the fits in their NumPy code (as before the kernels)."""
    def run(fn, *args, **kwargs):
        with monkeypatch.context() as m:
            m.setattr(fk, "AVAILABLE", False)
            return fn(*args, **kwargs)
    return run


def test_pairwise_sum_has_the_bits_of_numpy_sum():
    rng = np.random.default_rng(1)
    for n in list(range(0, 300)) + [511, 1024, 1031, 4099, 54001]:
        y = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 8, n)
        assert _same(float(np.sum(y)), fk.pairwise_sum(y))
        if n:
            assert _same(float(np.sum((y - y.mean()) ** 2)), fk.centred_squares(y))
    for y in (np.array([-0.0]), np.array([-0.0] * 9), np.array([1.0, np.nan, 2.0]),
              np.array([np.inf, -np.inf])):
        with np.errstate(invalid="ignore"):
            assert _same(float(np.sum(y)), fk.pairwise_sum(y))


@needs_blas
def test_products_and_inverse_have_the_bits_of_numpy():
    rng = np.random.default_rng(2)
    for _ in range(200):
        n, p = int(rng.integers(5, 300)), int(rng.integers(3, 9))
        x = rng.standard_normal((n, p)) * 10.0 ** rng.uniform(-3, 3, p)
        y = rng.standard_normal(n)
        g = x.T @ x
        np.testing.assert_array_equal(fk._gram(fk.BLAS, x), g)
        ok, inv = fk._inv(fk.BLAS, g)
        assert ok
        np.testing.assert_array_equal(inv, np.linalg.inv(g))
        v = x.T @ y
        np.testing.assert_array_equal(fk._tmatvec(fk.BLAS, x, y), v)
        np.testing.assert_array_equal(fk._matvec(fk.BLAS, inv, v), inv @ v)
        np.testing.assert_array_equal(fk._matvec(fk.BLAS, x, inv @ v), x @ (inv @ v))
        c = x[:, 0].copy()
        assert _same(fk._dot(fk.BLAS, y, c), float(y @ c))
    ok, _ = fk._inv(fk.BLAS, np.zeros((4, 4)))
    assert not ok    # np.linalg.inv raises


def test_complex_arithmetic_has_the_bits_of_numpy_and_python():
    rng = np.random.default_rng(3)
    a = complex(*rng.standard_normal(2))
    z = rng.standard_normal(500) + 1j * rng.standard_normal(500)
    want = a * z                       # NumPy: one fused multiply-add per part
    for k in range(z.size):
        assert fk._cmul(a.real, a.imag, z[k].real, z[k].imag) == (want[k].real,
                                                                   want[k].imag)
        b, c = complex(z[k]), complex(*rng.standard_normal(2)) * 10.0 ** rng.integers(-5, 5)
        assert fk._cprod(b.real, b.imag, c.real, c.imag) == ((b * c).real, (b * c).imag)
        assert fk._cquot(b.real, b.imag, c.real, c.imag) == ((b / c).real, (b / c).imag)


@pytest.mark.parametrize("m", [1, 3, 4, 5, 8, 9, 13, 64])
def test_transfer_and_slope_have_the_bits_of_recirculation(m):
    rng = np.random.default_rng(m)
    for _ in range(200):
        frac = rng.dirichlet(np.ones(m))
        vstar = rng.uniform(0.05, 60.0, m) * rng.choice([1e-3, 1.0, 10.0], m)
        w = 2 * math.pi / rng.uniform(5.0, 2000.0) * rng.choice([0.0, 1.0, 1e3])
        qp = rng.uniform(0.05, 40.0)
        want = rc._transfer(w, qp, tuple(frac.tolist()), tuple(vstar.tolist()))
        assert _same(complex(*fk.transfer(w, qp, frac, vstar)), want)
    b = standard_body()
    frac, vstar = rc._flowing(b)
    for qp in (0.3, 2.0, 5.0, 11.0):
        for w in (0.0, 2 * math.pi / 60.0, 2 * math.pi / 180.0):
            assert _same(complex(*fk.transfer_slope(w, qp, frac, vstar)),
                         rc.body_transfer_slope(w, qp, b))


def test_contiguous_pairs_equal_the_numpy_rule():
    rng = np.random.default_rng(4)
    for n in range(0, 40):
        valid = rng.random(n) < 0.8
        i_insp = np.cumsum(rng.integers(100, 300, n))
        i_end = np.r_[i_insp[1:], i_insp[-1] + 200 if n else 0][:n]
        i_end[rng.random(n) < 0.1] += 7                # a breath lost after these
        ok = valid[1:] & valid[:-1] & (i_end[:-1] == i_insp[1:])
        want = np.flatnonzero(ok) + 1 if n >= 2 else np.zeros(0, dtype=np.int64)
        for ends in (i_end, i_end.astype(float), i_end.astype(object)):  # compiled or not
            got = tidal_pairs({"valid": valid, "i_end": ends, "i_insp": i_insp})
            np.testing.assert_array_equal(got, want)
            assert got.dtype == np.int64


@needs_blas
@pytest.mark.parametrize("drift", [True, False])
@pytest.mark.parametrize("others", [(), (2 * math.pi / 60.0,)])
def test_fit_sine_has_the_bits_of_the_numpy_fit(numpy_only, drift, others):
    rng = np.random.default_rng(5)
    for trial in range(60):
        n = int(rng.integers(8, 250))
        t = np.sort(rng.uniform(0.0, 600.0, n))
        y = 0.03 + 0.01 * np.sin(2 * math.pi / 180 * t + 1.0) + 1e-4 * rng.standard_normal(n)
        if trial % 7 == 3:
            y[rng.integers(n)] = np.nan
        want = numpy_only(fit_sine, t, y, 2 * math.pi / 180.0, drift=drift, others=others)
        got = fit_sine(t, y, 2 * math.pi / 180.0, drift=drift, others=others)
        assert got.keys() == want.keys()
        for k in want:
            assert _same(got[k], want[k]), k
    # too few values, or all at one time: the NumPy code raises as it always did
    for t in (np.arange(4.0), np.full(20, 3.0)):
        with pytest.raises(IstlungError, match="needs more than"):
            fit_sine(t, np.sin(t), 2 * math.pi / 180.0)


def _tables():
    """Breath tables, fresh-gas integrals, deadspace and period of a few analyses."""
    cases = []
    seen = {}

    def grab(meth, table, wb, vd, vd_se, period, lam, options, warns, others=()):
        out = real(meth, table, wb, vd, vd_se, period, lam, options, warns, others)
        fresh = table["fresh_l"] if "fresh_l" in table else wb.integrals.fresh(
            table["i_insp"], table["i_exp"], table["i_end"], vd)
        seen["case"] = (table, np.asarray(fresh, dtype=float), vd, vd_se, period, lam)
        return out

    real = api._fit
    api._fit = grab
    try:
        for subject, period, seed in (("normal", 180.0, None), ("emphysema", 60.0, None),
                                      ("embolism", 180.0, None), ("normal", 60.0, 3)):
            proto = istlung.Protocol(period=period, noise_f=5e-4 if seed else 0.0)
            rec = istlung.simulate(subject, proto, seed=seed or 0)
            istlung.analyse(rec, method="tidal")
            cases.append(seen.pop("case"))
    finally:
        api._fit = real
    return cases


TABLES = _tables()


@needs_blas
@pytest.mark.parametrize("case", range(len(TABLES)))
@pytest.mark.parametrize("recirculation", ["standard", "none"])
def test_tidal_fit_has_the_bits_of_the_numpy_fit(numpy_only, case, recirculation):
    table, fresh, vd, _, period, lam = TABLES[case]
    kw = dict(ostwald=lam, period=period, recirculation=recirculation)
    want = numpy_only(tidal_fit, table, fresh, vd, **kw)
    got = tidal_fit(table, fresh, vd, **kw)
    assert list(got) == list(want) and all(_same(got[k], want[k]) for k in want), (got, want)
    standard = recirculation == "standard"
    assert (got["recirculation_iterations"] >= 2) == standard
    # computed by the kernel, not handed back
    assert _tidal_kernel(table, fresh, vd, lam, period, standard)[0] == fk.OK


def _tidal_kernel(table, fresh, vd, lam, period, standard=True):
    return fk.tidal_kernel(
        fk.BLAS, np.asarray(table["valid"], dtype=bool), np.asarray(table["i_end"]),
        np.asarray(table["i_insp"]), fresh, *(np.asarray(table[c], dtype=float) for c in (
            "fet", "ve_l", "t_start", "t_end", "duration_s")), vd, lam, 2 * math.pi / period,
        *rc._flowing(standard_body()), standard)


@needs_blas
@pytest.mark.parametrize("case", range(len(TABLES)))
@pytest.mark.parametrize("recirculation", ["standard", "none"])
@pytest.mark.parametrize("drift", [True, False])
def test_per_breath_sinusoid_fit_has_the_bits_of_the_numpy_fit(numpy_only, case,
                                                               recirculation, drift):
    table, fresh, vd, vd_se, period, lam = TABLES[case]
    kw = dict(ostwald=lam, vd_se=vd_se, lung_model="per_breath", fresh=fresh,
              recirculation=recirculation, drift=drift)
    want = numpy_only(sinusoid_fit, table, period, vd, **kw)
    got = sinusoid_fit(table, period, vd, **kw)
    assert list(got) == list(want) and all(_same(got[k], want[k]) for k in want), (got, want)


@needs_blas
def test_the_kernels_hand_back_what_the_numpy_code_decides(numpy_only):
    table, fresh, vd, vd_se, period, lam = TABLES[0]
    few = table.take(0, 3)
    with pytest.raises(IstlungError, match="usable pairs"):
        tidal_fit(few, fresh[:3], vd, ostwald=lam, period=period)
    with pytest.raises(IstlungError, match="needs more than"):
        sinusoid_fit(few, period, vd, lung_model="per_breath", fresh=fresh[:3])
    assert _tidal_kernel(few, fresh[:3], vd, lam, period)[0] == fk.FEW
    # fresh gas of the wrong sign: a negative Qp, no correction, a warning, the same
    # numbers as the NumPy code
    bad = -np.asarray(fresh)
    want = numpy_only(tidal_fit, table, bad, vd, ostwald=lam, period=period)
    got = tidal_fit(table, bad, vd, ostwald=lam, period=period)
    assert "not applied" in got["warnings"][0]
    assert all(_same(got[k], want[k]) for k in want)
    kw = dict(ostwald=lam, vd_se=vd_se, lung_model="per_breath", fresh=bad)
    want = numpy_only(sinusoid_fit, table, period, vd, **kw)
    got = sinusoid_fit(table, period, vd, **kw)
    assert "not applied" in got["warnings"][0]
    assert all(_same(got[k], want[k]) for k in want)
    for body in ("standard", {"flow_fraction": "x"}):
        with pytest.raises((IstlungError, TypeError, ValueError)):
            tidal_fit(table, fresh, vd, ostwald=lam, period=period, body=body)
