"""Result files (editwm_env.io): standard JSON with null for non-finite numbers, written atomically, read back
with errors that name the file; and the readers of those files take null where NaN was."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from editwm_env.io import JSONFileError, dumps, finite_json, read_json, write_json


def strict_loads(text: str):
    """json.loads that refuses the NaN / Infinity tokens (as jq and other strict readers do)."""
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_nan_row_is_standard_json_with_null(tmp_path):
    row = {"EPDMS": 0.9, "collision_time": float("nan"), "min_ttc": float("inf"), "neg": -math.inf,
           "np32": np.float32("nan"), "np64": np.float64(0.25), "nested": [{"x": (1.0, float("nan"))}], "ok": True}
    path = write_json(tmp_path / "rows.json", [row], indent=1, default=float)
    [back] = strict_loads(path.read_text())
    assert back == {"EPDMS": 0.9, "collision_time": None, "min_ttc": None, "neg": None, "np32": None, "np64": 0.25,
                    "nested": [{"x": [1.0, None]}], "ok": True}
    assert read_json(path) == [back]
    assert finite_json(row)["collision_time"] is None and math.isnan(row["collision_time"])  # input untouched


def test_finite_files_are_byte_identical_to_json_dumps(tmp_path):
    plain = {"b": [1, 2.5, "x", None, {"k": np.float64(1) / 3}], "a": {"z": -0.0}}
    numpy = {**plain, "c": np.float32(0.1)}  # for encoders with a ``default``
    for obj, kw, newline in ((plain, {"indent": 1, "sort_keys": True}, True), (numpy, {"indent": 2, "default": str},
                              False), (numpy, {"indent": 1, "default": float}, False), (plain, {}, False)):
        path = write_json(tmp_path / "f.json", obj, newline=newline, **{"indent": None, **kw})
        assert path.read_text() == json.dumps(obj, **{"indent": None, **kw}) + ("\n" if newline else "")


def test_write_is_atomic_and_leaves_no_temporary(tmp_path):
    path = write_json(tmp_path / "sub" / "r.json", {"v": 1})  # parents created
    with pytest.raises(TypeError):
        write_json(path, {"v": object()})  # not JSON: the old file stays, no temporary is left behind
    assert read_json(path) == {"v": 1}
    assert sorted(p.name for p in path.parent.iterdir()) == ["r.json"]
    with pytest.raises(ValueError):
        dumps({"v": object()}, default=lambda o: float("nan"))  # allow_nan=False also guards what ``default`` returns
    assert oct(path.stat().st_mode & 0o777) == "0o644"


def test_torn_or_missing_file_names_the_file(tmp_path):
    torn = tmp_path / "episodes.json"
    torn.write_text('[{"EPDMS": 0.9}, {"EP')
    with pytest.raises(JSONFileError, match="episodes.json is not valid JSON"):
        read_json(torn)
    with pytest.raises(JSONFileError, match="nowhere.json"):
        read_json(tmp_path / "nowhere.json")
    old = tmp_path / "old.json"
    old.write_text('{"collision_time": NaN}')  # files written before null: still read
    assert math.isnan(read_json(old)["collision_time"])

