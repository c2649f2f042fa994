"""A small SYNTHETIC group-comparison dataset: five virtual pigs, control and injured.

Nothing here is measured data. Every recording is produced by
:func:`istlung.simulate` with bedside-like artefacts, so that
``istlung compare`` can be tried at once and tested. The numbers are chosen
to be plausible for 28 kg pigs ventilated at 10 mL/kg (the paper's animal
protocol: 28 ± 2 kg, PEEP 5 cmH2O, tidal volume 10 mL/kg); they are **not**
the paper's animals and do not reproduce its Fig. 3c-d values.

Animals (one generator per animal, ``default_rng([seed, i])``)
---------------------------------------------------------------
* body mass ``M = 28 + 2 e`` kg (``e`` standard normal truncated at ±2);
  ``s = M / 28``. Body compartments: the standard 70 kg man of docs/model.md
  §5 with blood and tissue volumes scaled by ``M / 70``.
* ventilator settings (same in both states): ``vt = 10 mL/kg * M``,
  ``rr = 20 /min``, ``ti = 1.0 s`` (I:E 1:2).
* each animal's own multipliers ``(1 + c e)`` on the sizes below, shared by
  both states, so the two groups are the same animals (a paired design).

Control (near-homogeneous lung): ``vd = 0.12 s`` L (airway + apparatus),
``va = 0.75 s`` L (about 27 mL/kg at PEEP 5), ``gamma = 3 /s`` (expiratory
time constant 0.33 s), ``cardiac_output = 3.0 s`` L/min, shunt 5 % of it;
two compartments with a mild mismatch (tidal 0.5/0.5, volume 0.47/0.53,
perfusion 0.52/0.48, each jittered by 5 % and renormalised).

Injured (saline-lavage-like): the same animal with a smaller aerated volume
(``va`` x 0.6), stiffer lung (``gamma = 4 /s``), shunt 30 % of cardiac output
and three compartments with uneven ventilation and volume (tidal 0.45 / 0.35
/ 0.20, volume 0.15 / 0.35 / 0.50, perfusion 0.30 / 0.40 / 0.30, each
jittered by 10 % and renormalised).

Recordings
----------
Forcing periods 60 s and 180 s, 550 s long (the 540 s protocol plus 10 s so
that a delay correction can trim the end), sampled at 50 Hz; artefacts:
N2O noise SD 0.0005 (fraction), flow noise SD 0.003 L/s, tidal-volume CV 3 %,
analyser transport delay 0.30 s (listed in the manifest's ``delay_s``
column as a calibrated value). Signals are rounded (time 1 ms, flow 0.1 mL/s,
volume 0.1 mL, N2O 1e-5) and stored as Parquet (zstd) to keep the dataset
small.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from istlung.io.metadata import _plain
from istlung.io.parquetfile import META_KEY
from istlung.model import simulate
from istlung.parameters import Body, Protocol, Subject, standard_body
from istlung.recording import COLUMNS

GROUPS = ("control", "injured")
PERIODS = (60.0, 180.0)
MASS_KG = 28.0
MASS_SD_KG = 2.0

#: Protocol of the synthetic recordings.
PROTOCOL = dict(duration=550.0, fs=50.0, noise_f=0.0005, noise_flow=0.003, vt_cv=0.03,
                delay=0.3)

#: Rounding of the stored signals (decimals).
DECIMALS = dict(time_s=3, flow_l_s=4, volume_l=4, fn2o=5)


def _trunc(rng: np.random.Generator, size=None) -> np.ndarray:
    e = np.atleast_1d(rng.standard_normal(size or 1))
    while np.any(np.abs(e) > 2):
        bad = np.abs(e) > 2
        e[bad] = rng.standard_normal(int(bad.sum()))
    return e if size else e[0]


def _frac(base, cv: float, rng) -> tuple[float, ...]:
    f = np.asarray(base, dtype=float) * (1.0 + cv * _trunc(rng, len(base)))
    return tuple(float(v) for v in f / f.sum())


def animal(i: int, seed: int) -> dict:
    """Subject parameters of animal ``i`` in both states (see module notes).

    Returns
    -------
    dict
        ``mass_kg`` and, per group, the Subject keyword arguments (``body`` as
        a dict).
    """
    rng = np.random.default_rng([int(seed), int(i)])
    mass = MASS_KG + MASS_SD_KG * float(_trunc(rng))
    s = mass / MASS_KG
    own = 1.0 + np.array([0.05, 0.08, 0.10, 0.10, 0.20]) * _trunc(rng, 5)
    b = standard_body()
    scale = mass / 70.0
    body = dict(names=list(b.names), blood_volume=[v * scale for v in b.blood_volume],
                tissue_volume=[v * scale for v in b.tissue_volume],
                partition=list(b.partition), flow_fraction=list(b.flow_fraction),
                source=f"standard 70 kg man scaled to {mass:.1f} kg (synthetic)")
    vd = 0.12 * s * own[0]
    va = 0.75 * s * own[1]
    co = 3.0 * s * own[3]
    common = dict(vd=vd, vt=0.010 * mass, ti=1.0, rr=20.0, body=body)
    control = dict(common, va=va, gamma=3.0 * own[2], cardiac_output=co,
                   shunt=0.05 * co * own[4],
                   tidal_fraction=_frac((0.5, 0.5), 0.05, rng),
                   volume_fraction=_frac((0.47, 0.53), 0.05, rng),
                   perfusion_fraction=_frac((0.52, 0.48), 0.05, rng),
                   name=f"pig{i + 1}-control")
    injured = dict(common, va=0.6 * va * (1.0 + 0.08 * float(_trunc(rng))),
                   gamma=4.0 * own[2], cardiac_output=co * (1.0 + 0.05 * float(_trunc(rng))),
                   shunt=0.30 * co * (1.0 + 0.15 * float(_trunc(rng))),
                   tidal_fraction=_frac((0.45, 0.35, 0.20), 0.10, rng),
                   volume_fraction=_frac((0.15, 0.35, 0.50), 0.10, rng),
                   perfusion_fraction=_frac((0.30, 0.40, 0.30), 0.10, rng),
                   name=f"pig{i + 1}-injured")
    return {"mass_kg": mass, "control": control, "injured": injured}


def write_compact_parquet(rec, path: Path) -> None:
    """Write a Recording as rounded, zstd-compressed Parquet readable by read_recording."""
    cols = {c: np.round(np.asarray(getattr(rec, c), dtype=float), DECIMALS[c]) for c in COLUMNS}
    table = pa.table(cols).replace_schema_metadata({META_KEY: json.dumps(_plain(rec.meta))})
    pq.write_table(table, path, compression="zstd", compression_level=9,
                   use_dictionary=["flow_l_s", "volume_l", "fn2o"],
                   use_byte_stream_split=["time_s"])


def make_example_dataset(folder, seed: int = 2024, n_animals: int = 5) -> pd.DataFrame:
    """Simulate the synthetic dataset into ``folder`` (``data/``, ``manifest.csv``, ``truth.csv``).

    Parameters
    ----------
    folder : path-like
        Target folder (created; existing files of the same names are replaced).
    seed : int
        Seed of the animals and of the artefacts.
    n_animals : int
        Number of animals (each recorded in both states at both periods).

    Returns
    -------
    DataFrame
        The manifest (``subject, group, period, path, delay_s``).
    """
    folder = Path(folder)
    (folder / "data").mkdir(parents=True, exist_ok=True)
    rows, truth = [], []
    for i in range(n_animals):
        a = animal(i, seed)
        for gi, g in enumerate(GROUPS):
            p = dict(a[g])
            body = Body(**p.pop("body"))
            subj = Subject(**p, body=body)
            for k, period in enumerate(PERIODS):
                proto = Protocol(period=period, **PROTOCOL)
                rec = simulate(subj, proto, seed=[int(seed), i, gi, k], truth=False)
                rec.meta.update(synthetic=True, group=g, animal=f"pig{i + 1}",
                                mass_kg=round(a["mass_kg"], 2),
                                note="SYNTHETIC recording made by istlung.simulate; "
                                     "not measured data")
                rel = f"data/pig{i + 1}_{g}_{period:g}s.parquet"
                write_compact_parquet(rec, folder / rel)
                rows.append(dict(subject=f"pig{i + 1}", group=g, period=int(period), path=rel,
                                 delay_s=PROTOCOL["delay"]))
            truth.append(dict(subject=f"pig{i + 1}", group=g, mass_kg=a["mass_kg"],
                              vd=subj.vd, va=subj.va, vt=subj.vt, ti=subj.ti, rr=subj.rr,
                              gamma=subj.gamma, shunt=subj.shunt,
                              cardiac_output=subj.cardiac_output, qp=subj.qp,
                              periodic_eev=subj.periodic_eev,
                              tidal_fraction=" ".join(f"{v:.4f}" for v in subj.tidal_fraction),
                              volume_fraction=" ".join(f"{v:.4f}"
                                                       for v in subj.volume_fraction),
                              perfusion_fraction=" ".join(f"{v:.4f}"
                                                          for v in subj.perfusion_fraction)))
    manifest = pd.DataFrame(rows)
    manifest.to_csv(folder / "manifest.csv", index=False)
    pd.DataFrame(truth).to_csv(folder / "truth.csv", index=False, float_format="%.5g")
    return manifest
