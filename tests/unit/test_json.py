"""The one conversion of results and metadata to JSON (istlung._json)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from istlung._json import differences, dumps, plain


def test_plain_turns_numpy_paths_tuples_and_keys_into_json_types():
    obj = {1: (np.float64(0.5), np.int64(3), np.bool_(True)), "p": Path("a") / "b.csv",
           "a": np.array([[1.0, 2.0]]), "s": "x", "n": None}
    out = plain(obj)
    assert out == {"1": [0.5, 3, True], "p": str(Path("a") / "b.csv"), "a": [[1.0, 2.0]],
                   "s": "x", "n": None}
    assert type(out["1"][0]) is float and type(out["1"][1]) is int
    assert type(out["1"][2]) is bool


def test_non_finite_floats_become_null_or_are_kept():
    obj = {"x": [float("nan"), np.float64("inf"), 1.0], "y": np.array([-np.inf])}
    assert plain(obj) == {"x": [None, None, 1.0], "y": [None]}
    kept = plain(obj, nonfinite="keep")
    assert math.isnan(kept["x"][0]) and kept["x"][1] == math.inf and kept["y"] == [-math.inf]


def test_dumps_is_strict_json():
    text = dumps({"vd_l": np.float64("nan"), "k": (1, 2)}, sort_keys=True)
    assert text == '{"k": [1, 2], "vd_l": null}'
    assert json.loads(text) == {"k": [1, 2], "vd_l": None}


def test_unknown_nonfinite_mode_is_refused():
    with pytest.raises(ValueError, match="nonfinite = 'drop' is invalid"):
        plain(1.0, nonfinite="drop")


class _Odd:
    def __repr__(self) -> str:
        return "Odd()"


def test_the_repr_modes_give_the_text_of_a_fingerprint():
    obj = {"nan": math.nan, "inf": -np.inf, "odd": _Odd(), "b": b"x", "np": np.float64(2.5),
           "a": np.array([1.0, np.nan]), "p": Path("a"), 5: (None, True)}
    out = plain(obj, nonfinite="repr", other="repr")
    assert out == {"nan": "nan", "inf": "-inf", "odd": "Odd()", "b": "b'x'", "np": 2.5,
                   "a": [1.0, "nan"], "p": "a", "5": [None, True]}
    assert json.loads(json.dumps(out, allow_nan=False)) == out  # strict JSON
    assert plain(obj)["odd"] is obj["odd"]  # kept by default
    with pytest.raises(ValueError, match="other = 'str' is invalid"):
        plain(1.0, other="str")


def test_differences_name_each_changed_key_path():
    old = {"runs": {"n": 4, "sha": "ab" * 32}, "gone": 1, "same": [1, 2]}
    new = {"runs": {"n": 5, "sha": "cd" * 32}, "new": "x", "same": [1, 2]}
    assert differences(old, new, ("in the folder", "in this run")) == [
        "runs.n = 4 in the folder, 5 in this run",
        "runs.sha = abababababab... in the folder, cdcdcdcdcdcd... in this run",  # cut
        "gone = 1 in the folder, absent in this run",
        "new absent in the folder, 'x' in this run"]
    assert differences(old, old) == []
    assert differences({"a": [1]}, {"a": [2]}) == ["a = [1] before, [2] after"]
