"""Shared fixtures: a small archive of a sample scene, random segments in its
bounds, the `qvis` binary (for the CLI's answers and `qvis serve`), and a
server over temporary copies of sample scenes.

The binary is `$QVIS_BIN`, else `target/release/qvis` (what `cargo test
--release` builds). Without it the tests that need it skip, and fail when
`CI` is set.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

import qvis

REPO = Path(__file__).resolve().parents[2]
SCENES = REPO / "scenes"
TOKEN = "python-tests"
# Builds here use 4 × 4 cells per cube face (48 directions): fractions of a second.
DIRECTIONS = 4


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() not in ("", "0", "false")


def require(what: str) -> None:
    """Skip for lack of `what`, or fail in CI, where nothing may be skipped."""
    if in_ci():
        pytest.fail(f"{what} is missing (CI runs every test)")
    pytest.skip(f"{what} is missing")


@pytest.fixture(scope="session")
def qvis_bin() -> Path:
    path = Path(os.environ.get("QVIS_BIN", REPO / "target" / "release" / "qvis"))
    if not path.is_file():
        require(f"the qvis binary ({path}; `cargo build --release`)")
    return path


@pytest.fixture(scope="session")
def archive_path(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("archives") / "5trees.qvis"
    qvis.build(
        SCENES / "5trees.glb", out, directions=DIRECTIONS, resolution=64, slices=63, progress=False
    )
    return out


@pytest.fixture(scope="session")
def archive(archive_path) -> qvis.Archive:
    return qvis.Archive(archive_path)


def random_segments(bounds, n: int, seed: int = 1) -> np.ndarray:
    """`n` segments with both ends uniform in `bounds` enlarged by 10%, float32 (N, 6)."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    pad = 0.1 * (hi - lo)
    rng = np.random.default_rng(seed)
    ends = rng.uniform(np.tile(lo - pad, 2), np.tile(hi + pad, 2), size=(n, 6))
    return ends.astype(np.float32)


@pytest.fixture(scope="session")
def segments(archive) -> np.ndarray:
    return random_segments(archive.info["bounds"], 20_000)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A `qvis serve` process over temporary folders, with a token."""

    def __init__(self, binary: Path, root: Path, scenes: list[str]) -> None:
        self.scenes = root / "scenes"
        self.archives = root / "archives"
        self.scenes.mkdir()
        self.archives.mkdir()
        for name in scenes:
            shutil.copy(SCENES / f"{name}.glb", self.scenes)
        port = free_port()
        self.url = f"http://127.0.0.1:{port}"
        env = dict(
            os.environ,
            QVIS__SERVER__BIND=f"127.0.0.1:{port}",
            QVIS__SERVER__TOKEN=TOKEN,
            QVIS__STORAGE__SCENES=str(self.scenes),
            QVIS__STORAGE__ARCHIVES=str(self.archives),
            QVIS__BUILD__DIRECTIONS=str(DIRECTIONS),
            QVIS__WORKERS__QUERY_THREADS="2",
            QVIS__WORKERS__GPU="off",
        )
        self.log = open(root / "server.log", "wb")
        self.process = subprocess.Popen(
            [str(binary), "serve"], env=env, stdout=self.log, stderr=subprocess.STDOUT
        )
        self.client = qvis.Client(self.url, token=TOKEN)
        self._wait_ready(root)

    def _wait_ready(self, root: Path, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"qvis serve exited: {(root / 'server.log').read_text()}")
            try:
                if self.client.ready():
                    return
            except qvis.ClientError:
                pass  # not listening yet
            time.sleep(0.05)
        raise RuntimeError("qvis serve did not get ready")

    def archive(self, name: str) -> qvis.Archive:
        return qvis.Archive(self.archives / f"{name}.qvis")

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.log.close()


@pytest.fixture(scope="session")
def server(qvis_bin, tmp_path_factory):
    server = Server(qvis_bin, tmp_path_factory.mktemp("server"), ["5trees", "ground_box"])
    yield server
    server.stop()
