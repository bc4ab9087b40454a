"""Type stubs of qvis's native module (re-exported by ``qvis``)."""

import os
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Union

import numpy as np
import numpy.typing as npt

__version__: str
DEFAULT_DIRECTION_RESOLUTION: int
DEFAULT_ENDPOINT_TOLERANCE: float

_Floats = npt.ArrayLike
_PathLike = Union[str, os.PathLike]
_Job = Union[int, Dict[str, Any]]

class ArchiveError(Exception):
    """A file that is not a readable qvis archive: missing or unreadable,
    corrupt (a checksum or an offset), or of another format version."""

class SceneError(Exception):
    """A scene file that does not load."""

class ClientError(Exception):
    """A failed call to a qvis server (other than a 400, a ValueError)."""

    status: Optional[int]
    """The HTTP status; None when no answer came (transport) or it was unreadable."""
    code: str
    """The error's stable code ("not_found", "unauthorized", "busy", ...)."""
    retry_after: Optional[int]
    """Seconds from a Retry-After header, if any."""

def build(
    scene: _PathLike,
    out: _PathLike,
    *,
    directions: int = ...,
    resolution: Optional[int] = None,
    slices: Optional[int] = None,
    voxel: Optional[float] = None,
    slicing: str = "sampled",
    encoding: str = "runs",
    progress: Optional[Callable[[int, int], Any]] = None,
) -> Dict[str, Any]:
    """The native build (``qvis.build`` adds the progress bar)."""

class Archive:
    """An archive (.qvis) memory-mapped in this process.

    Checksums are verified at open, or with ``lazy=True`` on each direction's
    first use. Raises ArchiveError for a missing, corrupt or incompatible
    file. Queries release the GIL; share one archive between threads.
    """

    def __init__(self, path: _PathLike, *, lazy: bool = False) -> None: ...
    def occluded(
        self,
        segments: Optional[_Floats] = None,
        *,
        p0: Optional[_Floats] = None,
        p1: Optional[_Floats] = None,
        org: Optional[_Floats] = None,
        dir: Optional[_Floats] = None,
        tnear: Optional[_Floats] = None,
        tfar: Optional[_Floats] = None,
        variant: str = "traced",
        tolerance: float = ...,
        threads: Optional[int] = None,
    ) -> npt.NDArray[np.bool_]:
        """Whether each segment is occluded, shape (N,).

        Give ``segments`` (N, 6: x0 y0 z0 x1 y1 z1), or ``p0`` and ``p1``
        (N, 3), or rays ``org``, ``dir`` (N, 3) with ``tfar`` (and ``tnear``,
        default 0) of shape (N,) or scalars; an infinite ``tfar`` runs past
        the scene. World coordinates; C-contiguous float32 arrays are read
        without a copy, anything else is converted once. ``variant``:
        "traced" (every column crossed) or "midpoint" (the paper's);
        ``tolerance``: voxel edges trimmed off each end; ``threads``: worker
        threads (default: all cores; at most 4 per core).

        Raises ValueError for bad shapes, non-finite or out-of-range
        (beyond ±1e18) coordinates, an infinite ray without a direction, an
        unknown variant or a negative tolerance.
        """
    def visibility(
        self,
        segments: Optional[_Floats] = None,
        *,
        p0: Optional[_Floats] = None,
        p1: Optional[_Floats] = None,
        org: Optional[_Floats] = None,
        dir: Optional[_Floats] = None,
        tnear: Optional[_Floats] = None,
        tfar: Optional[_Floats] = None,
        variant: str = "traced",
        tolerance: float = ...,
        threads: Optional[int] = None,
    ) -> npt.NDArray[np.float32]:
        """Visibility in [0, 1] (1 free) of each segment over the
        interpolated directions, shape (N,); the arguments of ``occluded``."""
    def pencils(
        self,
        queries: List[Dict[str, Any]],
        *,
        tolerance: float = ...,
        threads: Optional[int] = None,
    ) -> List[Dict[str, Any]]:
        """Pencil queries as the HTTP API's ``pencils`` (dicts), answers as
        its ``answers``: visibility, std_error, ci95, discretization,
        segments, form factors; ``{"error": ...}`` for a refused pencil (a
        pencil with a ``"mode"`` is refused here: the archive alone holds
        no scene; ``Client.pencils`` answers it on the server).
        Raises ValueError for a dict that is not a pencil query."""
    @property
    def info(self) -> Dict[str, Any]:
        """path, bytes, triangles, origin, bounds (world), directions,
        direction_resolution, worst_angle_degrees, encoding, slicing, sizing,
        and ``frames``: numpy arrays ``direction`` (K, 3), ``resolution``
        (K, 2), ``slices`` (K,), ``bytes`` (K,)."""
    @property
    def path(self) -> Path:
        """The archive's file."""

class Client:
    """A client of a ``qvis serve`` at ``url``, with ``Archive``'s methods
    for its scenes (the scene's name first) over the binary endpoints.

    ``token`` is sent as ``Authorization: Bearer TOKEN`` (the mutating
    endpoints of a server with a token need it). A 400 is a ValueError, a
    wait that gives up a TimeoutError, any other failure a ClientError.
    Requests release the GIL.
    """

    def __init__(self, url: str, token: Optional[str] = None) -> None: ...
    @property
    def url(self) -> str:
        """The server's base URL."""
    def ready(self) -> bool:
        """Whether the server is ready (its initial scenes loaded or failed)."""
    def wait_ready(self, timeout: float = 60.0) -> None:
        """Wait until the server is ready."""
    def scenes(self) -> List[Dict[str, Any]]:
        """Every scene: name, state ("building", "ready", "failed"), error, job, archive."""
    def scene(self, name: str) -> Dict[str, Any]:
        """One scene."""
    def upload(self, name: str, glb: Union[bytes, _PathLike]) -> Dict[str, Any]:
        """Upload a .glb scene (bytes or a path) as ``name``; returns its build job."""
    def register(self, path: str, name: Optional[str] = None) -> Dict[str, Any]:
        """Serve a file of the server's scenes folder; returns its build job."""
    def delete(self, name: str) -> None:
        """Forget a scene and its archive."""
    def submit_job(self, scene: str, **params: Any) -> Dict[str, Any]:
        """Rebuild a scene with ``directions``, ``resolution``, ``slices``,
        ``voxel_fraction``, ``encoding``, ``slicing``; returns the job."""
    def jobs(self) -> List[Dict[str, Any]]:
        """Every job."""
    def job(self, job: _Job) -> Dict[str, Any]:
        """One job, by id or dict."""
    def cancel_job(self, job: _Job) -> Dict[str, Any]:
        """Cancel a job."""
    def wait(self, job: _Job, timeout: float = 600.0) -> Dict[str, Any]:
        """Wait for a job to finish; returns its final state (``["state"]``)."""
    def wait_scene(self, name: str, timeout: float = 600.0) -> Dict[str, Any]:
        """Wait for a scene to be ready or failed; returns it."""
    def occluded(
        self,
        scene: str,
        segments: Optional[_Floats] = None,
        *,
        p0: Optional[_Floats] = None,
        p1: Optional[_Floats] = None,
        org: Optional[_Floats] = None,
        dir: Optional[_Floats] = None,
        tnear: Optional[_Floats] = None,
        tfar: Optional[_Floats] = None,
        variant: str = "traced",
        tolerance: float = ...,
        exact: bool = False,
        batch: int = 262144,
    ) -> npt.NDArray[np.bool_]:
        """``Archive.occluded`` on the server's scene; ``exact`` asks its
        exact reference, ``batch`` bounds the records per request."""
    def visibility(
        self,
        scene: str,
        segments: Optional[_Floats] = None,
        *,
        p0: Optional[_Floats] = None,
        p1: Optional[_Floats] = None,
        org: Optional[_Floats] = None,
        dir: Optional[_Floats] = None,
        tnear: Optional[_Floats] = None,
        tfar: Optional[_Floats] = None,
        variant: str = "traced",
        tolerance: float = ...,
        exact: bool = False,
        batch: int = 262144,
    ) -> npt.NDArray[np.float32]:
        """``Archive.visibility`` on the server's scene."""
    def pencils(
        self, scene: str, queries: List[Dict[str, Any]], *, exact: bool = False
    ) -> List[Dict[str, Any]]:
        """``Archive.pencils`` on the server's scene (the server's tolerance);
        with ``exact``, answered by its exact reference on the same samples,
        and a query with a ``"mode"`` or ``"method": "coarse"`` is refused."""
