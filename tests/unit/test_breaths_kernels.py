"""The compiled breath pass against the plain NumPy formulation (tests/reference_breaths.py).

The kernels (istlung.analysis._kernels) carry out the same floating point
operations in the same order as the NumPy formulation: sequential cumulative
sums, the same products and quotients, no fused multiply-add. Breath indices
and validity must therefore be equal, and the breath table's floats equal to
round-off (rtol 1e-13 leaves room for nothing but the last bits). The one
place where they differ by construction is the fresh-gas integral: the NumPy
version interpolates every breath on one long axis, breath ``n`` shifted by
``n`` times twice the largest volume, whose rounding (about 1e-16 of the
shift) moves the interpolation weights; the kernel interpolates each breath
on its own axis. That gives relative differences up to a few 1e-13 on these
recordings, hence rtol 1e-11 there.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import istlung
import reference_breaths as ref
from istlung.analysis import _kernels, breaths
from istlung.analysis.api import analyse

FLOAT_COLUMNS = ("t_start", "t_exp", "t_end", "duration_s", "vi_l", "ve_l", "fet", "fe_mixed",
                 "fi_int_l", "fi_end", "fi_mean")


def _recordings():
    base = istlung.Protocol(period=180.0)
    yield "normal 100 Hz", istlung.simulate("normal", base)
    yield "normal 10 Hz", istlung.simulate("normal", base.replace(fs=10.0))
    yield "normal 25 Hz", istlung.simulate("normal", base.replace(fs=25.0, period=60.0,
                                                                  duration=300.0))
    yield "emphysema", istlung.simulate("emphysema", base.replace(duration=360.0))
    irregular = base.replace(vt_cv=0.15, noise_flow=0.02, noise_f=0.001, duration=360.0)
    yield "irregular, noisy", istlung.simulate("normal", irregular, seed=4)
    rec = istlung.simulate("normal", base.replace(duration=360.0), seed=1)
    t = rec.time_s
    q = rec.flow_l_s.copy()
    q[(t % 40.0 > 4.3) & (t % 40.0 < 5.0)] = 0.0   # end-expiratory pauses
    q[(t > 100.0) & (t < 100.4)] = np.nan          # a gap in the flow
    f = rec.fn2o.copy()
    f[(t > 200.0) & (t < 200.05)] = np.nan          # and one in the concentration
    v = rec.volume_l.copy()
    v[(t > 250.0) & (t < 250.3)] = np.nan           # and one in the volume
    yield "pauses and gaps", dataclasses.replace(rec, flow_l_s=q, fn2o=f, volume_l=v)


RECORDINGS = dict(_recordings())


@pytest.fixture(params=list(RECORDINGS), scope="module")
def rec(request):
    return RECORDINGS[request.param]


@pytest.mark.parametrize("options", [{}, dict(hysteresis=0.0, min_phase_s=0.0),
                                     dict(hysteresis=0.05, min_phase_s=0.5)])
def test_detection_equals_numpy(rec, options):
    new = breaths.detect_breaths(rec.time_s, rec.flow_l_s, **options)
    old = ref.detect_breaths(rec.time_s, rec.flow_l_s, **options)
    assert len(new) > 20
    assert new.equals(old)
    assert new.attrs == old.attrs


def test_detection_of_random_flows_equals_numpy():
    # noise, ties at zero, gaps and coarse rounding: every branch of the trigger
    rng = np.random.default_rng(5)
    for k in range(150):
        t, q = ref.awkward_flow(rng, k, nan_every=4)
        for options in ({}, dict(hysteresis=0.0, min_phase_s=0.0),
                        dict(hysteresis=0.05, min_phase_s=0.5)):
            new = breaths.detect_breaths(t, q, **options)
            old = ref.detect_breaths(t, q, **options)
            assert new.equals(old) and new.attrs == old.attrs, (k, options)


@pytest.mark.parametrize("volume", [False, True])
@pytest.mark.parametrize("guard", [0, 1])
def test_breath_table_equals_numpy(rec, volume, guard):
    b = ref.detect_breaths(rec.time_s, rec.flow_l_s)
    v = rec.volume_l if volume else None
    kw = dict(volume_l=v, end_tidal_guard=guard, end_tidal_fraction=0.1,
              end_inspired_fraction=0.05)
    new = breaths.breath_table(rec.time_s, rec.flow_l_s, rec.fn2o, b, **kw)
    old = ref.breath_table(rec.time_s, rec.flow_l_s, rec.fn2o, b, **kw)
    assert list(new.columns) == list(old.columns)
    assert new.attrs == old.attrs
    for c in ("i_insp", "i_exp", "i_end", "valid"):
        np.testing.assert_array_equal(new[c], old[c], err_msg=c)
        assert new[c].dtype == old[c].dtype
    for c in FLOAT_COLUMNS:
        np.testing.assert_allclose(new[c], old[c], rtol=1e-13, atol=0.0, err_msg=c)


@pytest.mark.parametrize("volume", [False, True])
@pytest.mark.parametrize("vd", [0.15, 0.0, -0.05, 0.3, 2.0])
def test_fresh_integral_equals_numpy(rec, volume, vd):
    b = ref.detect_breaths(rec.time_s, rec.flow_l_s)
    v = rec.volume_l if volume else None
    new = breaths.fresh_inspired_integral(rec.time_s, rec.flow_l_s, rec.fn2o, b, vd,
                                          volume_l=v)
    old = ref.fresh_inspired_integral(rec.time_s, rec.flow_l_s, rec.fn2o, b, vd,
                                      volume_l=v)
    np.testing.assert_array_equal(np.isnan(new), np.isnan(old))
    # see the module notes for the 1e-11
    np.testing.assert_allclose(new, old, rtol=1e-11, atol=0.0)


def test_window_pass_equals_the_steps(rec):
    """analyse's one pass gives the table of the public steps, breath for breath."""
    t, q, f, v = rec.time_s, rec.flow_l_s, rec.fn2o, rec.volume_l
    from istlung.analysis.api import window_breaths

    wb = window_breaths(t, q, f, v, {}, 100.0, 300.0)
    b = breaths.detect_breaths(t, q)
    inside = (t[b["i_insp"]] >= 100.0) & (t[b["i_end"]] <= 300.0)
    tab = breaths.breath_table(t, q, f, b[inside], volume_l=v)
    assert wb.n_recording == len(b) and wb.hysteresis == b.attrs["hysteresis"]
    frame = wb.table.to_frame()
    assert list(frame.columns) == list(tab.columns)
    for c in frame.columns:
        np.testing.assert_array_equal(frame[c].to_numpy(), tab[c].to_numpy(), err_msg=c)
    fresh = wb.integrals.fresh(wb.table["i_insp"], wb.table["i_exp"], wb.table["i_end"], 0.15)
    np.testing.assert_array_equal(fresh, breaths.fresh_inspired_integral(t, q, f, tab, 0.15,
                                                                         volume_l=v))


@pytest.mark.parametrize("method", ["tidal", "sinusoid"])
def test_analysis_equals_the_numpy_pipeline(method):
    """VD, ELV and Qp of analyse equal those of the NumPy steps and the fits."""
    from istlung.analysis.deadspace import bohr_deadspace
    from istlung.analysis.sinusoid import sinusoid_fit
    from istlung.analysis.tidal import tidal_fit

    rec = RECORDINGS["irregular, noisy"]
    res = analyse(rec, method=method, delay=0, response_time=0, flow_correction="none")
    t, q, f, v = rec.time_s, rec.flow_l_s, rec.fn2o, rec.volume_l
    b = ref.detect_breaths(t, q)
    w0, w1 = res.window
    inside = (t[b["i_insp"]] >= w0 - 1e-6) & (t[b["i_end"]] <= w1 + 1e-6)
    tab = ref.breath_table(t, q, f, b[inside].reset_index(drop=True), volume_l=v)
    vd, vd_se = bohr_deadspace(tab)
    fresh = ref.fresh_inspired_integral(t, q, f, tab, vd, volume_l=v)
    if method == "tidal":
        fit = tidal_fit(tab, fresh, vd, period=180.0)
    else:   # the default lung model of the sinusoid method
        fit = sinusoid_fit(tab, 180.0, vd, vd_se=vd_se, lung_model="per_breath", fresh=fresh)
    assert res.vd == pytest.approx(vd, rel=1e-13)
    # the fresh-gas integrals differ by up to ~1e-13 (module notes); the fit carries it
    assert res.elv == pytest.approx(fit["elv"], rel=1e-11)
    assert res.qp == pytest.approx(fit["qp"], rel=1e-11)
    assert res.elv_se == pytest.approx(fit["elv_se"], rel=1e-9)


def test_percentiles_equal_numpy():
    rng = np.random.default_rng(7)
    for trial in range(400):
        n = int(rng.integers(1, 6000))
        x = rng.standard_normal(n)
        kind = trial % 6
        if kind == 1:
            x = np.round(x, 1)                       # many ties
        elif kind == 2:
            x[rng.random(n) < 0.3] = np.nan          # missing samples
        elif kind == 3:
            x = np.where(rng.random(n) < 0.5, 0.35, x)  # a plateau (square flow)
        elif kind == 4:
            x = np.sort(x)
        elif kind == 5:
            x[rng.random(n) < 0.02] = 50.0           # spikes
        fin = x[np.isfinite(x)]
        got = _kernels.finite_percentiles(x, 1.0, 99.0)
        assert got[0] == fin.size
        if fin.size:
            lo, hi = np.percentile(fin, [1.0, 99.0])
            assert (got[1], got[2]) == (lo, hi), (trial, n, kind)


def test_breath_arrays_reads_like_the_table():
    rec = RECORDINGS["normal 10 Hz"]
    b = breaths.detect_breaths(rec.time_s, rec.flow_l_s)
    arr = breaths.breath_arrays(rec.time_s, rec.flow_l_s, rec.fn2o, b, volume_l=rec.volume_l)
    tab = breaths.breath_table(rec.time_s, rec.flow_l_s, rec.fn2o, b, volume_l=rec.volume_l)
    assert len(arr) == len(tab) and arr.columns == list(tab.columns)
    assert arr.to_frame().equals(tab) and arr.attrs == tab.attrs
    arr["fresh_l"] = np.zeros(len(arr))
    assert "fresh_l" in arr
    with pytest.raises(istlung.IstlungError, match="rows"):
        arr["x"] = np.zeros(len(arr) + 1)


def test_result_builds_its_table_on_first_access():
    rec = RECORDINGS["normal 100 Hz"]
    res = analyse(rec, method="tidal", delay=0, response_time=0, flow_correction="none")
    assert isinstance(res.__dict__["_breaths"], breaths.BreathArrays)
    tab = res.breaths
    assert tab is res.breaths and "fresh_l" in tab.columns
    assert len(tab) == res.n_breaths == int(tab["valid"].sum())


# ---------------------------------------------------------------- the shortcuts of the kernels


def _random_signals(rng, k):
    """Random flow, F and volume for trial ``k``: every fourth with NaN or
    infinite samples in one of them."""
    t, q = ref.awkward_flow(rng, k)
    q = np.nan_to_num(q)
    n = t.size
    f = 0.06 + 0.03 * np.sin(t / 7.0) + rng.normal(0.0, 0.001, n)
    v = np.cumsum(q) * 0.01 + rng.normal(0.0, 1e-4, n)
    if k % 4 == 1:
        x = (q, f, v)[k % 3]
        x[rng.integers(0, n, 1 + k % 3)] = (np.nan, np.inf, -np.inf)[k % 3]
    return t, q, f, v


def test_cumulative_equals_the_checked_loop():
    """The untested loop gives the checked loop's integrals, and leaves any gap to it."""
    rng = np.random.default_rng(11)
    for k in range(120):
        t, q, f, v = _random_signals(rng, k)
        for use_v in (False, True):
            stop = int(rng.integers(1, t.size + 1))
            cq, cqf, bad = _kernels.cumulative(t, q, f, v, use_v, stop)
            cq0, cqf0 = np.empty(stop), np.empty(stop)
            bad0 = np.empty(t.size, dtype=np.int64)
            nbad = _kernels._cumulative_loop(t, q, f, v, use_v, cq0, cqf0, bad0)
            np.testing.assert_array_equal(cq, cq0, err_msg=str((k, use_v)))
            np.testing.assert_array_equal(cqf, cqf0, err_msg=str((k, use_v)))
            np.testing.assert_array_equal(bad, bad0[:nbad])


def _tail_mean_scan(f, cq, a, b, base, volume, fraction, sign, guard):
    """The end-tidal mean sample by sample (the kernel before its counts)."""
    last = max(b - 1 - guard, a)
    tot, cnt = 0.0, 0
    lim = (1.0 - fraction) * volume
    for k in range(a, last):
        if sign * (cq[k] - base) >= lim:
            tot += f[k] if np.isfinite(f[k]) else 0.0
            cnt += 1
    tot += f[last] if np.isfinite(f[last]) else 0.0
    return tot / (cnt + 1)


def test_tail_mean_equals_the_scan():
    """Counted tails (monotone or not, with NaN volumes) average what the scan does."""
    rng = np.random.default_rng(12)
    for k in range(300):
        n = int(rng.integers(1, 60))
        cq = np.cumsum(rng.uniform(0.0, 1.0, n) - (0.3 if k % 3 == 0 else 0.0))
        f = rng.normal(0.05, 0.01, n)
        if k % 5 == 0:
            cq[rng.integers(0, n)] = np.nan
            f[rng.integers(0, n)] = np.nan
        a = int(rng.integers(0, n))
        b = int(rng.integers(a + 1, n + 1))
        sign = 1.0 if k % 2 else -1.0
        args = (f, cq, a, b, float(cq[a]), float(rng.uniform(0.1, 5.0)),
                float(rng.uniform(0.01, 1.0)), sign, int(k % 3 == 0))
        assert _kernels._tail_mean(*args) == _tail_mean_scan(*args), k


def test_fresh_equals_the_node_by_node_scan():
    """The counted fresh-gas node equals the scan's, breath by breath, on flows with
    inspirations whose volume falls back (noise), gaps and both volume sources."""
    rng = np.random.default_rng(13)
    fast = slow = 0
    for k in range(60):
        t, q, f, v = _random_signals(rng, k)
        i0, i1, i2, _ = breaths.detect_breath_arrays(t, q, hysteresis=0.05)
        if i0.size == 0:
            continue
        for use_v in (False, True):
            cq, cqf, bad = _kernels.cumulative(t, q, f, v, use_v, t.size)
            for vd in (0.0, 0.05, -0.01, 10.0):
                got = _kernels.fresh(t, q, f, v, use_v, cq, cqf, bad, i0, i1, i2, vd)
                for b in range(i0.size):
                    a, e = i0[b], i1[b]
                    if _kernels._n_bad(bad, a - 1, i2[b]):
                        assert np.isnan(got[b])
                        continue
                    c0 = _kernels._crossing(t, q, f, a)
                    c1 = _kernels._crossing(t, q, f, e)
                    vi, fi = _kernels._between(t, q, f, v, use_v, cq, cqf, a, c0, e, c1)
                    if vi <= vd:
                        assert got[b] == 0.0
                        continue
                    bq, bf = _kernels._at_crossing(t, q, f, v, use_v, cq, cqf, a, c0)
                    x = max(vi - max(vd, 0.0), 0.0)
                    want = _kernels._fresh_scan(cq, cqf, a, e, bq, bf, vi, fi, x)
                    assert got[b] == want or (np.isnan(got[b]) and np.isnan(want)), (k, b)
                    counted = _kernels._first_above(cq, a, e, bq, x) >= 0
                    fast += counted
                    slow += not counted
    assert fast > 100 and slow > 10   # both ways were taken


def test_finite_range_equals_the_loop():
    """The order-key extremes equal the value by value loop's, with NaNs, infinities,
    signed zeros and empty or clipped ranges."""
    rng = np.random.default_rng(14)
    for k in range(400):
        n = int(rng.integers(0, 300))
        x = rng.normal(0.0, 1.0, n) * 10.0 ** rng.integers(-300, 300)
        if k % 3 == 0:
            x = np.abs(x)
        if k % 4 == 1 and n:
            x[rng.integers(0, n, 3)] = rng.choice([np.nan, np.inf, -np.inf, -np.nan])
        if k % 5 == 2 and n:
            x[rng.integers(0, n, 2)] = rng.choice([0.0, -0.0])
        if k % 7 == 3:
            x[:] = rng.choice([0.0, -0.0, np.nan, 0.5])
        a, b = (int(i) for i in rng.integers(-5, n + 6, 2))
        got = _kernels.finite_range(x, a, b)
        want = _kernels._finite_range_scan(x, max(a, 0), min(b, n))
        assert got[0] == want[0] and np.array_equal(got[1:], want[1:]), k
        assert np.signbit(got[1:]).tolist() == np.signbit(want[1:]).tolist(), k


def _bohr_numpy(table):
    """The Bohr regression in NumPy (the formulation before its compiled terms)."""
    ve, fet, fem, fie = (np.asarray(table[c], dtype=float)
                         for c in ("ve_l", "fet", "fe_mixed", "fi_end"))
    y = ve * (fet - fem)
    x = fet - fie
    ok = np.asarray(table["valid"], dtype=bool) & np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    sxx = float(x @ x)
    vd = float(x @ y) / sxx
    resid = y - vd * x
    return vd, float(np.sqrt(float(resid @ resid) / (x.size - 1) / sxx))


def test_bohr_deadspace_equals_numpy():
    from istlung.analysis.deadspace import bohr_deadspace

    rng = np.random.default_rng(15)
    for k in range(200):
        n = int(rng.integers(3, 300))
        tab = {"ve_l": rng.uniform(0.3, 1.0, n), "fet": rng.uniform(0.02, 0.1, n),
               "fe_mixed": rng.uniform(0.02, 0.1, n), "fi_end": rng.uniform(0.02, 0.1, n),
               "valid": rng.random(n) < 0.9}
        tab["valid"][:2] = True
        if k % 3 == 0:
            tab[("fet", "fe_mixed", "fi_end", "ve_l")[k % 4]][rng.integers(2, n)] = (
                np.nan if k % 2 else np.inf)
        assert bohr_deadspace(tab) == _bohr_numpy(tab), k


def test_window_stats_equal_numpy():
    """The window's means are NumPy's (the pairwise sums), for every size of window."""
    rng = np.random.default_rng(16)
    for n in list(range(0, 300)) + [1000, 1024, 4097, 20000]:
        dur = rng.uniform(2.0, 6.0, n)
        vi = rng.uniform(0.2, 1.0, n) * 10.0 ** rng.integers(-3, 4)
        valid = rng.random(n) < 0.9
        got = _kernels.window_stats(valid, dur, vi)
        x = vi[valid]
        assert got[0] == x.size
        if x.size == 0:
            assert np.isnan(got[1]) and np.isnan(got[2])
            continue
        assert got[1] == float(np.mean(dur[valid])) and got[2] == float(x.mean()), n
        assert got[3] == (float(x.std(ddof=1) / x.mean()) if x.size > 1 else 0.0), n
    zero = np.array([-0.0])
    assert _kernels._np_sum(zero) == np.add.reduce(zero)
    assert np.signbit(_kernels._np_sum(zero)) == np.signbit(np.add.reduce(zero))


def test_window_range_equals_searchsorted():
    """The window's bisection is NumPy's, on sorted times, ties, NaNs and unsorted ones."""
    rng = np.random.default_rng(17)
    for k in range(400):
        n = int(rng.integers(0, 60))
        t = np.sort(np.round(rng.uniform(0.0, 10.0, n), 0 if k % 3 == 0 else 6))
        if k % 4 == 1 and n:
            t[rng.integers(0, n, 2)] = np.nan
        if k % 5 == 2:
            rng.shuffle(t)
        f = rng.normal(0.05, 0.01, n)
        lo, hi = np.sort(rng.uniform(-1.0, 11.0, 2))
        if k % 7 == 3:
            lo = hi = float(t[0]) if n and np.isfinite(t[0]) else lo
        if k % 11 == 5:
            hi = np.nan
        a = int(np.searchsorted(t, lo, side="left"))
        b = int(np.searchsorted(t, hi, side="right"))
        got = _kernels.window_range(t, f, lo, hi)
        assert got[:2] == (a, b), k
        assert got[2:] == _kernels.finite_range(f, a, b), k
