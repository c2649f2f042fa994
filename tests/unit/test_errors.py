"""The messages of bad input: fail() and the one line the command line prints."""

from __future__ import annotations

from istlung.errors import IstlungError, fail, one_line


def test_fail_builds_the_standard_message():
    err = fail("period", [60.0, -1.0], "allowed are positive numbers")
    assert isinstance(err, IstlungError)
    assert str(err) == "period = [60, -1] is invalid: allowed are positive numbers"


def test_one_line_collapses_whitespace():
    assert one_line(IstlungError("a\n  b\tc ")) == "a b c"


def test_one_line_names_an_os_error_and_its_file_when_asked():
    exc = FileNotFoundError(2, "No such file or directory", "x/run.csv")
    assert one_line(exc) == "[Errno 2] No such file or directory: 'x/run.csv'"
    assert one_line(exc, oserror="cannot read or write a file") == (
        "cannot read or write a file: No such file or directory (x/run.csv)")
    # an IstlungError keeps its own message even with oserror
    assert one_line(IstlungError("bad"), oserror="cannot write") == "bad"
