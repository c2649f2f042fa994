"""Run the analysis on a case the way a user does, and judge the outcome.

Three routes, each what a user types:

* ``"default"``: ``istlung.analyse(rec, period=P, **user_options)``;
* ``"tidal"``: the same with ``method="tidal"``;
* ``"cli"``: ``istlung analyze FILE --period P --json`` (plus flags for the
  user options) on the recording written with ``Recording.to_csv``.

Tolerances (relative error of each of VD, ELV, Qp against the truth):

* :data:`TOL_MODEL` = 3 % for the default analysis (model-based): the
  model-based fit drives the model with the recorded flow, so on noise-free
  recordings (parametric or realistic waveforms alike) it recovers the truth
  to about 0.1 %; 3 % leaves room for noise, low sampling and the imperfect
  correction of analyser and flowmeter artefacts.
* :data:`TOL_TIDAL` = 10 % for ``method="tidal"``: the balloon-on-a-straw
  equations ignore deadspace mixing and recirculation detail and are 3-5 %
  off on clean recordings of the normal subject; 10 % leaves room for noise
  and artefact correction on top of that bias.
* :data:`SILENT_LIMIT` = 25 %: above it an answer is wrong for any clinical
  purpose, so exit 0 with such an error is only acceptable when the result
  itself says ``quality == "unreliable"``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import istlung
from istlung.errors import IstlungError

TOL_MODEL = 0.03
TOL_TIDAL = 0.10
SILENT_LIMIT = 0.25
#: Random stacks of artefacts (``tests/validation/test_realistic_combinations.py``),
#: default route: the bound asked of the independent recordings.
TOL_COMBINATION = 0.12
KEYS = ("vd_l", "elv_l", "qp_l_min")
ROUTES = ("default", "tidal", "cli")


@dataclass
class Outcome:
    """What one route returned.

    Attributes
    ----------
    route : str
        ``"default"``, ``"tidal"`` or ``"cli"``.
    status : {"result", "refused", "crash"}
        A result (exit 0), an :class:`IstlungError` / exit 2, or anything else
        (another exception, a traceback, another exit code).
    values : dict
        ``vd_l``, ``elv_l``, ``qp_l_min`` of a result (None entries if absent).
    method, quality : str or None
        As the result reports them (quality None when the key does not exist).
    warnings : list of str
    message : str
        The refusal or crash message.
    seconds : float
        Wall time of the route.
    """

    route: str
    status: str
    values: dict = field(default_factory=dict)
    method: str | None = None
    quality: str | None = None
    warnings: list = field(default_factory=list)
    message: str = ""
    seconds: float = 0.0


def _result_outcome(route: str, d: dict) -> Outcome:
    return Outcome(route=route, status="result", values={k: d.get(k) for k in KEYS},
                   method=d.get("method"), quality=d.get("quality"),
                   warnings=list(d.get("warnings") or []))


def run_api(case, method: str | None = None) -> Outcome:
    """``istlung.analyse`` on ``case.recording`` with the user options (and ``method``)."""
    import time

    route = "default" if method is None else method
    kw = dict(case.user_options)
    if method is not None:
        kw["method"] = method
    t0 = time.perf_counter()
    try:
        res = istlung.analyse(case.recording, period=case.period, **kw)
    except IstlungError as exc:
        return Outcome(route, "refused", message=str(exc), seconds=time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a crash is an outcome to report
        return Outcome(route, "crash", message=f"{type(exc).__name__}: {exc}",
                       seconds=time.perf_counter() - t0)
    out = _result_outcome(route, res.to_dict())
    q = getattr(res, "quality", None)
    if q is not None:
        out.quality = q
    out.seconds = time.perf_counter() - t0
    return out


def cli_flags(user_options: dict) -> list[str]:
    """Command-line flags for the user options (``flow_unit`` -> ``--flow-unit``)."""
    flags: list[str] = []
    for k, v in user_options.items():
        flags += ["--" + k.replace("_", "-"), str(v)]
    return flags


def run_cli(case, path: Path, extra: list[str] | None = None) -> Outcome:
    """``istlung analyze FILE --period P --json`` through ``typer.testing.CliRunner``.

    ``path`` must hold the recording already (see :func:`write_case`).
    """
    import time

    from typer.testing import CliRunner

    from istlung.cli import app

    args = ["analyze", str(path), "--period", f"{case.period:g}", "--json",
            *cli_flags(case.user_options), *(extra or [])]
    t0 = time.perf_counter()
    r = CliRunner().invoke(app, args)
    dt = time.perf_counter() - t0
    err = r.stderr.strip()
    if r.exit_code == 0:
        try:
            d = json.loads(r.stdout)
        except ValueError:
            return Outcome("cli", "crash", message=f"exit 0 without JSON: {r.stdout[:200]!r}",
                           seconds=dt)
        out = _result_outcome("cli", d)
        out.seconds = dt
        return out
    if r.exit_code == 2 and err.startswith("error:") and "Traceback" not in r.output:
        return Outcome("cli", "refused", message=err, seconds=dt)
    detail = err or repr(r.exception)
    return Outcome("cli", "crash", message=f"exit {r.exit_code}: {detail[-300:]}", seconds=dt)


def write_case(case, folder: Path) -> Path:
    """Write ``case.recording`` as an istlung CSV (the file's labels, possibly lying)."""
    path = Path(folder) / f"{case.name}.csv"
    if not path.exists():
        case.recording.to_csv(path)
    return path


def errors(outcome: Outcome, truth: dict) -> dict:
    """Relative error of each quantity (NaN where the value is missing or not finite)."""
    out = {}
    for k in KEYS:
        v = outcome.values.get(k)
        ok = isinstance(v, (int, float)) and math.isfinite(v)
        out[k] = (float(v) - truth[k]) / truth[k] if ok else math.nan
    return out


def worst(errs: dict) -> float:
    """Largest absolute error, infinite if any value is missing."""
    vals = [abs(e) for e in errs.values()]
    return math.inf if any(math.isnan(e) for e in vals) else max(vals)


def tolerance(route: str) -> float:
    """Tolerance of a route: 10 % for the classic methods, else 3 %.

    The default and the command line are judged as model-based (3 %): that is
    what a user gets without choosing a method; a stack of artefacts
    (``"combination"``) at :data:`TOL_COMBINATION`.
    """
    if route == "combination":
        return TOL_COMBINATION
    return TOL_TIDAL if route in ("tidal", "sinusoid") else TOL_MODEL


def _names(message: str, word: str) -> bool:
    """``word`` occurs in ``message`` at the start of a word (case-insensitive).

    ``"unit"`` matches "units", ``"ms"`` matches "ms" or "msec" but not "problems".
    """
    return re.search(r"(?<![A-Za-z])" + re.escape(word), message, re.IGNORECASE) is not None


def refusal_problem(case, outcome: Outcome) -> str | None:
    """Why a refusal is not a good one (None if it is): one line, naming the fix."""
    msg = outcome.message.strip()
    if not msg or "\n" in msg:
        return f"the refusal is not one line: {msg!r}"
    if case.fix_words and not any(_names(msg, w) for w in case.fix_words):
        return (f"the refusal does not name the fix (expected one of {case.fix_words}): "
                f"{msg!r}")
    return None


def judge(case, outcome: Outcome) -> tuple[bool, str]:
    """Is the outcome acceptable for the case? Returns (ok, verdict text).

    Rules (module notes give the tolerances):

    * a crash is never acceptable;
    * a refusal is acceptable when the case expects ``"refuse"`` or
      ``"recover-or-refuse"`` and the message is one line naming the fix;
    * a result is acceptable for ``"recover"`` and ``"recover-or-refuse"``
      when every quantity is within the route's tolerance; for ``"refuse"``
      only when it is flagged ``quality == "unreliable"``.
    """
    if outcome.status == "crash":
        return False, f"CRASH: {outcome.message}"
    if outcome.status == "refused":
        if case.expect == "recover":
            return False, f"WRONG: refused a recoverable recording: {outcome.message}"
        problem = refusal_problem(case, outcome)
        if problem:
            return False, f"WRONG: {problem}"
        return True, f"refused: {outcome.message}"
    errs = errors(outcome, case.truth)
    w = worst(errs)
    text = ", ".join(f"{k} {100 * e:+.1f} %" for k, e in errs.items())
    if case.expect == "refuse":
        if outcome.quality == "unreliable":
            return True, f"ok (flagged unreliable): {text}"
        return False, f"WRONG: must refuse, returned {text} (quality {outcome.quality})"
    tol = tolerance(outcome.route)
    if w <= tol:
        return True, f"ok: {text}"
    return False, f"WRONG: beyond {100 * tol:g} %: {text} (quality {outcome.quality})"


def silent_problem(case, outcome: Outcome) -> str | None:
    """An exit-0 result with an error over :data:`SILENT_LIMIT` not flagged unreliable."""
    if outcome.status != "result":
        return None
    errs = errors(outcome, case.truth)
    if worst(errs) > SILENT_LIMIT and outcome.quality != "unreliable":
        text = ", ".join(f"{k} {100 * e:+.1f} %" for k, e in errs.items())
        return (f"{outcome.route}: exit 0 with an error over {100 * SILENT_LIMIT:g} % "
                f"({text}), quality {outcome.quality!r}")
    return None
