"""Atomic writes (bayes_bw._io): every file the toolkit writes goes through here."""

import os

import pytest

from bayes_bw._io import atomic_path, write_text_atomic


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="interrupted"), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_written_file_has_the_usual_mode_not_mkstemps_0600(tmp_path):
    umask = os.umask(0o022)
    try:
        path = write_text_atomic(tmp_path / "sub" / "a.txt", "x\n")
    finally:
        os.umask(umask)
    assert path.read_text() == "x\n"
    assert (path.stat().st_mode & 0o777) == 0o644


def test_dumps_json_writes_null_for_non_finite_values():
    import json

    import numpy as np

    from bayes_bw._io import dumps_json

    obj = {"a": float("nan"), "b": [np.inf, np.float32(1.5), -np.inf], "c": np.array([1.0, np.nan]),
           "d": (np.int64(3), np.bool_(True)), "e": {"f": np.float64("nan")}, "g": "NaN"}
    text = dumps_json(obj)
    assert text == ('{"a": null, "b": [null, 1.5, null], "c": [1.0, null], "d": [3, true], "e": {"f": null}, '
                    '"g": "NaN"}')
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in JSON"))["c"] == [1.0, None]
