"""qvis.Archive: answers equal to `qvis query`'s on the same segments, every
input form agreeing, and the exceptions bad input and bad files get."""

from __future__ import annotations

import json
import subprocess
import threading
import time

import numpy as np
import pytest

import qvis
from conftest import REPO, random_segments


def cli_answers(qvis_bin, archive_path, segments, tmp_path, *flags) -> np.ndarray:
    """`qvis query ARCHIVE --segments FILE --out OUT FLAGS`: bools, or f32 with --interpolate."""
    records, out = tmp_path / "segments.bin", tmp_path / "answers.bin"
    segments.astype("<f4").tofile(records)
    command = [str(qvis_bin), "query", str(archive_path), "--segments", str(records)]
    subprocess.run([*command, "--out", str(out), *flags], check=True, capture_output=True)
    if "--interpolate" in flags:
        return np.fromfile(out, dtype="<f4")
    return np.fromfile(out, dtype=np.uint8).astype(bool)


@pytest.mark.parametrize(
    "flags, options",
    [
        ((), {}),
        (("--variant", "midpoint"), {"variant": "midpoint"}),
        (("--tolerance", "0.5"), {"tolerance": 0.5}),
    ],
)
def test_occluded_equals_the_cli(qvis_bin, archive_path, archive, segments, tmp_path, flags, options):
    expected = cli_answers(qvis_bin, archive_path, segments, tmp_path, *flags)
    answers = archive.occluded(segments, **options)
    assert answers.dtype == np.bool_ and answers.shape == (len(segments),)
    np.testing.assert_array_equal(answers, expected)
    assert 0 < answers.sum() < len(answers)


def test_visibility_equals_the_cli(qvis_bin, archive_path, archive, segments, tmp_path):
    expected = cli_answers(qvis_bin, archive_path, segments, tmp_path, "--interpolate")
    answers = archive.visibility(segments)
    assert answers.dtype == np.float32
    np.testing.assert_array_equal(answers, expected)
    assert ((answers > 0) & (answers < 1)).any()


def test_pencils_equal_the_cli(qvis_bin, archive_path, archive):
    queries = REPO / "proto" / "examples" / "pencils.json"
    printed = subprocess.run(
        [str(qvis_bin), "query", str(archive_path), "--pencils", str(queries)],
        check=True,
        capture_output=True,
    ).stdout
    expected = [entry["answer"] for entry in json.loads(printed)]
    answers = archive.pencils(json.loads(queries.read_text()))
    assert answers == expected
    assert 0 < answers[0]["visibility"] < 1 and "ci95" in answers[0]


def test_pencils_in_a_mode_are_refused_in_process(archive):
    queries = json.loads((REPO / "proto" / "examples" / "pencils.json").read_text())
    answers = archive.pencils([dict(queries[0], mode="certified"), queries[0]])
    assert "reference" in answers[0]["error"]
    assert 0 < answers[1]["visibility"] < 1


def test_coarse_pencils_equal_the_cli(qvis_bin, archive_path, archive):
    path = REPO / "proto" / "examples" / "pencils.json"
    printed = subprocess.run(
        [str(qvis_bin), "query", str(archive_path), "--pencils", str(path), "--method", "coarse"],
        check=True,
        capture_output=True,
    ).stdout
    expected = [entry["answer"] for entry in json.loads(printed)]
    queries = [dict(q, method="coarse") for q in json.loads(path.read_text())]
    answers = archive.pencils(queries)
    assert answers == expected
    assert all(0 <= a["coarse"]["confidence"] <= 1 for a in answers)


def test_every_form_gives_the_same_answers(archive, segments):
    expected = archive.occluded(segments)
    p0, p1 = segments[:, :3], segments[:, 3:]
    np.testing.assert_array_equal(archive.occluded(p0=p0, p1=p1), expected)
    # The ray form ends at org + tfar·dir, computed in f32 as the wire does.
    np.testing.assert_array_equal(archive.occluded(org=p0, dir=p1 - p0, tfar=1.0), expected)
    ones = np.ones(len(segments), dtype=np.float32)
    np.testing.assert_array_equal(
        archive.occluded(org=p0, dir=p1 - p0, tnear=0.0, tfar=ones), expected
    )
    # float64, lists and strided views are converted; answers do not change.
    np.testing.assert_array_equal(archive.occluded(segments.astype(np.float64)), expected)
    np.testing.assert_array_equal(archive.occluded(segments[:50].tolist()), expected[:50])
    np.testing.assert_array_equal(archive.occluded(segments[::3]), expected[::3])
    np.testing.assert_array_equal(archive.occluded(np.asfortranarray(segments)), expected)
    # Threads do not change answers.
    np.testing.assert_array_equal(archive.occluded(segments, threads=1), expected)


def test_infinite_rays_and_empty_batches(archive):
    lo, hi = np.array(archive.info["bounds"])
    up = archive.occluded(org=[[0, hi[1] + 1, 0]], dir=[[0, 1, 0]], tfar=np.inf)
    down = archive.occluded(org=[[0, hi[1] + 1, 0]], dir=[[0, -1, 0]], tfar=np.inf)
    assert list(up) == [False] and list(down) == [True]  # the ground blocks it
    assert archive.occluded(np.zeros((0, 6), dtype=np.float32)).shape == (0,)
    assert archive.visibility(p0=np.zeros((0, 3)), p1=np.zeros((0, 3))).shape == (0,)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"segments": np.zeros((4, 5))}, r"shape \(N, 6\), not \(4, 5\)"),
        ({"segments": np.zeros(6)}, r"shape \(N, 6\), not \(6,\)"),
        ({"segments": np.zeros((2, 6, 1))}, r"not \(2, 6, 1\)"),
        ({"segments": [[0, 0, 0, 1, 1, np.nan]]}, "segment 0: .* not finite"),
        ({"segments": [[0] * 6, [0, 0, np.inf, 1, 1, 1]]}, "segment 1: .* not finite"),
        ({"segments": [[1e30, 0, 0, 1, 1, 1]]}, "beyond"),
        ({"segments": [["a"] * 6]}, "could not convert"),
        ({"p0": np.zeros((3, 3)), "p1": np.zeros((2, 3))}, "same length"),
        ({"p0": np.zeros((3, 3))}, "give segments"),
        ({}, "give segments"),
        ({"segments": np.zeros((1, 6)), "p0": np.zeros((1, 3))}, "give segments"),
        ({"segments": np.zeros((1, 6)), "tfar": 1.0}, "give segments"),
        ({"org": np.zeros((2, 3)), "dir": np.ones((2, 3))}, "give segments"),
        ({"org": np.zeros((2, 3)), "dir": np.ones((2, 3)), "tfar": [1, 2, 3]}, r"tfar .* \(2,\)"),
        ({"org": np.zeros((1, 3)), "dir": np.zeros((1, 3)), "tfar": np.inf}, "needs a direction"),
        ({"segments": np.zeros((1, 6)), "variant": "fast"}, "variant must be"),
        ({"segments": np.zeros((1, 6)), "tolerance": -1.0}, "tolerance"),
        ({"segments": np.zeros((1, 6)), "tolerance": float("nan")}, "tolerance"),
        ({"segments": np.zeros((1, 6)), "threads": 10**6}, "threads: at most"),
    ],
)
def test_bad_input_is_a_value_error(archive, kwargs, message):
    with pytest.raises(ValueError, match=message):
        archive.occluded(**kwargs)
    with pytest.raises(ValueError, match=message):
        archive.visibility(**kwargs)


def test_large_batches_in_pieces(archive, segments):
    large = np.tile(segments, (20, 1))  # 400,000 rows: answered in pieces
    large[345_678, 4] = np.nan
    with pytest.raises(ValueError, match="^segment 345678: segment end point .* not finite"):
        archive.occluded(large)
    # Pieces are stitched back in order.
    expected = np.tile(archive.occluded(segments), 20)
    np.testing.assert_array_equal(archive.occluded(np.tile(segments, (20, 1))), expected)


def test_bad_pencils(archive):
    point = {"from": {"type": "point", "position": [0, 1, 0]},
             "to": {"type": "point", "position": [0, 9, 0]}}
    with pytest.raises(ValueError, match="unknown field `bogus`"):
        archive.pencils([{**point, "bogus": 1}])
    with pytest.raises(ValueError, match="missing field `type`"):
        archive.pencils([{**point, "from": {}}])
    with pytest.raises(TypeError):  # not JSON
        archive.pencils([{**point, "samples": object()}])
    disk = {"type": "disk", "centre": [0, 1, 0], "normal": [0, 1, 0], "radius": 0.0}
    (answer,) = archive.pencils([{**point, "from": disk, "samples": 64}])
    assert set(answer) == {"error"}


def test_missing_and_corrupt_files_are_archive_errors(archive_path, tmp_path):
    with pytest.raises(qvis.ArchiveError, match="No such file"):
        qvis.Archive(tmp_path / "missing.qvis")
    garbage = tmp_path / "garbage.qvis"
    garbage.write_bytes(b"not an archive" * 100)
    with pytest.raises(qvis.ArchiveError, match="corrupt"):
        qvis.Archive(garbage)
    data = archive_path.read_bytes()
    truncated = tmp_path / "truncated.qvis"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(qvis.ArchiveError):
        qvis.Archive(truncated)
    # A flipped byte in a section's data fails its checksum at open...
    corrupt = tmp_path / "flipped.qvis"
    for k in range(len(data) // 4, 3 * len(data) // 4, 4099):
        flipped = bytearray(data)
        flipped[k] ^= 0x01
        corrupt.write_bytes(bytes(flipped))
        try:
            lazy = qvis.Archive(corrupt, lazy=True)
        except qvis.ArchiveError:
            continue  # it broke the structure, which is validated even lazily
        try:
            qvis.Archive(corrupt)
        except qvis.ArchiveError as e:
            assert "checksum" in str(e)
            break
        # (a byte of padding between sections: no checksum covers it)
    else:
        pytest.fail("no byte flip left the structure valid")
    # ...or, opened lazily, when a query first needs that direction.
    segments = random_segments(lazy.info["bounds"], 5_000)
    with pytest.raises(qvis.ArchiveError, match="checksum"):
        lazy.occluded(segments)
    with pytest.raises(qvis.ArchiveError, match="checksum"):
        lazy.pencils([])


def test_info(archive, archive_path):
    info = archive.info
    assert info["path"] == str(archive_path) and archive.path == archive_path
    assert info["directions"] == 48 and info["direction_resolution"] == 4
    assert info["triangles"] == 25_882
    assert info["encoding"] == "runs" and info["slicing"] == "sampled"
    assert info["sizing"] == {"resolution": 64, "slices": 63}
    frames = info["frames"]
    assert frames["direction"].shape == (48, 3)
    np.testing.assert_allclose(np.linalg.norm(frames["direction"], axis=1), 1.0)
    assert frames["resolution"].shape == (48, 2) and frames["resolution"].max() == 64
    assert (frames["slices"] == 63).all()
    assert 0 < frames["bytes"].sum() < info["bytes"]
    assert "48 directions" in repr(archive)


def test_queries_release_the_gil(archive):
    """The main thread runs Python while another thread's query is answered."""
    segments = random_segments(archive.info["bounds"], 1_000_000, seed=3)
    window = {}

    def query():
        window["start"] = time.perf_counter()
        archive.occluded(segments, threads=1)
        window["end"] = time.perf_counter()

    worker = threading.Thread(target=query)
    ticks = []
    worker.start()
    while worker.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    worker.join()
    start, end = window["start"], window["end"]
    # Skip the conversion at the call's start; the answering holds no GIL.
    inside = [t for t in ticks if start + 0.3 * (end - start) < t < end]
    assert len(inside) >= 3, (end - start, len(ticks))
