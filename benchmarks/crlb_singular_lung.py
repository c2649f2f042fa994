"""Where the Cramer-Rao bound understates the error: a near-singular 2-compartment lung.

Random subject 18 of the 2-compartment validation population
(``tests/validation/test_fit_lung.py``) has two compartments of nearly the
same specific ventilation (volume 0.631 / 0.369, ventilation 0.631 / 0.369).
Printed, for recordings of 540 s at 50 Hz, 60 s and 180 s forcing:

* the Cramer-Rao bound of SD(ln ELV) and SD(ln Qp) at noise SD 0.0005
  (:func:`istlung.analysis.fit_lung.cramer_rao_bound`);
* the profile of ELV on noise-free recordings: ELV held ``delta`` off (in
  ln) and the other parameters refitted on the bound's model (every
  expiratory sample, weights 1 / 0.0005), the cost's rise against the
  ``0.5 (delta / CRLB)^2`` that the bound implies for a quadratic cost;
* the error of ``fit_lung`` (2 compartments) at noise SDs 0.0005 down to
  0.000005, two noise seeds each, against the bound at that noise.

    python benchmarks/crlb_singular_lung.py
"""

from __future__ import annotations

import importlib
import math

import numpy as np

import istlung

# the module (the package exports the function of the same name)
fl = importlib.import_module("istlung.analysis.fit_lung")

NOISE = 5e-4
SUBJECT = istlung.Subject(
    name="random subject 18", vd=0.19796258488514937, va=2.188702132157504,
    vt=0.732738806403476, ti=2.2392607956370343, rr=9.557405363029247,
    gamma=1.0977768026613093, shunt=0.0, cardiac_output=4.464546545924744,
    volume_fraction=(0.6307006143697389, 0.3692993856302611),
    tidal_fraction=(0.6312759230165161, 0.36872407698348386),
    perfusion_fraction=(0.710330755853813, 0.289669244146187))


def recordings(noise: float, seed: int) -> list:
    return [istlung.simulate(SUBJECT, istlung.Protocol(period=p, fs=50.0, noise_f=noise),
                             seed=[seed, k], truth=False) for k, p in enumerate((60.0, 180.0))]


def profile_rise(recs: list, k: int, delta: float) -> float:
    """Cost rise of the bound's model with fit coordinate k held delta off the truth."""
    model, x = fl._bound_model(recs, SUBJECT, NOISE)
    lo, hi = fl._bounds(model.n, model.data)
    free = np.arange(x.size) != k
    held = x.copy()
    held[k] += delta

    def fun(y):
        z = held.copy()
        z[free] = y
        return model.residual(z)

    c0 = 0.5 * float(np.sum(model.residual(x) ** 2))
    sol = fl._levenberg_marquardt(fun, held[free], lo[free], hi[free],
                                  fl._step_scale(x.size)[free], 80)
    return sol.cost - c0


def main() -> None:
    bound = fl.cramer_rao_bound(recordings(NOISE, 118), SUBJECT, NOISE)
    sd = {"ELV": bound["sd_log_elv"], "Qp": bound["sd_log_qp"]}
    print(f"CRLB at noise SD {NOISE:g}: SD(ln ELV) {sd['ELV']:.5f}, SD(ln Qp) {sd['Qp']:.5f}")
    clean = recordings(0.0, 118)
    print("\nprofile on noise-free recordings (cost rise; the bound's quadratic in brackets)")
    for name, k in (("ELV", 1), ("Qp", 2)):
        for delta in (0.0025, 0.01, 0.03, 0.08):
            rise = profile_rise(clean, k, delta)
            print(f"  ln {name} + {delta:<6g} rise {rise:9.3f}  "
                  f"({0.5 * (delta / sd[name]) ** 2:9.3f})")
    print("\nfit_lung error against the bound at the noise SD")
    for noise in (5e-4, 1.5e-4, 5e-5, 5e-6):
        for seed in (0, 1):
            fit = istlung.fit_lung(recordings(noise, 118 + 1000 * seed), compartments=2,
                                   ratios=False)
            e_elv = math.log(fit.elv_l / SUBJECT.va)
            e_qp = math.log(fit.qp_l_min / SUBJECT.qp)
            f = noise / NOISE
            print(f"  noise {noise:<8g} seed {seed}: ln ELV {e_elv:+.4f} "
                  f"({e_elv / (f * sd['ELV']):+6.1f} bounds), ln Qp {e_qp:+.4f} "
                  f"({e_qp / (f * sd['Qp']):+6.1f} bounds), selected N "
                  f"{fit.selected_compartments}")


if __name__ == "__main__":
    main()
