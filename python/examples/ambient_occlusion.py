"""Render an ambient-occlusion image of a sample scene's ground, through an
archive in this process and through a `qvis serve`, with matplotlib.

    python python/examples/ambient_occlusion.py --out ao.png

The image looks down on the ground plane of `scenes/5trees.glb`: each pixel
is a ground point, shaded by the share of its cosine-weighted hemisphere
rays (length `--reach`) that no geometry blocks, so the ground darkens under
and around the trees. The rays go to `qvis.Archive.occluded` (an archive
built here with the defaults) and to `qvis.Client.occluded` (a server given
by `--server`, or one started here from the `qvis` binary over a copy of the
scene, which builds the same archive): the two images are the same.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Tuple

import numpy as np

import qvis

REPO = Path(__file__).resolve().parents[2]


def hemisphere(samples: int, seed: int = 1) -> np.ndarray:
    """`samples` cosine-weighted directions about +y (stratified), (S, 3)."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(samples)))
    cells = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:samples]
    u = (cells + rng.random(cells.shape)) / side
    r, phi = np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    return np.stack([r * np.cos(phi), np.sqrt(1 - u[:, 0]), r * np.sin(phi)], -1)


def ground_rays(
    bounds, size: int, samples: int, seed: int = 1
) -> Tuple[np.ndarray, np.ndarray]:
    """Rays from a `size` × `size` grid of points on the scene's floor (its
    lowest y), `samples` per point, each point's set turned by a random
    angle about the normal: origins and directions, float32 (size²·S, 3)."""
    (x0, y0, z0), (x1, _, z1) = bounds
    xs = np.linspace(x0, x1, size, endpoint=False) + (x1 - x0) / size / 2
    zs = np.linspace(z0, z1, size, endpoint=False) + (z1 - z0) / size / 2
    gx, gz = np.meshgrid(xs, zs)
    points = np.stack([gx.ravel(), np.full(gx.size, y0), gz.ravel()], -1)
    base = hemisphere(samples, seed)
    turn = np.random.default_rng(seed + 1).uniform(0, 2 * np.pi, len(points))
    c, s = np.cos(turn)[:, None], np.sin(turn)[:, None]
    x = c * base[:, 0] - s * base[:, 2]  # (points, samples)
    z = s * base[:, 0] + c * base[:, 2]
    dirs = np.stack([x, np.broadcast_to(base[:, 1], x.shape), z], -1)
    org = np.repeat(points, samples, axis=0)
    return org.astype(np.float32), dirs.reshape(-1, 3).astype(np.float32)


def ambient_occlusion(
    occluded: Callable[..., np.ndarray], bounds, size: int = 160, samples: int = 64,
    reach: float = 10.0,
) -> np.ndarray:
    """The (size, size) image of unoccluded shares, from `occluded(org=, dir=, tfar=)`."""
    org, dirs = ground_rays(bounds, size, samples)
    blocked = occluded(org=org, dir=dirs, tfar=np.float32(reach))
    return 1.0 - blocked.reshape(size, size, samples).mean(axis=2)


def start_server(binary: Path, scene: Path, folder: Path) -> Tuple[subprocess.Popen, str]:
    """`qvis serve` over a copy of `scene` on a free loopback port, once ready."""
    scenes, archives = folder / "scenes", folder / "archives"
    scenes.mkdir(parents=True)
    archives.mkdir()
    shutil.copy(scene, scenes)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(
        os.environ,
        QVIS__SERVER__BIND=f"127.0.0.1:{port}",
        QVIS__STORAGE__SCENES=str(scenes),
        QVIS__STORAGE__ARCHIVES=str(archives),
        QVIS__WORKERS__GPU="off",
    )
    process = subprocess.Popen([str(binary), "serve"], env=env, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    client = qvis.Client(url)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        try:
            if client.ready():
                return process, url
        except qvis.ClientError:
            pass
        time.sleep(0.1)
    process.kill()
    raise RuntimeError("qvis serve did not get ready")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", type=Path, default=REPO / "scenes" / "5trees.glb")
    parser.add_argument("--server", help="a running qvis serve (default: start one)")
    parser.add_argument("--token", help="its bearer token, if any")
    parser.add_argument("--qvis", type=Path, default=REPO / "target" / "release" / "qvis",
                        help="the qvis binary that starts a server when --server is not given")
    parser.add_argument("--size", type=int, default=160, help="pixels per side")
    parser.add_argument("--samples", type=int, default=64, help="rays per pixel")
    parser.add_argument("--reach", type=float, default=10.0, help="ray length, scene units")
    parser.add_argument("--out", type=Path, default=Path("ambient_occlusion.png"))
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name = args.scene.stem
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"{name}.qvis"
        print(qvis.build(args.scene, path))
        archive = qvis.Archive(path)
        bounds = archive.info["bounds"]
        process, url = (None, args.server)
        if url is None:
            process, url = start_server(args.qvis, args.scene, Path(folder) / "server")
        try:
            client = qvis.Client(url, token=args.token)
            images = {}
            for label, occluded in [
                ("qvis.Archive (in process)", archive.occluded),
                ("qvis.Client (HTTP)", lambda **rays: client.occluded(name, **rays)),
            ]:
                start = time.perf_counter()
                images[label] = ambient_occlusion(
                    occluded, bounds, args.size, args.samples, args.reach
                )
                seconds = time.perf_counter() - start
                rays = args.size**2 * args.samples
                print(f"{label}: {rays} rays in {seconds:.2f} s ({rays / seconds / 1e6:.2f} M rays/s)")
        finally:
            if process is not None:
                process.terminate()
                process.wait()
    (a, b) = images.values()
    print(f"pixels that differ: {int((a != b).sum())} of {a.size}")
    figure, axes = plt.subplots(1, 2, figsize=(11, 5), layout="constrained")
    extent = [bounds[0][0], bounds[1][0], bounds[1][2], bounds[0][2]]
    for ax, (label, image) in zip(axes, images.items()):
        shown = ax.imshow(image, cmap="gray", vmin=0.5, vmax=1, extent=extent)
        ax.set_title(label)
        ax.set_xlabel("x")
        ax.set_ylabel("z")
    figure.colorbar(shown, ax=axes, label="unoccluded share of the hemisphere")
    figure.suptitle(f"Ambient occlusion of {name}'s ground ({args.samples} rays per pixel)")
    figure.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    sys.exit(main())
