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


def test_reproduce_starts_one_pool_for_all_its_stages(tmp_path, monkeypatch):
    from istlung.runner import WorkerPool
    from istlung.studies import reproduce as rp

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
