"""The same call gives the same bits whether its kernels were compiled afresh or cached.

A study resumed in another process, or run on workers that load the kernel cache
while the parent compiled it, must reproduce its tables bit for bit. Fast-math flags
(even ``contract``, which fuses ``a * b + c``) let LLVM generate different code for a
fresh compile than for the one stored in the cache, and the last bits then differ
between processes; this test runs the same script twice on an empty Numba cache
folder (the first run compiles every kernel, the second loads them) and compares.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = """
import sys
import numpy as np
import istlung
s = istlung.load_subject("emphysema")
rec = istlung.simulate(s, istlung.Protocol(period=60.0, duration=240.0))
plain = dict(delay=0, response_time=0, flow_correction="none")
values = [rec.fn2o, rec.flow_l_s]
for method, opts in (("tidal", plain), ("sinusoid", plain), ("model", plain),
                     ("tidal", {})):
    r = istlung.analyse(rec, method=method, **opts)
    values.append(np.array([r.vd, r.elv, r.qp]))
np.save(sys.argv[1], np.concatenate(values))
"""


@pytest.mark.slow
def test_fresh_and_cached_kernels_give_the_same_bits(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache"),
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[2] / "src"),
                                          os.environ.get("PYTHONPATH", "")])}
    out = []
    for name in ("fresh", "cached"):
        path = tmp_path / f"{name}.npy"
        subprocess.run([sys.executable, "-c", SCRIPT, str(path)], env=env, check=True,
                       timeout=900)
        out.append(np.load(path))
    assert any((tmp_path / "numba-cache").rglob("*.nbc"))  # the second run had a cache
    fresh, cached = out
    assert fresh.shape == cached.shape
    differ = np.flatnonzero(fresh != cached)
    # bit for bit: no tolerance, any difference is a determinism bug
    assert differ.size == 0, (f"{differ.size} values differ, first at {differ[:5]}, "
                              f"largest {np.max(np.abs(fresh - cached)):.3g}")
