"""Atomic writes: JSON, figures and whole output directories."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from matplotlib.figure import Figure

from dynshape.errors import DynshapeError
from dynshape.output.files import AtomicOutputDir, save_figure, to_jsonable, write_json_atomic

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _snapshot(d):
    """Relative path -> bytes of every file under d (None when d does not exist)."""
    if not d.exists():
        return None
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_json_nan_inf_numpy(tmp_path):
    data = {"a": np.array([1.0, np.nan, np.inf]), "b": np.float64(-np.inf), "c": np.int64(3),
            "d": np.bool_(True), "e": [math.nan, 2.5], "f": {"g": (1, 2)}}
    path = write_json_atomic(tmp_path / "r.json", data)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text

    def strict(token):  # a strict parser: any NaN / Infinity token fails
        raise AssertionError(f"non-standard JSON token {token}")

    back = json.loads(text, parse_constant=strict)
    assert back == {"a": [1.0, None, None], "b": None, "c": 3, "d": True, "e": [None, 2.5],
                    "f": {"g": [1, 2]}}
    assert to_jsonable(np.zeros((2, 2))) == [[0.0, 0.0], [0.0, 0.0]]


def test_json_replaces_and_failure_keeps_old(tmp_path):
    path = tmp_path / "r.json"
    write_json_atomic(path, {"v": 1})
    write_json_atomic(path, {"v": 2})
    assert json.loads(path.read_text()) == {"v": 2}
    with pytest.raises(TypeError):
        write_json_atomic(path, {"v": object()})  # not serializable: fails before touching the file
    assert json.loads(path.read_text()) == {"v": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temp files left


def test_json_missing_directory(tmp_path):
    with pytest.raises(DynshapeError, match="does not exist"):
        write_json_atomic(tmp_path / "nope" / "r.json", {})


def test_published_file_permissions_follow_umask(tmp_path):
    path = write_json_atomic(tmp_path / "r.json", {})
    mask = os.umask(0)
    os.umask(mask)
    assert (path.stat().st_mode & 0o777) == (0o666 & ~mask)


def test_save_figure_png_and_close(tmp_path):
    fig = Figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    out = save_figure(fig, tmp_path / "f.png")
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]
    plt = pytest.importorskip("matplotlib.pyplot")
    pfig = plt.figure()
    num = pfig.number
    save_figure(pfig, tmp_path / "g.png")
    assert not plt.fignum_exists(num)  # pyplot's reference released


def test_atomic_dir_success_publishes_and_replaces(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "result.json").write_text("old")
    (out / "keep.txt").write_text("keep")
    with AtomicOutputDir(out) as tmp:
        assert tmp.parent == out.parent and tmp != out and not any(tmp.iterdir())
        (tmp / "result.json").write_text("new")
        (tmp / "figs").mkdir()
        (tmp / "figs" / "a.png").write_bytes(b"png")
        assert (out / "result.json").read_text() == "old"  # nothing published before the end
    assert (out / "result.json").read_text() == "new"
    assert (out / "keep.txt").read_text() == "keep"
    assert (out / "figs" / "a.png").read_bytes() == b"png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # temp dir removed


def test_atomic_dir_failure_leaves_everything(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "result.json").write_text('{"old": true}')
    before = _snapshot(out)
    with pytest.raises(RuntimeError, match="boom"):
        with AtomicOutputDir(out) as tmp:
            (tmp / "result.json").write_text("half written")
            (tmp / "a.png").write_bytes(b"x")
            raise RuntimeError("boom")
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_atomic_dir_failure_creates_nothing(tmp_path):
    out = tmp_path / "deep" / "er" / "run"
    with pytest.raises(KeyboardInterrupt):
        with AtomicOutputDir(out) as tmp:
            (tmp / "result.json").write_text("x")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []  # parents created for the temp dir are removed again
    with AtomicOutputDir(out) as tmp:
        (tmp / "result.json").write_text("x")
    assert (out / "result.json").read_text() == "x"


def test_atomic_dir_rejects_a_file(tmp_path):
    f = tmp_path / "run"
    f.write_text("a file")
    with pytest.raises(DynshapeError, match="not a directory"):
        with AtomicOutputDir(f):
            pass
    assert f.read_text() == "a file"
