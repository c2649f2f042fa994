"""How the studies place their runs: one warm pool per reproduction, slow runs spread."""

from __future__ import annotations

import pytest

from istlung.studies.investigation import spread_order


@pytest.mark.parametrize("slow", [
    [False] * 5 + [True] * 3 + [False] * 4,
    [True] * 4 + [False] * 30,
    [False] * 30 + [True] * 7,
    [True] * 3, [False] * 3, [], [True, False],
])
def test_spread_order_is_a_permutation_keeping_each_kind_in_order(slow):
    order = spread_order(slow)
    assert sorted(order) == list(range(len(slow)))
    heavy = [j for j in order if slow[j]]
    fast = [j for j in order if not slow[j]]
    assert heavy == sorted(heavy) and fast == sorted(fast)  # same tables: order kept
    if heavy and fast:
        assert slow[order[0]]  # expensive work starts first
        pos = [k for k, j in enumerate(order) if slow[j]]
        gaps = [b - a for a, b in zip(pos, pos[1:], strict=False)]
        even = (len(slow)) / len(heavy)
        assert all(abs(g - even) <= 1.0 for g in gaps), gaps  # evenly spaced, not bunched


_SIDE = {}


def side_noting_its_process(data):
    """reproduce's side work (pig data, Table 1), noting the process that ran it."""
    import os

    readings = _SIDE["work"](data)
    (data / "side.pid").write_text(str(os.getpid()))
    return readings


def test_reproduce_starts_one_pool_for_all_its_stages(tmp_path, monkeypatch):
    import os

    import pandas as pd

    from istlung.analysis import table1
    from istlung.datasets import make_example_dataset
    from istlung.runner import WorkerPool
    from istlung.studies import reproduce as rp

    _SIDE["work"] = rp._side_work
    monkeypatch.setattr(rp, "_side_work", side_noting_its_process)
    pools = []
    init = WorkerPool.__init__

    def recording_init(self, *a, **kw):
        init(self, *a, **kw)
        pools.append(self)

    monkeypatch.setattr(WorkerPool, "__init__", recording_init)
    res = rp.reproduce(tmp_path / "r", quick=True, n_workers=2, progress=False)
    assert len(pools) == 1 and pools[0].starts == 1  # one set of worker processes
    runner = [r.summary["runner"] for r in res.studies.values()]
    assert all(r["backend"] == "local" and r["n_workers"] == 2 for r in runner)
    assert all(r["chunks_computed"] > 0 for r in runner)
    # the pig data and the Table 1 readings were computed by a worker while the stages ran,
    # the same as here
    data = tmp_path / "r" / "compare-data"
    assert int((data / "side.pid").read_text()) != os.getpid()
    pd.testing.assert_frame_equal(res.table1, table1.investigate_table1())
    make_example_dataset(tmp_path / "here", seed=rp.EXAMPLE_SEED)
    for f in sorted((tmp_path / "here").rglob("*.*")):
        assert f.read_bytes() == (data / f.relative_to(tmp_path / "here")).read_bytes(), f
