"""Benchmark: `qvis.Archive.occluded` against `qvis query`'s in-process rate.

    python python/bench.py [--archive A.qvis] [--segments 1000000] [--passes 7]

On one thread each: the Python call end to end (numpy (N, 6) float32 in,
conversion and validation, the batch engine, the bool array out) against
the rate `qvis query ARCHIVE --segments FILE --threads 1` prints (the batch
alone, segments already loaded). Passes alternate between the two so that a
noisy machine slows both alike; medians are reported, and the answers are
checked to be identical. Without `--archive`, scenes/5trees.glb is built
with the defaults (507 directions) into a temporary folder.
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import qvis

REPO = Path(__file__).resolve().parents[1]


def cli_rate(binary: Path, archive: Path, records: Path, out: Path | None = None) -> float:
    """Segments per second that `qvis query --threads 1` prints."""
    command = [str(binary), "query", str(archive), "--segments", str(records), "--threads", "1"]
    if out is not None:
        command += ["--out", str(out)]
    printed = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    match = re.search(r"(\d+) segments in ([\d.]+) s", printed)
    if match is None:
        raise RuntimeError(f"unexpected output of qvis query: {printed!r}")
    return int(match[1]) / float(match[2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--archive", type=Path)
    parser.add_argument("--scene", type=Path, default=REPO / "scenes" / "5trees.glb")
    parser.add_argument("--qvis", type=Path, default=REPO / "target" / "release" / "qvis")
    parser.add_argument("--segments", type=int, default=1_000_000)
    parser.add_argument("--passes", type=int, default=7)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        path = args.archive
        if path is None:
            path = folder / f"{args.scene.stem}.qvis"
            qvis.build(args.scene, path, progress=False)
        archive = qvis.Archive(path)
        lo, hi = np.asarray(archive.info["bounds"])
        pad = 0.1 * (hi - lo)
        rng = np.random.default_rng(args.seed)
        segments = rng.uniform(
            np.tile(lo - pad, 2), np.tile(hi + pad, 2), size=(args.segments, 6)
        ).astype(np.float32)
        records, out = folder / "segments.bin", folder / "answers.bin"
        segments.astype("<f4").tofile(records)

        cli_rate(args.qvis, path, records, out)  # warm the page cache, and the answers
        expected = np.fromfile(out, dtype=np.uint8).astype(bool)
        answers = archive.occluded(segments, threads=1)
        assert np.array_equal(answers, expected), "answers differ from qvis query's"

        python, cli = [], []
        for _ in range(args.passes):
            start = time.perf_counter()
            archive.occluded(segments, threads=1)
            python.append(len(segments) / (time.perf_counter() - start))
            cli.append(cli_rate(args.qvis, path, records))
    info = archive.info
    p, c = statistics.median(python), statistics.median(cli)
    print(
        f"{args.segments} random segments, {info['directions']} directions, "
        f"{info['bytes'] / 1e6:.1f} MB archive, {args.passes} passes, one thread"
    )
    print(f"qvis.Archive.occluded: median {p / 1e6:.2f} M segments/s "
          f"(passes {', '.join(f'{r / 1e6:.2f}' for r in python)})")
    print(f"qvis query:            median {c / 1e6:.2f} M segments/s "
          f"(passes {', '.join(f'{r / 1e6:.2f}' for r in cli)})")
    print(f"ratio: {p / c:.3f} (answers identical)")


if __name__ == "__main__":
    main()
