"""qvis.build: the report, the progress callback, and its errors."""

from __future__ import annotations

import pytest

import qvis
from conftest import SCENES

SMALL = {"directions": 3, "resolution": 32, "slices": 31}


def test_report_and_progress(tmp_path):
    calls = []
    out = tmp_path / "box.qvis"
    report = qvis.build(
        SCENES / "closed_box.glb", out, progress=lambda d, t: calls.append((d, t)), **SMALL
    )
    assert report["path"] == str(out) and out.stat().st_size == report["bytes"]
    assert report["directions"] == 27 and report["triangles"] == 12
    assert report["seconds"] >= report["slicing_seconds"] >= 0
    assert calls[-1] == (27, 27) and [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert qvis.Archive(out).info["directions"] == 27


def test_plain_progress_line_without_tqdm(tmp_path, capsys, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_tqdm(name, *args, **kwargs):
        if name.startswith("tqdm"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tqdm)
    qvis.build(SCENES / "closed_box.glb", tmp_path / "box.qvis", **SMALL)
    assert "qvis build: 27/27 directions" in capsys.readouterr().err


def test_voxel_sizing_and_options(tmp_path):
    out = tmp_path / "box.qvis"
    qvis.build(
        SCENES / "closed_box.glb", out, directions=2, voxel=0.25, slicing="conservative",
        encoding="depth-tree", progress=False,
    )
    info = qvis.Archive(out).info
    assert info["sizing"] == {"voxel": 0.25}
    assert (info["slicing"], info["encoding"]) == ("conservative", "depth-tree")


@pytest.mark.parametrize(
    "options, message",
    [
        ({"slicing": "exact"}, "slicing must be"),
        ({"encoding": "zip"}, "encoding must be"),
        ({"voxel": -1.0}, "voxel size"),
        ({"voxel": 0.1, "resolution": 32}, "not both"),
        ({"directions": 0}, "invalid build parameters"),
    ],
)
def test_bad_parameters_are_value_errors(tmp_path, options, message):
    with pytest.raises(ValueError, match=message):
        qvis.build(SCENES / "closed_box.glb", tmp_path / "x.qvis", progress=False, **options)
    assert not (tmp_path / "x.qvis").exists()


def test_scene_errors(tmp_path):
    with pytest.raises(qvis.SceneError):
        qvis.build(tmp_path / "missing.glb", tmp_path / "x.qvis", progress=False)
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF but not really")
    with pytest.raises(qvis.SceneError):
        qvis.build(bad, tmp_path / "x.qvis", progress=False)


def test_an_exception_in_the_callback_stops_the_build(tmp_path):
    def stop(done, total):
        if done == 2:
            raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough"):
        qvis.build(SCENES / "closed_box.glb", tmp_path / "x.qvis", progress=stop, **SMALL)
    assert list(tmp_path.iterdir()) == []  # no archive, no temporary file left
