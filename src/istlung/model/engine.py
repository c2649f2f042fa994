"""simulate(), simulate_many() and simulate_driven(): the forward model's entry points."""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from istlung._version import __version__
from istlung.errors import IstlungError
from istlung.model import artefacts, kernels
from istlung.parameters import Protocol, Subject, load_subject
from istlung.recording import Recording, Truth


def _arrays(subject: Subject, protocol: Protocol) -> dict:
    """Kernel inputs in internal units (s, L, L/s); fractions renormalised to sum to 1.

    Cached per subject and forcing (the kernels only read them): studies run the
    same few subjects and protocols many times. The forcing is the protocol's
    first sine (see :func:`_sines` for the others).
    """
    return _arrays_cached(subject, protocol.ostwald, protocol.mean, protocol.amplitudes[0],
                          protocol.periods[0])


def _sines(subject: Subject, protocol: Protocol) -> list[tuple[dict, bool]]:
    """Kernel inputs and wash-in flag of each sine of the forcing.

    For a given breathing pattern the tracer equations are linear in the
    tracer, so the response to ``mean + sum_k a_k sin(w_k t)`` is the response
    to ``mean + a_1 sin(w_1 t)`` from the protocol's initial state plus, for
    each further sine, the response to ``a_k sin(w_k t)`` alone from zero
    tracer. One kernel run per sine; a single sine is one run, as before.
    """
    out = [(_arrays(subject, protocol), protocol.initial == "washin")]
    for p, amp in zip(protocol.periods[1:], protocol.amplitudes[1:], strict=True):
        out.append((_arrays_cached(subject, protocol.ostwald, 0.0, amp, p), True))
    return out


@functools.lru_cache(maxsize=1024)
def _arrays_cached(subject: Subject, ostwald: float, mean: float, amplitude: float,
                   period: float) -> dict:
    ft = np.asarray(subject.tidal_fraction, dtype=float)
    fv = np.asarray(subject.volume_fraction, dtype=float)
    fq = np.asarray(subject.perfusion_fraction, dtype=float)
    body = subject.body
    qfrac = np.asarray(body.flow_fraction, dtype=float)
    qt = subject.cardiac_output / 60.0
    qs = subject.shunt / 60.0
    return dict(
        vm=subject.vd / kernels.ND,
        tb=subject.breath_period,
        ti=subject.ti,
        gamma=subject.gamma,
        qt=qt,
        qs=qs,
        lam=ostwald,
        fbar=mean,
        famp=amplitude,
        omega=2.0 * math.pi / period,
        vbar=subject.va * fv / fv.sum(),
        ft=ft / ft.sum(),
        qj=(qt - qs) * fq / fq.sum(),
        qk=qt * qfrac / qfrac.sum(),
        vstar=np.asarray(body.effective_volume, dtype=float),
    )


def _n_breaths(subject: Subject, protocol: Protocol) -> int:
    return int(math.ceil(protocol.duration / subject.breath_period)) + 2


def _rng(seed, protocol: Protocol) -> np.random.Generator | None:
    """The artefacts' generator, or None when no artefact draws random numbers."""
    if protocol.vt_cv or protocol.noise_f or protocol.noise_flow:
        return np.random.default_rng(seed)
    return None


def _conservation(cons: np.ndarray) -> dict:
    inspired, expired, c0, c1 = (float(x) for x in cons[:4])
    imbalance = (inspired - expired) - (c1 - c0)
    scale = max(abs(inspired), abs(expired), abs(c1 - c0), 1e-300)
    return dict(inspired=inspired, expired=expired, content_start=c0, content_end=c1,
                imbalance=imbalance, relative_imbalance=abs(imbalance) / scale)


@functools.lru_cache(maxsize=4096)
def _params_dict(obj) -> dict:
    """``obj.to_dict()`` of a frozen (hashable) parameter object, computed once."""
    return obj.to_dict()


def _kernel(subject: Subject, protocol: Protocol, vt_breath: np.ndarray,
            truth: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run the parametric kernel once per sine of the forcing and add the runs up.

    Returns ``(signals (4, n), fa, blood, cons)``: ``signals`` holds time [s],
    clean mouth F, clean flow [L/s] and volume [L] as rows of one block (one
    allocation, rows contiguous). ``fa`` (n, N) and ``blood`` (n, 2 + K) are
    filled only when ``truth`` is set.
    """
    sines = _sines(subject, protocol)
    a, washin = sines[0]
    signals, fa, blood, cons = _kernel_once(subject, protocol, a, washin, vt_breath, truth)
    for a, washin in sines[1:]:
        more = _kernel_once(subject, protocol, a, washin, vt_breath, truth)
        signals[1] += more[0][1]
        fa += more[1]
        blood += more[2]
        cons[:4] += more[3][:4]
    return signals, fa, blood, cons


def _kernel_once(subject: Subject, protocol: Protocol, a: dict, washin: bool,
                 vt_breath: np.ndarray, truth: bool):
    """One run of the parametric kernel for the forcing in ``a``; see :func:`_kernel`."""
    ns = protocol.n_samples
    n = subject.n_compartments
    nk = len(subject.body.names)
    signals = np.empty((4, ns))
    fa = np.empty((ns, n) if truth else (0, n))
    blood = np.empty((ns, 2 + nk) if truth else (0, 2 + nk))
    cons = np.empty(7)
    kernels.simulate_breathing(
        a["vm"], a["tb"], a["ti"], a["gamma"], a["qt"], a["qs"], a["lam"], a["fbar"],
        a["famp"], a["omega"], a["vbar"], a["ft"], a["qj"], a["qk"], a["vstar"], vt_breath,
        protocol.fs, protocol.max_step, washin,
        signals[0], signals[1], signals[2], signals[3], fa, blood, cons)
    return signals, fa, blood, cons


def _truth_arrays(subject: Subject, protocol: Protocol, vt_breath: np.ndarray) -> dict:
    """The per-sample truth of a run, by re-running its (deterministic) kernel.

    Same inputs, same compiled code, so the values are those the first run
    would have recorded; the clean mouth signals come out fresh, sharing no
    memory with the recording.
    """
    signals, fa, blood, _ = _kernel(subject, protocol, vt_breath, True)
    time = signals[0]
    fi = protocol.inspired(time)
    return dict(fa=fa, ca=blood[:, 0].copy(), cv=blood[:, 1].copy(), ck=blood[:, 2:].copy(),
                fi=fi, fn2o_clean=signals[1], flow_clean=signals[2])


def _finish(subject: Subject, protocol: Protocol, seed, rng, signals: np.ndarray,
            vt_breath: np.ndarray, cons: np.ndarray, truth: bool) -> Recording:
    """Apply artefacts and assemble the Recording (with a deferred Truth if asked)."""
    fs = protocol.fs
    time, f_clean, flow_clean, vol = signals
    f = artefacts.analyser(f_clean, fs, protocol.delay, protocol.response_time)
    flow = artefacts.add_noise(flow_clean, protocol.noise_flow, rng)
    f = artefacts.add_noise(f, protocol.noise_f, rng)
    meta = dict(period=protocol.period, fs=fs, subject=subject.name,
                subject_params=_params_dict(subject), protocol=_params_dict(protocol),
                seed=seed, version=__version__, generator="istlung.simulate")
    conservation = _conservation(cons)
    if not truth:
        meta["conservation"] = conservation
        return Recording(time_s=time, flow_l_s=flow, volume_l=vol, fn2o=f, meta=meta)
    # the truth keeps the clean signals and never shares memory with the recorded
    # ones: where an artefact made a new array the clean one is kept as it is,
    # otherwise the deferred computation supplies a fresh clean copy
    rec_truth = Truth(fn2o_clean=None if f is f_clean else f_clean,
                      flow_clean=None if flow is flow_clean else flow_clean,
                      conservation=conservation,
                      compute=functools.partial(_truth_arrays, subject, protocol, vt_breath))
    return Recording(time_s=time, flow_l_s=flow, volume_l=vol, fn2o=f, meta=meta,
                     truth=rec_truth)


def simulate(subject: Subject | str, protocol: Protocol | None = None, seed: int | None = None,
             *, truth: bool = True) -> Recording:
    """Simulate an Inspired Sinewave Test on a tidally breathing subject.

    Parameters
    ----------
    subject : Subject or str
        The subject, or a built-in name / TOML path for :func:`load_subject`.
    protocol : Protocol, optional
        Forcing, sampling, initial state and artefacts (default ``Protocol()``).
    seed : int, optional
        Seed of the artefacts' random numbers (tidal-volume variability and
        noise). Results are deterministic for a given seed.
    truth : bool
        Attach the per-sample ground truth (alveolar F, C_a, C_v, C_k, clean
        signals). Its conservation balance is computed with the run; the
        arrays are computed on first access (see :class:`istlung.Truth`), so
        a run whose truth is never read costs what ``truth=False`` costs.

    Returns
    -------
    Recording
        ``time_s`` [s], ``flow_l_s`` [L/s], ``volume_l`` [L], ``fn2o`` [fraction]
        sampled at ``n / fs``, with metadata and (if asked) ground truth. The
        four signals are rows of one (4, n) block.

    Notes
    -----
    The engine follows docs/model.md §2-8; its scheme is described in
    :mod:`istlung.model.kernels`. No step straddles an inspiration/expiration
    switch.
    """
    return _run(load_subject(subject), protocol or Protocol(), seed, truth)


def _run(subject: Subject, protocol: Protocol, seed, truth: bool) -> Recording:
    """One simulation: kernel, artefacts, Recording."""
    rng = _rng(seed, protocol)
    vt_breath = artefacts.breath_tidal_volumes(subject.vt, _n_breaths(subject, protocol),
                                               protocol.vt_cv, rng)
    signals, _, _, cons = _kernel(subject, protocol, vt_breath, False)
    return _finish(subject, protocol, seed, rng, signals, vt_breath, cons, truth)


def simulate_many(subjects: Sequence[Subject | str], protocol: Protocol | None = None,
                  seeds: Sequence[int | None] | int | None = None, *,
                  protocols: Sequence[Protocol] | None = None,
                  n_threads: int | None = None) -> list[Recording]:
    """Simulate many subjects on all cores (the compiled kernel runs in threads).

    Parameters
    ----------
    subjects : sequence of Subject or str
        The subjects.
    protocol : Protocol, optional
        Shared protocol (default ``Protocol()``).
    seeds : int or sequence, optional
        One seed per subject, or one base seed (subject i gets ``[base, i]``).
    protocols : sequence of Protocol, optional
        One protocol per subject instead of ``protocol``.
    n_threads : int, optional
        Threads to use (default: all cores).

    Returns
    -------
    list of Recording
        Without per-sample ground truth (use :func:`simulate` for that); the
        conservation balance is in each recording's ``meta``.
    """
    subs = [load_subject(s) for s in subjects]
    if not subs:
        raise IstlungError("subjects is empty: give at least one subject")
    if protocols is None:
        protocols = [protocol or Protocol()] * len(subs)
    protocols = list(protocols)
    if len(protocols) != len(subs):
        raise IstlungError(f"protocols has {len(protocols)} entries but there are "
                           f"{len(subs)} subjects")
    if seeds is None or isinstance(seeds, (int, np.integer)):
        seed_list = [None if seeds is None else [int(seeds), i] for i in range(len(subs))]
    else:
        seed_list = list(seeds)
        if len(seed_list) != len(subs):
            raise IstlungError(f"seeds has {len(seed_list)} entries but there are "
                               f"{len(subs)} subjects")
    workers = os.cpu_count() or 1
    if n_threads is not None:
        workers = max(1, min(int(n_threads), workers))

    def run(i: int) -> Recording:
        return _run(subs[i], protocols[i], seed_list[i], truth=False)

    if workers == 1 or len(subs) == 1:
        return [run(i) for i in range(len(subs))]
    # the compiled kernel releases the GIL, so threads run subjects in parallel
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(run, range(len(subs))))


@functools.lru_cache(maxsize=64)
def _lung_template(body, ostwald: float) -> dict:
    """Kernel arrays of a one-compartment lung with ``body`` (scaled by ``run_lung``)."""
    return _arrays(Subject(vd=0.15, va=2.5, vt=0.5, ti=1.0, rr=20.0, gamma=1.0, shunt=0.0,
                           cardiac_output=5.0, body=body, name="lung"),
                   Protocol(ostwald=ostwald))


class DrivenSignals:
    """Sampled mouth flow and inspired concentration that drive the model, checked once.

    The layout of the model's steps depends on the signals only
    (:func:`~istlung.model.kernels.driven_schedule`), so a fit that runs the
    driven model many times on one recording builds it once: make one
    ``DrivenSignals`` and call :meth:`run` per parameter set.

    Parameters
    ----------
    time_s, flow_l_s, fi, volume_l, max_step
        As :func:`simulate_driven`.

    Raises
    ------
    IstlungError
        Mismatched or non-finite inputs.
    """

    def __init__(self, time_s, flow_l_s, fi, *, volume_l=None, max_step: float = 0.1):
        t = np.ascontiguousarray(time_s, dtype=float)
        q = np.ascontiguousarray(flow_l_s, dtype=float)
        f = np.ascontiguousarray(fi, dtype=float)
        if not (t.shape == q.shape == f.shape) or t.ndim != 1 or t.size < 2:
            raise IstlungError("time_s, flow_l_s and fi must be 1-D arrays of the same "
                               "length >= 2")
        for name, x in (("time_s", t), ("flow_l_s", q), ("fi", f)):
            if not np.all(np.isfinite(x)):
                raise IstlungError(f"{name} has non-finite values: the driven model needs "
                                   "complete signals")
        if np.any(np.diff(t) <= 0):
            raise IstlungError("time_s must be strictly increasing")
        if not (np.isfinite(max_step) and max_step > 0):
            raise IstlungError(f"max_step must be a positive number of seconds, got {max_step}")
        if volume_l is None:
            dvol = 0.5 * (q[1:] + q[:-1]) * np.diff(t)
        else:
            v = np.ascontiguousarray(volume_l, dtype=float)
            if v.shape != t.shape or not np.all(np.isfinite(v)):
                raise IstlungError("volume_l must be finite and as long as time_s")
            dvol = np.diff(v)
        self.time_s, self.flow_l_s, self.fi, self._dvol = t, q, f, dvol
        self.max_step = float(max_step)
        self.steps, self.send, self.scum = kernels.driven_schedule(t, q, dvol, f,
                                                                   self.max_step)

    def with_max_step(self, max_step: float) -> DrivenSignals:
        """The same signals laid out with another longest step [s] (checked once)."""
        if not (np.isfinite(max_step) and max_step > 0):
            raise IstlungError(f"max_step must be a positive number of seconds, got {max_step}")
        other = object.__new__(DrivenSignals)
        other.time_s, other.flow_l_s, other.fi, other._dvol = (self.time_s, self.flow_l_s,
                                                               self.fi, self._dvol)
        other.max_step = float(max_step)
        other.steps, other.send, other.scum = kernels.driven_schedule(
            self.time_s, self.flow_l_s, self._dvol, self.fi, other.max_step)
        return other

    @property
    def n_steps(self) -> int:
        """Number of model steps."""
        return int(self.steps.shape[0])

    def run(self, subject: Subject | str, *, ostwald: float = 0.47,
            initial_f: float | None = None, truth: bool = False,
            samples=None) -> tuple[np.ndarray, dict]:
        """Run the model on these signals.

        Parameters
        ----------
        subject : Subject or str
            As :func:`simulate_driven`.
        ostwald : float
            Blood-gas partition coefficient.
        initial_f : float, optional
            Initial gas concentration (default: the mean of ``fi``).
        truth : bool
            Also return the alveolar and blood truth.
        samples : array of bool, optional
            The samples whose mouth concentration is wanted (default: all);
            the others are NaN. The model's state is the same either way.

        Returns
        -------
        fmouth, info
            As :func:`simulate_driven`.

        Raises
        ------
        IstlungError
            A flow that empties a compartment.
        """
        subject = load_subject(subject)
        a = _arrays(subject, Protocol(ostwald=ostwald))
        out, cons, fa, blood = self._kernel(a, initial_f, samples, truth)
        info = {"conservation": _conservation(cons)}
        if truth:
            info.update(fa=fa, ca=blood[:, 0], cv=blood[:, 1], ck=blood[:, 2:])
        return out, info


    def run_lung(self, vd: float, elv: float, qp: float, *, body=None, ostwald: float = 0.47,
                 initial_f: float | None = None, samples=None,
                 fractions=None) -> np.ndarray:
        """Mouth concentration of a lung without shunt (the model fits' lungs).

        The same as :meth:`run` with ``Subject(vd=vd, va=elv, shunt=0,
        cardiac_output=qp, body=body)`` (and the compartments' fractions of
        ``fractions``), without building and checking a Subject for each
        parameter set.

        Parameters
        ----------
        vd, elv : float, [L]
            Deadspace and alveolar volume at the start.
        qp : float, [L/min]
            Pulmonary blood flow (= cardiac output).
        body : Body, optional
            Body compartments (default: the standard body).
        ostwald, initial_f, samples
            As :meth:`run`.
        fractions : (array, array, array), optional, [-]
            Volume, ventilation and perfusion fractions of the alveolar
            compartments (each positive, renormalised to sum to 1); default:
            one compartment.

        Returns
        -------
        ndarray, [fraction]
            Mouth concentration at the samples.

        Raises
        ------
        IstlungError
            A non-positive parameter, or a flow that empties the lung.
        """
        if not all(math.isfinite(v) and v > 0.0 for v in (vd, elv, qp)):
            raise IstlungError(f"vd, elv and qp must be positive, got {vd}, {elv}, {qp}")
        base = _lung_template(body, float(ostwald))
        qt = float(qp) / 60.0
        if fractions is None:
            vbar, ft, qj = np.array([float(elv)]), np.ones(1), np.array([qt])
        else:
            fv, ft, fq = (np.asarray(f, dtype=float) for f in fractions)
            vbar, ft, qj = float(elv) * fv / fv.sum(), ft / ft.sum(), qt * fq / fq.sum()
        a = dict(base, vm=float(vd) / kernels.ND, qt=qt, qs=0.0, vbar=vbar, ft=ft, qj=qj,
                 qk=base["qk"] * (qt / base["qt"]))
        return self._kernel(a, initial_f, samples, False)[0]

    def _kernel(self, a: dict, initial_f, samples, truth: bool):
        """Run the compiled kernel on the arrays ``a`` of :func:`_arrays`."""
        t, f = self.time_s, self.fi
        n = a["vbar"].size
        nk = a["qk"].size
        ns = t.size
        if samples is None:
            need = np.empty(0, dtype=np.uint8)
        else:
            need = np.ascontiguousarray(samples, dtype=np.uint8)
            if need.shape != t.shape:
                raise IstlungError("samples must mark each sample of time_s")
        out = np.empty(ns)
        fa = np.empty((ns, n) if truth else (0, n))
        blood = np.empty((ns, 2 + nk) if truth else (0, 2 + nk))
        cons = np.empty(7)
        f0 = float(np.mean(f)) if initial_f is None else float(initial_f)
        status = kernels.simulate_driven(a["vm"], a["qt"], a["qs"], a["lam"], a["vbar"],
                                         a["ft"], a["qj"], a["qk"], a["vstar"], t, self.flow_l_s,
                                         f, self.steps, self.send, self.scum, need, f0, out, fa,
                                         blood, cons)
        if status == kernels.STATUS_NEGATIVE_VOLUME:
            raise IstlungError("the flow signal empties an alveolar compartment (integrated "
                               "expiration exceeds the lung volume): check flow units and sign")
        return out, cons, fa, blood


def simulate_driven(subject: Subject | str, time_s, flow_l_s, fi, *, volume_l=None,
                    ostwald: float = 0.47,
                    initial_f: float | None = None, max_step: float = 0.1,
                    truth: bool = False) -> tuple[np.ndarray, dict]:
    """Drive the model with a sampled mouth flow and inspired concentration.

    Parameters
    ----------
    subject : Subject or str
        Supplies deadspace, relaxed volumes, fractions and circulation; its
        breathing-pattern fields (vt, ti, rr, gamma) are not used.
    time_s : array, [s]
        Strictly increasing sample times.
    flow_l_s : array, [L/s]
        Mouth flow at the samples, positive on inspiration.
    volume_l : array, [L], optional
        Volume at the samples; its increments are the volumes moved between
        samples (default: trapezoidal integral of the flow). Between samples
        the flow is piecewise constant: one phase when the sampled flows share
        a sign, otherwise a switch placed so the interval moves its volume.
    fi : array, [fraction]
        Inspired concentration at the samples.
    ostwald : float
        Blood-gas partition coefficient.
    initial_f : float, optional
        Initial gas concentration, blood at ``ostwald * initial_f``
        (default: the mean of ``fi``, i.e. equilibrated).
    max_step : float, [s]
        Longest internal step. Steps span consecutive samples that move gas
        the same way (:func:`~istlung.model.kernels.driven_schedule`); the
        mouth concentration at samples inside a step comes from the step's
        closed-form solution. A ``max_step`` below the sampling interval
        steps at every sample.
    truth : bool
        Also return the alveolar and blood truth (interpolated linearly in
        time inside a step).

    Returns
    -------
    fmouth : ndarray, [fraction]
        Mouth concentration at the samples: ``fi`` while flow > 0, the first
        deadspace compartment otherwise.
    info : dict
        ``conservation`` and, with ``truth``, ``fa``, ``ca``, ``cv``, ``ck``.

    Raises
    ------
    IstlungError
        Mismatched or non-finite inputs, or a flow that empties a compartment.

    See Also
    --------
    DrivenSignals : the same for many parameter sets on one set of signals.
    """
    signals = DrivenSignals(time_s, flow_l_s, fi, volume_l=volume_l, max_step=max_step)
    return signals.run(subject, ostwald=ostwald, initial_f=initial_f, truth=truth)
