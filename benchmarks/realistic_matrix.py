"""Every realistic case through the default analysis and the tidal method: a table.

Each case of ``tests/realistic/generator.py`` is analysed the way a user does
(``istlung.analyse(rec, period=P)`` with only the options a user must give,
and again with ``method="tidal"``; optionally the command line too) and
judged by ``tests/realistic/acceptance.py``: ``ok`` (within 3 % for the
default, 10 % for tidal, or a proper refusal where refusing is right),
``refused: message``, ``WRONG: ...`` or ``CRASH: ...``.

    python benchmarks/realistic_matrix.py [--cases a,b] [--fast] [--cli]
                                          [--routes default,tidal,model,cli]
                                          [--out matrix.csv] [--seed 0]

``--fast`` skips the long recordings; ``--cli`` adds the
``istlung analyze FILE --period P --json`` route (slower: writes and reads a
CSV per case); ``--routes`` picks routes freely (any other name is passed as
``method=``, judged at 3 % for ``model``, 10 % for ``tidal``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from realistic import acceptance as acc  # noqa: E402
from realistic.generator import CASES, SLOW_CASES, make_case  # noqa: E402


def _row(case, out: acc.Outcome) -> dict:
    ok, verdict = acc.judge(case, out)
    errs = acc.errors(out, case.truth)
    silent = acc.silent_problem(case, out)
    if out.status == "result":
        outcome = "ok" if ok else "WRONG"
    elif out.status == "refused":
        outcome = "refused" if ok else "WRONG(refused)"
    else:
        outcome = "CRASH"
    return dict(case=case.name, expect=case.expect, route=out.route, outcome=outcome,
                vd_err=100 * errs["vd_l"], elv_err=100 * errs["elv_l"],
                qp_err=100 * errs["qp_l_min"], quality=out.quality or "",
                n_warnings=len(out.warnings), silent=bool(silent),
                seconds=round(out.seconds, 2),
                message=(out.message if out.status != "result" else
                         " | ".join(out.warnings))[:160],
                verdict=verdict[:160])


def _fmt(x: float) -> str:
    return "" if x != x else f"{x:+.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", help="comma-separated case names (default: all)")
    ap.add_argument("--fast", action="store_true", help="skip the long recordings")
    ap.add_argument("--cli", action="store_true", help="also run the command line")
    ap.add_argument("--routes", default=None,
                    help="comma-separated routes: default, cli, or a method name")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="write the table as CSV")
    args = ap.parse_args(argv)
    names = args.cases.split(",") if args.cases else list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; known: {', '.join(CASES)}")
    if args.fast:
        names = [n for n in names if n not in SLOW_CASES]
    routes = (args.routes.split(",") if args.routes else
              ["default", "tidal"] + (["cli"] if args.cli else []))
    rows = []
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            case = make_case(name, seed=args.seed)
            for route in routes:
                if route == "cli":
                    out = acc.run_cli(case, acc.write_case(case, Path(tmp)))
                else:
                    out = acc.run_api(case, None if route == "default" else route)
                rows.append(_row(case, out))
    import pandas as pd

    table = pd.DataFrame(rows)
    show = table.drop(columns=["verdict", "silent"]).copy()
    for c in ("vd_err", "elv_err", "qp_err"):
        show[c] = show[c].map(_fmt)
    with pd.option_context("display.max_rows", None, "display.max_colwidth", 70,
                           "display.width", 250):
        print(show.to_string(index=False))
    n_bad = int((~table["outcome"].isin(["ok", "refused"])).sum())
    n_silent = int(table["silent"].sum())
    print(f"\n{len(table)} runs, {len(table) - n_bad} acceptable, {n_bad} not; "
          f"{n_silent} silent wrong answers (exit 0, error > 25 %, not flagged unreliable); "
          f"{time.perf_counter() - t_start:.1f} s")
    if args.out:
        table.to_csv(args.out, index=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
