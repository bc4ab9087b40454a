"""qvis.Client against a `qvis serve` the tests start: the archive's answers
over the binary endpoints, scenes and jobs, and the errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

import qvis
from conftest import REPO, SCENES, random_segments


@pytest.fixture(scope="module")
def five_trees(server):
    """The server's 5trees archive, opened in process, and segments in its bounds."""
    archive = server.archive("5trees")
    return archive, random_segments(archive.info["bounds"], 30_000, seed=2)


def test_scenes(server):
    scenes = {s["name"]: s for s in server.client.scenes()}
    assert set(scenes) == {"5trees", "ground_box"}
    assert scenes["5trees"]["state"] == "ready"
    assert scenes["5trees"]["archive"]["directions"] == 48
    assert server.client.scene("ground_box")["archive"]["triangles"] > 0


def test_answers_equal_the_archive(server, five_trees):
    archive, segments = five_trees
    client = server.client
    np.testing.assert_array_equal(client.occluded("5trees", segments), archive.occluded(segments))
    np.testing.assert_array_equal(
        client.visibility("5trees", segments), archive.visibility(segments)
    )
    np.testing.assert_array_equal(
        client.occluded("5trees", segments, variant="midpoint", tolerance=1.0),
        archive.occluded(segments, variant="midpoint", tolerance=1.0),
    )
    p0, p1 = segments[:, :3], segments[:, 3:]
    rays = {"org": p0, "dir": p1 - p0, "tfar": np.full(len(p0), np.inf, dtype=np.float32)}
    np.testing.assert_array_equal(client.occluded("5trees", **rays), archive.occluded(**rays))
    np.testing.assert_array_equal(client.visibility("5trees", **rays), archive.visibility(**rays))
    # Split over many requests, the answers are the same.
    np.testing.assert_array_equal(
        client.occluded("5trees", p0=p0, p1=p1, batch=7_000), archive.occluded(segments)
    )
    assert client.occluded("5trees", np.zeros((0, 6))).shape == (0,)


def test_exact_answers(server, five_trees):
    _, segments = five_trees
    exact = server.client.occluded("5trees", segments[:2_000], exact=True)
    approximate = server.client.occluded("5trees", segments[:2_000])
    assert exact.dtype == np.bool_ and 0 < exact.sum() < len(exact)
    assert (exact != approximate).mean() < 0.25


def test_pencils_equal_the_archive(server, five_trees):
    archive, _ = five_trees
    queries = json.loads((REPO / "proto" / "examples" / "pencils.json").read_text())
    assert server.client.pencils("5trees", queries) == archive.pencils(queries)
    for method in ("coarse", "snapped"):
        asked = [dict(q, method=method) for q in queries]
        assert server.client.pencils("5trees", asked) == archive.pencils(asked)
    exact = server.client.pencils("5trees", queries[:1], exact=True)
    assert 0 <= exact[0]["visibility"] <= 1


def test_errors(server):
    client = server.client
    with pytest.raises(ValueError, match="not finite"):
        client.occluded("5trees", [[0, 0, 0, 1, 1, np.nan]])  # refused by the server (400)
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        client.occluded("5trees", np.zeros((2, 5)))  # refused here
    with pytest.raises(qvis.ClientError) as missing:
        client.occluded("nowhere", np.zeros((1, 6)))
    assert (missing.value.status, missing.value.code) == (404, "not_found")
    with pytest.raises(qvis.ClientError) as unauthorized:
        qvis.Client(server.url).delete("ground_box")
    assert unauthorized.value.status == 401
    with pytest.raises(ValueError, match="unknown field"):
        client.submit_job("5trees", bogus=1)
    with pytest.raises(qvis.ClientError) as nobody:
        qvis.Client("http://127.0.0.1:9").scenes()
    assert nobody.value.status is None and nobody.value.code == "transport"


def test_upload_jobs_and_wait(server):
    client = server.client
    job = client.upload("uploaded_box", (SCENES / "closed_box.glb").read_bytes())
    assert client.wait(job, timeout=60)["state"] == "succeeded"
    scene = client.wait_scene("uploaded_box", timeout=60)
    assert scene["state"] == "ready" and scene["archive"]["triangles"] == 12
    through = np.array([[-2, 0.5, 0.5, 2, 0.5, 0.5], [-2, 1.5, 0, 2, 1.5, 0]], dtype=np.float32)
    assert client.occluded("uploaded_box", through).tolist() == [True, False]

    job = client.submit_job("uploaded_box", directions=3, resolution=32, slices=31)
    done = client.wait(job["id"], timeout=60)
    assert done["state"] == "succeeded" and done["directions_total"] == 27
    assert client.job(done)["id"] == job["id"]
    assert job["id"] in [j["id"] for j in client.jobs()]
    assert client.scene("uploaded_box")["archive"]["directions"] == 27
    with pytest.raises(TimeoutError):
        client.wait(client.submit_job("uploaded_box", directions=3), timeout=0)

    client.delete("uploaded_box")
    assert "uploaded_box" not in [s["name"] for s in client.scenes()]
