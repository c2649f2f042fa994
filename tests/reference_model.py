"""An independent, plain implementation of docs/model.md §2-7 with solve_ivp.

Written straight from the equations, in concentrations (F, C) rather than the
engine's amounts, with none of the engine's code. Each inspiration and each
expiration is integrated separately, so no solver step straddles a switch.
Used by the validation tests (as stored outputs, see make_reference_data.py)
and by the benchmarks (as the speed reference).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

ND = 10


def reference_simulate(subject, period=180.0, duration=540.0, fs=100.0, mean=0.06,
                       amplitude=0.03, initial="equilibrated", lam=0.47, method="RK45",
                       rtol=1e-10, atol=None):
    """Return (time, fmouth, flow) sampled at n/fs for a istlung Subject-like object.

    ``period`` and ``amplitude`` may be sequences (a sum of sines, one
    amplitude per period), integrated as one forcing.
    """
    vd, va, vt, ti = subject.vd, subject.va, subject.vt, subject.ti
    tb = 60.0 / subject.rr
    gam = subject.gamma
    qt = subject.cardiac_output / 60.0
    qs = subject.shunt / 60.0
    qp = qt - qs
    ft = np.array(subject.tidal_fraction, float)
    fv = np.array(subject.volume_fraction, float)
    fq = np.array(subject.perfusion_fraction, float)
    ft, fv, fq = ft / ft.sum(), fv / fv.sum(), fq / fq.sum()
    n = ft.size
    vbar = va * fv
    qj = qp * fq
    body = subject.body
    q = np.array(body.flow_fraction, float)
    qk = qt * q / q.sum()
    vstar = np.array(body.blood_volume) + np.array(body.partition) * np.array(body.tissue_volume)
    nk = qk.size
    vm = vd / ND
    omegas = 2 * math.pi / np.atleast_1d(np.asarray(period, float))
    amps = np.broadcast_to(np.atleast_1d(np.asarray(amplitude, float)), omegas.shape)
    atol = 1e-13 if atol is None else atol

    def fi(t):
        return mean + sum(a * np.sin(w * t) for a, w in zip(amps, omegas, strict=True))

    def rhs(t, x, insp, v_start, t0):
        fd = x[:ND]
        fa = x[ND:ND + n]
        ck = x[ND + n:]
        cv = qk @ ck / qt
        ca = (np.sum(qj * lam * fa) + qs * cv) / qt
        dx = np.empty_like(x)
        if insp:
            vdot_j = ft * vt / ti
            v = v_start + vdot_j * (t - t0)
            vdot = vdot_j.sum()
            up = np.concatenate(([fi(t)], fd[:-1]))
            dx[:ND] = vdot * (up - fd) / vm
            fin = fd[-1]
            # d(V F)/dt = Vdot F_in + Q (Cv - lam F)  =>  V dF/dt = Vdot (F_in - F) + Q(...)
            dx[ND:ND + n] = (vdot_j * (fin - fa) + qj * (cv - lam * fa)) / v
        else:
            v = vbar + (v_start - vbar) * np.exp(-gam * (t - t0))
            vdot_j = -gam * (v - vbar)
            absv = np.abs(vdot_j)
            flow = absv.sum()
            fmix = np.sum(absv * fa) / flow if flow > 0 else fa.mean()
            down = np.concatenate((fd[1:], [fmix]))
            dx[:ND] = flow * (down - fd) / vm
            # outflow at the compartment's own concentration: V dF/dt = Q (Cv - lam F)
            dx[ND:ND + n] = qj * (cv - lam * fa) / v
        dx[ND + n:] = qk * (ca - ck) / vstar
        return dx

    f0 = mean if initial == "equilibrated" else 0.0
    x = np.concatenate((np.full(ND, f0), np.full(n, f0), np.full(nk, lam * f0)))
    ns = int(math.floor(duration * fs + 1e-9)) + 1
    t_s = np.arange(ns) / fs
    fmouth = np.empty(ns)
    flow_s = np.empty(ns)
    v = vbar.copy()
    k = 0
    while k * tb < duration + 1e-12:
        for insp in (True, False):
            t0 = k * tb if insp else k * tb + ti
            t1 = k * tb + ti if insp else (k + 1) * tb
            mask = (t_s >= t0 - 1e-12) & (t_s < t1 - 1e-12)
            t_eval = np.clip(t_s[mask], t0, None)
            t1c = min(t1, duration)
            if t1c > t0:
                te = t_eval if (t_eval.size and t_eval[-1] >= t1c - 1e-12) else \
                    np.append(t_eval, t1c)
                sol = solve_ivp(rhs, (t0, t1c), x, method=method, rtol=rtol, atol=atol,
                                t_eval=te, args=(insp, v.copy(), t0))
                if not sol.success:
                    raise RuntimeError(sol.message)
                if t_eval.size:
                    ys = sol.y[:, :t_eval.size]
                    if insp:
                        fmouth[mask] = fi(t_eval)
                        flow_s[mask] = vt / ti
                    else:
                        fmouth[mask] = ys[0]
                        vv = vbar[:, None] + (v - vbar)[:, None] * np.exp(-gam * (t_eval - t0))
                        flow_s[mask] = -gam * (vv - vbar[:, None]).sum(axis=0)
                x = sol.y[:, -1]
            elif t_eval.size:
                # a phase that starts exactly at the end of the run: one sample, no time
                fmouth[mask] = fi(t_eval) if insp else x[0]
                flow_s[mask] = vt / ti if insp else -gam * (v - vbar).sum()
            if insp:
                v = v + ft * vt * (min(t1, duration) - t0) / ti
            else:
                v = vbar + (v - vbar) * np.exp(-gam * (min(t1, duration) - t0))
        k += 1
    return t_s, fmouth, flow_s
