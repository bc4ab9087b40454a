"""The example's image is the same through the archive and the client."""

from __future__ import annotations

import sys

import numpy as np

from conftest import REPO

sys.path.insert(0, str(REPO / "python" / "examples"))
from ambient_occlusion import ambient_occlusion  # noqa: E402


def test_ambient_occlusion_through_archive_and_client(server):
    archive = server.archive("5trees")
    bounds = archive.info["bounds"]
    local = ambient_occlusion(archive.occluded, bounds, size=24, samples=16)
    remote = ambient_occlusion(
        lambda **rays: server.client.occluded("5trees", **rays), bounds, size=24, samples=16
    )
    assert local.shape == (24, 24)
    np.testing.assert_array_equal(local, remote)
    # Open ground sees most of its sky; under the crowns it sees less.
    assert local.max() == 1.0 and local.min() < 0.8
