"""Wall time of the studies against one plain solve_ivp RK45 run of the model.

Every study is run as the command a user types (``istlung morris ...``,
``istlung reproduce ...``), each in a fresh process, so the times include the
interpreter start, the imports, the worker pool, the runs, the tables, the
figures and the report. The reference is one run of the plain solve_ivp RK45
(rtol 1e-6, atol 1e-9) model of ``tests/reference_model.py``, timed in this
script (median of runs taken before, between and after the studies, so that
all see the same machine load).

Measured (2 local workers unless ``--workers``):

* Morris with ``--trajectories`` (default 1000, i.e. 10,000 simulate-and-analyse
  runs), target <= 15 x RK45;
* Morris with 10 trajectories (100 runs): with the above, it splits the
  Morris time into a fixed cost and a cost per run (a straight line through
  the two points);
* ``reproduce --quick`` (about 200 runs), target <= 4 x RK45;
* ``reproduce`` at the paper's size, target <= 30 x RK45 (skipped by
  ``--quick``), with the time of each of its stages (``provenance.json``).

``--quick`` runs Morris with 100 trajectories and no full reproduce (about a
minute here). ``--repeats`` repeats each study (median).

``--bytecode`` compiles istlung's modules to bytecode before anything is timed,
as a package installed by pip has them; without it, an editable install under
``PYTHONDONTWRITEBYTECODE=1`` (as on the VM of README.md) compiles every istlung
module from source in each fresh process.

    python benchmarks/bench_studies.py [--quick] [--workers 2] [--repeats 1] [--bytecode]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

#: The ``istlung`` command run by a fresh interpreter: the console script's entry point
#: (no console script needed).
CLI = [sys.executable, "-c", "from istlung.cli import main; main()"]


def rk45_once() -> float:
    """Wall time [s] of one plain solve_ivp RK45 run of ``normal`` (540 s, 100 Hz)."""
    import istlung
    from reference_model import reference_simulate

    subject = istlung.load_subject("normal")
    t0 = time.perf_counter()
    reference_simulate(subject, method="RK45", rtol=1e-6, atol=1e-9)
    return time.perf_counter() - t0


def run_cli(args: list[str], folder: Path) -> tuple[float, float]:
    """Wall and CPU time [s] of one ``istlung`` command in a fresh process (output checked).

    The CPU time is user + system of the process and of its worker processes
    (all reaped by it): unlike the wall time, it hardly depends on what else
    runs on the machine.
    """
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(CLI + args, cwd=folder, capture_output=True, text=True,
                          env=dict(os.environ, COLUMNS="200"))
    dt = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"istlung {' '.join(args)} failed ({proc.returncode}):\n"
                         f"{proc.stdout}\n{proc.stderr}")
    return dt, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="Morris 100 trajectories, no full reproduce")
    ap.add_argument("--workers", type=int, default=2, help="local worker processes")
    ap.add_argument("--trajectories", type=int, default=None,
                    help="Morris trajectories (default 1000, --quick 100)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each study (median)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--bytecode", action="store_true",
                    help="compile istlung's modules to bytecode first, as an installed "
                         "package has them (an editable install run under "
                         "PYTHONDONTWRITEBYTECODE=1 compiles them from source in every "
                         "fresh process, about 0.2 s here)")
    args = ap.parse_args(argv)
    traj = args.trajectories or (100 if args.quick else 1000)
    w = ["--workers", str(args.workers)]
    studies = [
        (f"morris {traj} trajectories", ["morris", "--trajectories", str(traj)] + w,
         15.0 if traj == 1000 else None),  # the target is that of 1000 trajectories
        ("morris 10 trajectories", ["morris", "--trajectories", "10"] + w, None),
        ("reproduce --quick", ["reproduce", "--quick"] + w, 4.0),
    ]
    if not args.quick:
        studies.append(("reproduce", ["reproduce"] + w, 30.0))
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the start, "
          f"python {sys.version.split()[0]}", flush=True)
    ref = [rk45_once() for _ in range(2)]  # the first also imports and warms up
    ref = ref[1:]
    times: dict[str, list[float]] = {name: [] for name, _, _ in studies}
    cpu: dict[str, list[float]] = {name: [] for name, _, _ in studies}
    stages: dict = {}
    if args.bytecode:  # written beside the sources (__pycache__, ignored by git)
        import compileall

        import istlung
        compileall.compile_dir(Path(istlung.__file__).parent, quiet=1)
        print(f"bytecode compiled in {Path(istlung.__file__).parent}", flush=True)
    with tempfile.TemporaryDirectory(prefix="istlung-bench-studies-") as tmp:
        tmp = Path(tmp)
        # compiled kernels in the cache before anything is timed
        run_cli(["reproduce", "--quick", "--workers", "1", "--out", str(tmp / "warm")], tmp)
        for r in range(args.repeats):
            for k, (name, cmd, _) in enumerate(studies):
                out = tmp / f"s{k}-{r}"
                wall, used = run_cli(cmd + ["--out", str(out)], tmp)
                times[name].append(wall)
                cpu[name].append(used)
                if cmd[0] == "reproduce":
                    prov = json.loads((out / "provenance.json").read_text())
                    stages[name] = prov.get("timings_s", {})
                print(f"  {name:28s} {wall:7.2f} s wall, {used:7.2f} s CPU "
                      f"(load {os.getloadavg()[0]:.2f})", flush=True)
                ref.append(rk45_once())
    t_ref = statistics.median(ref)
    med = {name: statistics.median(v) for name, v in times.items()}
    med_cpu = {name: statistics.median(v) for name, v in cpu.items()}
    print(f"\none plain solve_ivp RK45 run (rtol 1e-6): {t_ref:.3f} s "
          f"(median of {len(ref)}: {min(ref):.3f}-{max(ref):.3f} s)")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}\n")
    print(f"| study ({args.workers} workers) | wall [s] | x RK45 | target | CPU [s] |")
    print("|---|---:|---:|---:|---:|")
    for name, _, target in studies:
        ratio = med[name] / t_ref
        tgt = f"<= {target:g}" if target else ""
        mark = "" if target is None else (" (met)" if ratio <= target else " (not met)")
        print(f"| {name} | {med[name]:.2f} | {ratio:.1f} | {tgt}{mark} | "
              f"{med_cpu[name]:.1f} |")
    print()
    for name, _, target in studies:
        if target is not None:
            print(f"{name:28s} {med[name]:7.2f} s = {med[name] / t_ref:5.1f} x RK45 "
                  f"(target <= {target:g})")
    big, small = med[studies[0][0]], med["morris 10 trajectories"]
    per_run = (big - small) / (10 * traj - 100)
    fixed = small - 100 * per_run
    print(f"\nMorris: fixed cost {fixed:.2f} s ({fixed / t_ref:.1f} x RK45), "
          f"{per_run * 1e3:.2f} ms wall per simulate-and-analyse run on {args.workers} "
          f"workers (line through 100 and {10 * traj} runs)")
    for name, st in stages.items():
        print(f"{name} stages [s]: " + ", ".join(f"{k} {v:.2f}" for k, v in st.items()))
    res = dict(rk45_s=t_ref, wall_s=med, cpu_s=med_cpu,
               ratio={k: v / t_ref for k, v in med.items()},
               morris_fixed_s=fixed, morris_per_run_ms=per_run * 1e3, stages=stages,
               workers=args.workers, trajectories=traj)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return res


if __name__ == "__main__":
    main()
