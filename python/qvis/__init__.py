"""qvis: fast approximate visibility queries, numpy in and numpy out.

A scene is turned once into an archive, a compressed discretization of the
space of bounded rays (:func:`build`); queries then look up columns of voxels
instead of triangles, so their cost does not grow with the triangle count.

* :func:`build` — a scene file (.glb, .gltf, .obj) to an archive, with a
  progress bar; returns the build report.
* :class:`Archive` — an archive memory-mapped in this process:
  ``occluded``, ``visibility`` and ``pencils``, and ``info``.
* :class:`Client` — the same methods over a ``qvis serve``'s HTTP API, plus
  its scenes and build jobs.

Errors: ``ValueError`` for bad input (shapes, non-finite coordinates, unknown
options), :class:`ArchiveError` for a file that is not a readable archive,
:class:`SceneError` for a scene file that does not load, :class:`ClientError`
for a failed HTTP call.
"""

from __future__ import annotations

import os
import sys
from typing import Any, Callable, Dict, Optional, Union

from ._qvis import (
    DEFAULT_DIRECTION_RESOLUTION,
    DEFAULT_ENDPOINT_TOLERANCE,
    Archive,
    ArchiveError,
    Client,
    ClientError,
    SceneError,
    __version__,
)
from ._qvis import build as _build

__all__ = [
    "DEFAULT_DIRECTION_RESOLUTION",
    "DEFAULT_ENDPOINT_TOLERANCE",
    "Archive",
    "ArchiveError",
    "Client",
    "ClientError",
    "SceneError",
    "__version__",
    "build",
]

Progress = Union[bool, Callable[[int, int], Any], None]


def build(
    scene: Union[str, os.PathLike],
    out: Union[str, os.PathLike],
    *,
    directions: int = DEFAULT_DIRECTION_RESOLUTION,
    resolution: Optional[int] = None,
    slices: Optional[int] = None,
    voxel: Optional[float] = None,
    slicing: str = "sampled",
    encoding: str = "runs",
    progress: Progress = True,
) -> Dict[str, Any]:
    """Build the archive of a scene file, as ``qvis build`` does.

    Args:
        scene: the scene file (.glb, .gltf or .obj).
        out: the archive to write (replaced atomically if it exists).
        directions: cells per cube face r of the direction set (K = 3r²
            directions; 13 gives 507).
        resolution, slices: fixed pixels along every frame's longer side and
            slices (2^m − 1) of every frame; or
        voxel: the voxel edge in scene units (default: 1/256 of the scene's
            diagonal, each direction sized to cover the scene with it).
        slicing: "sampled" (the paper's rasterization) or "conservative".
        encoding: "runs", "bits" or "depth-tree".
        progress: True for a progress bar (tqdm when installed, else a plain
            line on stderr), False for none, or a callable ``f(done, total)``.

    Returns:
        The build report: ``path``, ``bytes``, ``directions``, ``triangles``,
        ``seconds``, ``slicing_seconds`` and ``encoding_seconds``.

    Raises:
        SceneError: the scene file does not load.
        ValueError: bad parameters.
        KeyboardInterrupt: stopped by Ctrl-C; the target is left as it was.
    """
    with _progress_of(progress) as callback:
        return _build(
            os.fspath(scene),
            os.fspath(out),
            directions=directions,
            resolution=resolution,
            slices=slices,
            voxel=voxel,
            slicing=slicing,
            encoding=encoding,
            progress=callback,
        )


class _progress_of:
    """The callback of ``build(progress=...)``, closing its bar on exit."""

    def __init__(self, progress: Progress) -> None:
        self.bar: Any = None
        self.line = False
        if progress is True:
            try:
                from tqdm.auto import tqdm
            except ImportError:
                self.line = True
                self.callback: Optional[Callable[[int, int], Any]] = self._line
            else:
                self.bar = tqdm(total=0, unit="direction", desc="qvis build")
                self.callback = self._tqdm
        elif progress is False or progress is None:
            self.callback = None
        else:
            self.callback = progress

    def __enter__(self) -> Optional[Callable[[int, int], Any]]:
        return self.callback

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.line:
            sys.stderr.write("\n")

    def _tqdm(self, done: int, total: int) -> None:
        self.bar.total = total
        self.bar.n = done
        self.bar.refresh()

    @staticmethod
    def _line(done: int, total: int) -> None:
        sys.stderr.write(f"\rqvis build: {done}/{total} directions")
        sys.stderr.flush()
