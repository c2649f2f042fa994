"""The one exception type istlung raises for bad input, and the marker of a failed task."""

from __future__ import annotations

from dataclasses import dataclass


class IstlungError(ValueError):
    """Invalid input: a parameter, a file or a request istlung cannot honour.

    The message names what is wrong, the offending value and what is allowed.
    The command-line interface prints it as a single line and exits with
    status 2.
    """


def fail(name: str, value: object, allowed: str) -> IstlungError:
    """Build the standard message ``name = value is invalid: allowed``."""
    return IstlungError(f"{name} = {_fmt(value)} is invalid: {allowed}")


#: Exit status of the command line for bad input.
EXIT_BAD_INPUT = 2


def one_line(exc: BaseException, *, oserror: str | None = None) -> str:
    """The message of ``exc`` on one line, as the command line prints it.

    Parameters
    ----------
    exc : BaseException
        The error; runs of whitespace in its message become one space.
    oserror : str, optional
        With it, an OSError that is not an :class:`IstlungError` reads
        ``<oserror>: <reason> (<file name>)``.

    Returns
    -------
    str
    """
    msg = " ".join(str(exc).split())
    if oserror is not None and isinstance(exc, OSError) and not isinstance(exc, IstlungError):
        msg = f"{oserror}: {exc.strerror or exc}"
        if getattr(exc, "filename", None):
            msg += f" ({exc.filename})"
    return msg


def described(exc: BaseException) -> str:
    """``"Type: message"`` of an exception, on one line (:func:`one_line`)."""
    return f"{type(exc).__name__}: {one_line(exc)}"


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return repr(value) if isinstance(value, str) else str(value)


class RunError(IstlungError):
    """The runner could not finish the runs (cluster unreachable or lost, workers dying).

    Unlike other :class:`IstlungError` cases the input may be fine; the runs already
    stored in a chunk store are kept, so the study can be continued with ``--resume``.
    """


@dataclass(frozen=True)
class Failure:
    """Marker of a failed task of :func:`~istlung.runner.run_tasks`.

    A task may return ``Failure("why")`` instead of raising; the runner also
    builds one for every task that raised :class:`IstlungError`.

    Parameters
    ----------
    message : str
        What went wrong (one line).
    kind : str
        Short category, e.g. ``"invalid"`` (rejected input) or ``"analysis"``.
    """

    message: str
    kind: str = "failed"

    def __bool__(self) -> bool:  # a failure is falsy, so ``if result:`` reads naturally
        return False
