"""The conditioning's signal checks on arrays: the same numbers as their NumPy definitions."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import istlung
from istlung.analysis.breaths import detect_breaths
from istlung.analysis.conditioning import (
    _consistent_volume,
    _integrate,
    _median_dt,
    _phase_arrays,
    _volumes,
    balance_flow,
)


def _intervals(rng, kind: int, n: int) -> np.ndarray:
    if kind == 0:                       # distinct values (a jittered clock)
        return rng.uniform(0.5, 1.5, n)
    if kind == 1:                       # a few values near one (a float grid), ties
        return rng.choice([0.01, 0.01 + 1e-15, 0.01 - 1e-15, 0.02], n,
                          p=rng.dirichlet(np.ones(4)))
    if kind == 2:                       # rounded: many ties among many values
        return np.round(rng.normal(1.0, 0.1, n), 2)
    return rng.choice([1.0, 2.0], n)    # two values, the median often between them


@pytest.mark.parametrize("kind", range(4))
def test_median_interval_is_numpys(kind):
    rng = np.random.default_rng(kind)
    for k in range(150):
        n = int(rng.integers(3, 30_000))
        t = np.concatenate(([0.0], np.cumsum(_intervals(rng, kind, n))))
        if k % 25 == 0:
            t[rng.integers(0, n)] = np.nan
        for first in (2_000, 100_000):
            ref = np.median(np.diff(t[:first + 1]))
            got = _median_dt(t, first)
            assert got == ref or (np.isnan(got) and np.isnan(ref)), (k, n, first)


def test_median_interval_of_a_simulated_time_axis():
    t = istlung.simulate("normal", istlung.Protocol(period=180.0), truth=False).time_s
    # the float grid k * 0.01 has 18 distinct intervals; the median is the most common
    assert _median_dt(t) == np.median(np.diff(t))
    assert _median_dt(t, 2_000) == np.median(np.diff(t[:2_001]))


@pytest.fixture(scope="module")
def gappy():
    """A recording with flow and volume gaps, its volume a little off the flow's."""
    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, duration=300.0),
                           truth=False)
    q, vol = rec.flow_l_s.copy(), rec.volume_l * 1.01
    q[[1000, 1001, 7000]] = np.nan
    vol[[15_000, 22_222]] = np.nan
    return rec.time_s, q, vol


def test_phase_arrays_are_detect_breaths_of_the_gap_free_flow(gappy):
    t, q, _ = gappy
    ph = _phase_arrays(t, q)
    ref = detect_breaths(t, np.where(np.isfinite(q), q, 0.0))
    assert not ph.finite and _phase_arrays(t, np.nan_to_num(q)).finite
    assert len(ph) == len(ref)
    for c in ("i_insp", "i_exp", "i_end"):
        np.testing.assert_array_equal(ph[c], ref[c].to_numpy())
    assert ph.hysteresis == ref.attrs["hysteresis"]
    assert ph.frame().equals(ref)


def test_volumes_without_gaps_need_no_gap_search(gappy):
    t, q, vol = gappy
    qf, vf = np.nan_to_num(q), np.nan_to_num(vol)
    ph = _phase_arrays(t, qf)
    for a, b in zip(_volumes(t, qf, vf, ph), _volumes(t, qf, vf, ph, finite=True),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    # with gaps the breaths holding them are NaN
    vi, _, _ = _volumes(t, q, vol, ph)
    assert 0 < np.count_nonzero(np.isnan(vi)) < 10


def test_one_pass_volume_sums_are_the_increment_products(gappy):
    from istlung.analysis._flow_kernels import integrate_against

    t, q, vol = gappy
    for v in (vol, np.nan_to_num(vol), np.nan_to_num(vol) / 1.01):
        cv, *sums = integrate_against(t, q, v, True)
        np.testing.assert_array_equal(cv, _integrate(t, q))
        a, b = [], []
        assert _consistent_volume(t, v, cv, a, sums) is _consistent_volume(t, v, cv, b)
        assert a == b


def test_the_one_flow_pass_is_its_separate_definitions(gappy):
    """The fused pass of the flow checks: the time axis and flow checks, the
    flow's trapezoidal integral (NaN read as 0), the volume increments' sums
    (NaN over a volume gap) and the concentration's running sums
    (``numpy.cumsum`` after a 0, NaN and inf read as 0)."""
    from istlung.analysis._flow_kernels import flow_pass

    t, q, vol = gappy
    f = np.sin(t / 7.0) * 0.01
    f[[5, 2_000, 2_001]] = np.nan
    f[300] = np.inf
    for tt, qq in ((t, q), (t, np.nan_to_num(q)), (np.where(t > 100.0, t, 0.0), q)):
        inc, fin, *_ = flow_pass(tt, qq, vol, True, f, True)
        assert inc == bool(np.all(np.diff(tt) > 0.0))
        assert fin == bool(np.isfinite(qq).all())
    _, _, cv, srr, srf, sff, cf, cn, fstats, _ = flow_pass(t, q, vol, True, f, True)
    np.testing.assert_array_equal(cv, _integrate(t, q))
    fin_f = np.isfinite(f)
    assert fstats == (fin_f.sum(), (fin_f & (f < 0.0)).sum(), f[fin_f].max())
    assert np.isnan([srr, srf]).all() and np.isfinite(sff)   # a volume gap, not a flow one
    fz = np.where(np.isfinite(f), f, 0.0)
    np.testing.assert_array_equal(cf, np.concatenate(([0.0], np.cumsum(fz))))
    np.testing.assert_array_equal(cn, np.concatenate(([0], np.cumsum(np.isfinite(f)))))  # NaN: kept
    v = np.nan_to_num(vol)
    _, _, cv, srr, srf, sff, cf, _, _, _ = flow_pass(t, q, v, True, t, False)
    np.testing.assert_array_equal(cv, _integrate(t, q))
    dv, dc = np.diff(v), np.diff(cv)
    # a running sum against numpy's pairwise dot: the same terms in another order
    np.testing.assert_allclose([srr, srf, sff], [dv @ dv, dv @ dc, dc @ dc], rtol=1e-12)
    assert cf.size == 1


def test_balance_from_arrays_is_the_balance_from_the_table(gappy):
    t, q, vol = gappy
    qf = np.nan_to_num(q) + 0.01            # an offset to remove
    vf = _integrate(t, qf)
    outs = []
    for breaths, finite in ((detect_breaths(t, qf), False), (_phase_arrays(t, qf), True)):
        notes, warns, info = [], [], {}
        qc, vc = balance_flow(t, qf, vf, notes, warns, info, breaths, finite)
        outs.append((qc, vc, notes, warns, info))
    (q1, v1, *rest1), (q2, v2, *rest2) = outs
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(v1, v2)
    assert rest1 == rest2 and rest1[2]["balance_correction"] == "offset"


def test_the_checks_breaths_are_those_of_the_conditioned_flow():
    from istlung.analysis.api import window_breaths
    from istlung.analysis.conditioning import condition

    rec = istlung.simulate("normal", istlung.Protocol(period=180.0), truth=False)
    cond = condition(rec, 180.0)
    out = cond.recording
    ref = detect_breaths(out.time_s, out.flow_l_s)
    i0, i1, i2, h = cond.breaths
    for got, c in ((i0, "i_insp"), (i1, "i_exp"), (i2, "i_end")):
        np.testing.assert_array_equal(got, ref[c].to_numpy())
    assert h == ref.attrs["hysteresis"]
    args = (out.time_s, out.flow_l_s, out.fn2o, out.volume_l)
    fresh = window_breaths(*args, {}, 180.0, 540.0)
    reused = window_breaths(*args, {}, 180.0, 540.0, detected=cond.breaths)
    # and the breath table's integrals of the checks' pass
    assert cond.cumulative is not None
    both = window_breaths(*args, {}, 180.0, 540.0, detected=cond.breaths,
                          cumulative=cond.cumulative)
    for c in fresh.table.keys():
        np.testing.assert_array_equal(reused.table[c], fresh.table[c])
        np.testing.assert_array_equal(both.table[c], fresh.table[c])
    assert (reused.n_recording, reused.hysteresis) == (fresh.n_recording, fresh.hysteresis)
    i = fresh.table["i_insp"]
    vd = 0.15
    np.testing.assert_array_equal(both.integrals.fresh(i, fresh.table["i_exp"],
                                                       fresh.table["i_end"], vd),
                                  fresh.integrals.fresh(i, fresh.table["i_exp"],
                                                        fresh.table["i_end"], vd))
    # other detection options detect again
    own = window_breaths(*args, {"min_phase_s": 0.5}, 180.0, 540.0, detected=([], [], [], 0))
    assert own.n_recording == fresh.n_recording
    # a delay shortens the flow, a corrected or unchecked flow is another: none to reuse
    late = dataclasses.replace(rec, fn2o=np.concatenate((rec.fn2o[:1].repeat(30),
                                                         rec.fn2o[:-30])))
    delayed = condition(late, 180.0)
    assert delayed.info["delay_s"] > 0.2 and delayed.breaths is None
    assert condition(rec, 180.0, flow_correction="none").breaths is None
    leak = dataclasses.replace(rec, flow_l_s=np.where(rec.flow_l_s < 0, 0.9, 1.0)
                               * rec.flow_l_s, volume_l=None)
    leaky = condition(leak, 180.0)
    assert leaky.info["balance_correction"] == "expiratory gain" and leaky.breaths is None


def test_breath_volumes_are_the_numpy_formulation(gappy):
    from istlung.analysis.breaths import volume_after_crossing, zero_crossing

    t, q, vol = gappy
    qz = np.nan_to_num(q)
    ph = _phase_arrays(t, qz)
    i0, i1, i2 = (ph[c] for c in ("i_insp", "i_exp", "i_end"))

    def at(k):
        return vol[k] - volume_after_crossing(qz[k - 1], vol[k] - vol[k - 1])

    vi, ve, dur = _volumes(t, qz, vol, ph)
    bad = np.isnan(vi)
    np.testing.assert_array_equal(vi[~bad], (at(i1) - at(i0))[~bad])
    np.testing.assert_array_equal(ve[~bad], (at(i1) - at(i2))[~bad])
    np.testing.assert_array_equal(dur, zero_crossing(t, qz, i2) - zero_crossing(t, qz, i0))


def test_concentration_counts_are_numpys():
    from istlung.analysis.conditioning import _finite_stats

    rng = np.random.default_rng(2)
    for k in range(200):
        f = rng.normal(0.05, 0.05, int(rng.integers(1, 3000)))
        if k % 2:
            f[rng.random(f.size) < 0.1] = rng.choice([np.nan, np.inf, -np.inf, -0.0])
        fin = f[np.isfinite(f)]
        want = (fin.size, fin.max() if fin.size else -np.inf, np.count_nonzero(fin < 0.0))
        assert _finite_stats(f) == want


def test_the_estimate_reads_the_breaths_view_as_the_table():
    from istlung.analysis.conditioning import _TableView, estimate_analyser

    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, delay=0.3,
                                                      response_time=0.1), truth=False)
    ph = _phase_arrays(rec.time_s, rec.flow_l_s)
    view, table = _TableView(ph), ph.frame()
    assert len(view) == len(table) and view.attrs == table.attrs
    for c in ("i_insp", "i_exp", "i_end"):
        col = view[c].to_numpy()
        assert type(col) is np.ndarray and col.flags.c_contiguous
        np.testing.assert_array_equal(col, table[c].to_numpy())
    # the rest of a DataFrame from the table itself
    assert view.columns.tolist() == table.columns.tolist() and view.shape == table.shape
    assert view[["i_insp", "i_end"]].equals(table[["i_insp", "i_end"]])
    assert (estimate_analyser(rec, breaths=view, sample_interval=0.01)
            == estimate_analyser(rec, breaths=table, sample_interval=0.01))


def _check_sign_numpy(t, f, omega, breaths, max_delay=2.0):
    """The inspiration-sign check in plain NumPy (the ratio at the deciding advance),
    over the same advances (:func:`~istlung.analysis.conditioning.sign_shifts`)."""
    from istlung.analysis.conditioning import _columns, sign_shifts

    def _sine_projector(tm, omega):
        # the least-squares map from values at tm to (mean, sin, cos, trend)
        x = np.column_stack([np.ones_like(tm), np.sin(omega * tm), np.cos(omega * tm),
                             tm - tm.mean()])
        return np.linalg.pinv(x)

    i0, i1, i2 = _columns(breaths)
    n = t.size
    k_max, k_step = sign_shifts(t, i0, i1, i2, max_delay)
    fin = np.isfinite(f)
    cf = np.concatenate(([0.0], np.cumsum(np.where(fin, f, 0.0))))
    cn = np.concatenate(([0], np.cumsum(fin)))
    phases = []
    for a, b in ((i0, i1), (i1, i2)):
        m = b - a
        lo = a + (0.2 * m).astype(np.int64)
        hi = np.maximum(a + (0.8 * m).astype(np.int64), lo + 1)
        keep = hi + k_max <= n
        for k in range(0, k_max + 1, k_step):
            keep &= (cn[np.minimum(hi + k, n)] - cn[np.minimum(lo + k, n)]) > 0
        lo, hi = lo[keep], hi[keep]
        phases.append((lo, hi, _sine_projector(0.5 * (t[lo] + t[np.minimum(hi, n - 1)]),
                                               omega)))
    best, ratio = -1.0, float("nan")
    for k in range(0, k_max + 1, k_step):
        amp = [np.hypot(*(proj @ ((cf[hi + k] - cf[lo + k]) / (cn[hi + k] - cn[lo + k])))[1:3])
               for lo, hi, proj in phases]
        if min(amp) > 0.0 and abs(np.log(amp[1] / amp[0])) > best:
            best, ratio = abs(np.log(amp[1] / amp[0])), amp[1] / amp[0]
    return ratio


@pytest.mark.parametrize("case", ["plain", "slow analyser", "gaps", "inverted"])
def test_sign_check_is_its_numpy_formulation(case):
    from istlung.analysis.conditioning import check_sign

    slow = case == "slow analyser"
    rec = istlung.simulate("normal", istlung.Protocol(
        period=180.0, duration=360.0, delay=0.8 if slow else 0.0,
        response_time=0.4 if slow else 0.0, noise_f=1e-4), seed=3, truth=False)
    t, q, f = rec.time_s, rec.flow_l_s, rec.fn2o.copy()
    if case == "gaps":
        f[(t % 37.0) < 0.3] = np.nan
    if case == "inverted":
        q = -q
    w = 2 * np.pi / 180.0
    ph = _phase_arrays(t, q)
    _, ratio = check_sign(t, q, f, w, ph)
    # the same windows and means; the sine fitted through an orthonormalised
    # design instead of the pseudo-inverse: the same ratio to rounding (the realistic
    # cases differ by 4e-12 at most)
    assert ratio == pytest.approx(_check_sign_numpy(t, f, w, ph), rel=1e-10)


def test_the_flow_pass_without_a_finite_concentration():
    """Without a finite concentration the flow pass counts none, and none negative,
    and its largest value is -inf (as :func:`_finite_stats`)."""
    from istlung.analysis._flow_kernels import flow_pass

    t = np.arange(100.0)
    assert flow_pass(t, np.sin(t), t, True, np.full(t.size, np.nan), True)[8] == (0, 0, -np.inf)


def test_the_first_pass_gives_the_separate_checks_numbers(gappy):
    """:func:`_first_pass` feeds the median interval, the concentration check and
    the flow pass: the same numbers as each check's own pass."""
    from istlung.analysis.conditioning import (
        _finite_stats,
        _first_pass,
        _flow_results,
        _median_dt,
    )

    t, q, vol = gappy
    f = np.abs(np.sin(t / 7.0)) * 0.01
    f[[5, 2_000]] = np.nan
    for n in (100_000, 2_000, 100):
        first = _first_pass(t, q, f, vol, n)
        assert _median_dt(t, n, first) == _median_dt(t, n) == np.median(np.diff(t[:n + 1]))
        assert first.stats == _finite_stats(f)
    for scaled in (False, True):
        a = _flow_results(t, q, f, vol, first, scaled)
        b = _flow_results(t, q, f, vol, None, False)
        assert a[:2] == b[:2]
        np.testing.assert_array_equal(a[3], b[3])     # NaN where the volume has a gap
        np.testing.assert_array_equal(a[2], b[2])
        for x, y in zip(a[4], b[4], strict=True):
            np.testing.assert_array_equal(x, y)
    assert _first_pass(t, q[:-1], f, vol, 100) is None


def test_the_running_count_of_a_finite_concentration_is_the_sample_number(gappy):
    """The flow pass stores the running count of the finite concentration only from
    its first non-finite sample on; empty, it reads as the sample number, and the
    sign check's phase amplitudes are those of the stored count."""
    from istlung.analysis._flow_kernels import (
        count_at,
        flow_pass,
        phase_amplitudes,
        running_sums,
    )

    t, gappy_q, vol = gappy
    f = 0.02 + 0.01 * np.sin(2.0 * np.pi * t / 60.0)
    # the count is stored when a flow or concentration sample is not finite
    for q, gaps in ((np.nan_to_num(gappy_q), False), (gappy_q, True)):
        for where in ([], [0], [1], [t.size - 1], [17, 18, 4000]):
            g = f.copy()
            g[where] = np.nan
            cf, cn = flow_pass(t, q, vol, True, g, True)[6:8]
            rf, rn = running_sums(g)
            np.testing.assert_array_equal(cf, rf)
            assert cn.size == (rn.size if where or gaps else 0)
            assert [count_at(cn, i) for i in range(rn.size)] == rn.tolist()
    cf, cn = flow_pass(t, np.nan_to_num(gappy_q), vol, True, f, True)[6:8]
    assert cn.size == 0
    i0 = np.arange(100, t.size - 600, 500, dtype=np.int64)
    i1 = i0 + 200
    for a, b in ((i0, i1), (i1, i0 + 500)):
        got = phase_amplitudes(t, cf, cn, a, b, 40, 10, 2.0 * np.pi / 60.0)
        want = phase_amplitudes(t, *running_sums(f), a, b, 40, 10, 2.0 * np.pi / 60.0)
        assert got.size > 0
        np.testing.assert_array_equal(got, want)


def test_the_flow_pass_for_finite_samples_is_the_tested_pass():
    """The untested first pass of :func:`flow_pass` gives the tested pass's numbers,
    and hands over to it for any NaN or infinity of the time, flow or
    concentration (random short recordings; the volume's NaN stays in its sums)."""
    from istlung.analysis._flow_kernels import _flow_tested, flow_pass

    rng = np.random.default_rng(7)
    for _ in range(300):
        m = int(rng.integers(1, 200))
        t = np.cumsum(rng.uniform(0.005, 0.015, m))
        q, f = rng.standard_normal(m), rng.uniform(-0.01, 0.05, m)
        vol = np.cumsum(q) * 0.01
        for arr in (q, f, t, vol):
            if rng.random() < 0.3:
                arr[rng.integers(0, m)] = rng.choice([np.nan, np.inf, -np.inf])
        for with_f in (True, False):
            got = flow_pass(t, q, vol, True, f if with_f else t, with_f)
            out, cf = np.empty(m), np.empty(m + 1 if with_f else 1)
            cn = np.zeros(cf.size, dtype=np.int64)
            out[0] = cf[0] = 0.0
            inc, fin, srr, srf, sff, fstats = _flow_tested(t, q, vol, True, f if with_f else t,
                                                           with_f, out, cf, cn)
            assert got[:2] == (inc, fin)
            np.testing.assert_array_equal(got[2], out)
            np.testing.assert_array_equal(got[3:6], (srr, srf, sff))
            np.testing.assert_array_equal(got[6], cf)
            np.testing.assert_array_equal(got[8], fstats)
            if with_f and got[7].size == 0:      # untested: every sample finite
                np.testing.assert_array_equal(cn, np.arange(m + 1))
            elif with_f:
                np.testing.assert_array_equal(got[7], cn)


def _contrast_reference(ap, an):
    """The sign check's deciding ratio, written out: the first largest |log ratio|."""
    best, ratio = -1.0, float("nan")
    for a, b in zip(ap.tolist(), an.tolist(), strict=True):
        if not (math.isfinite(a) and math.isfinite(b)) or a <= 0.0 or b <= 0.0:
            continue
        if abs(math.log(b / a)) > best:
            best, ratio = abs(math.log(b / a)), b / a
    return ratio


def test_the_sign_contrast_is_the_ratio_at_the_largest_log_contrast():
    """:func:`sign_contrast` is the ratio of the two phases' amplitudes at the advance
    of the largest |log ratio| (the first of equal ones), from
    :func:`phase_amplitudes`; NaN when either has none."""
    from istlung.analysis._flow_kernels import phase_amplitudes, running_sums, sign_contrast

    rng = np.random.default_rng(3)
    t = np.arange(6000) * 0.01
    decided = 0
    for trial in range(40):
        f = 0.02 + 0.01 * np.sin(2.0 * np.pi * t / 20.0) + 0.002 * rng.standard_normal(t.size)
        if trial % 4 == 0:
            f[rng.integers(0, t.size, 200)] = np.nan
        cf, cn = running_sums(f)
        i0 = np.sort(rng.choice(np.arange(10, t.size - 800), 14, replace=False)).astype(np.int64)
        i0 = i0[np.diff(i0, prepend=-100) > 60][: 8 + trial % 8]
        i1, i2 = i0 + 30 + trial, i0 + 60 + 2 * trial
        om = 2.0 * np.pi / 20.0
        ap = phase_amplitudes(t, cf, cn, i0, i1, 40, 10, om)
        an = phase_amplitudes(t, cf, cn, i1, i2, 40, 10, om)
        got = sign_contrast(t, cf, cn, i0, i1, i2, 40, 10, om)
        want = _contrast_reference(ap, an) if ap.size and an.size else float("nan")
        np.testing.assert_array_equal(got, want)
        decided += math.isfinite(got)
    assert decided >= 30       # most draws have phases enough to decide


def test_the_checks_pass_gives_the_breath_tables_integrals_of_unchanged_samples():
    """:attr:`Conditioned.cumulative` is the breath table's cumulative integrals of the
    conditioned recording (:func:`cumulative` with its volume) when the checks
    changed nothing, and None when they changed the flow, the volume or the
    concentration, or a sample is not finite."""
    from istlung.analysis._kernels import cumulative
    from istlung.analysis.conditioning import condition
    from istlung.model.artefacts import analyser

    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, duration=300.0))
    f_gap = rec.fn2o.copy()
    f_gap[4000] = np.nan
    cases = {
        "clean": (rec, True),
        "analyser": (dataclasses.replace(rec, fn2o=analyser(rec.fn2o, 100.0, 0.3, 0.1)), False),
        "inverted": (dataclasses.replace(rec, flow_l_s=-rec.flow_l_s, volume_l=-rec.volume_l),
                     False),
        "percent": (dataclasses.replace(rec, fn2o=rec.fn2o * 100.0), False),
        "no volume": (dataclasses.replace(rec, volume_l=None), False),
        "leak": (dataclasses.replace(rec, volume_l=None, flow_l_s=np.where(
            rec.flow_l_s < 0, 0.9 * rec.flow_l_s, rec.flow_l_s)), False),
        "gap": (dataclasses.replace(rec, fn2o=f_gap), False),
    }
    for name, (r, kept) in cases.items():
        c = condition(r, 180.0)
        assert (c.cumulative is not None) == kept, name
        if kept:
            t, q, f, v = (np.asarray(getattr(c.recording, a), dtype=float)
                          for a in ("time_s", "flow_l_s", "fn2o", "volume_l"))
            cq, cqf, bad = cumulative(t, q, f, v, True, t.size)
            assert bad.size == 0
            np.testing.assert_array_equal(c.cumulative[0], cq)
            np.testing.assert_array_equal(c.cumulative[1], cqf)
    assert condition(rec, 180.0, flow_correction="none").cumulative is None


def test_the_default_analysis_takes_the_checks_integrals(monkeypatch):
    """On a recording the checks leave as it is, the default tidal analysis tabulates
    the window from the checks' cumulative integrals (no second pass): with the
    breath table's own pass disabled it gives the same result."""
    from istlung.analysis import _kernels
    from istlung.analysis.api import analyse

    rec = istlung.simulate("normal", istlung.Protocol(period=180.0, duration=540.0))
    want = analyse(rec, method="tidal")

    def refuse(*args):
        raise AssertionError("the cumulative integrals were computed again")

    monkeypatch.setattr(_kernels, "window_table", refuse)
    got = analyse(rec, method="tidal")
    assert (got.vd, got.elv, got.qp, got.qp_se) == (want.vd, want.elv, want.qp, want.qp_se)
