"""Descriptor and model stages of an older revision against the working tree, inside the real
pipeline (issue 11.1).

    python docs/results/model_stage_ab.py REV [REV2] [--video VIDEO] [--rounds N]

REV's (and REV2's; default: the working tree) mocapcam package is exported (`git archive`)
into a temporary folder under another name (its model registry pointed at its own
regressors); the working tree's
pipeline (decode, background, tracker, joints) runs the clip once per variant and round,
whole passes in alternating order (ABBA...), after one untimed pass each (kernel loads),
and calls REV's or the tree's `descriptor.transform_contour` and `estimate_descriptors`
where it would call its own: the same silhouettes, each variant in the cache state the
pipeline leaves. Prints CPU ms (time.thread_time) per call and per frame, then the same
calls "hot": all silhouettes of the clip in a loop per variant (interleaved, best of 6),
without the other stages between them. Pin it to one core (`taskset -c 0`); compare
within one run only.
"""

from __future__ import annotations

import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

VIDEO = (
    Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "video" / "walk-side-wall.mp4"
)


def export_old(rev: str, into: Path, name: str) -> None:
    """REV's mocapcam/ as into/NAME, its REGRESSORS importing its own modules."""
    repo = Path(__file__).resolve().parents[2]
    data = subprocess.run(
        ["git", "-C", str(repo), "archive", rev, "mocapcam"], check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    (into / "mocapcam").rename(into / name)
    model = into / name / "model.py"
    text = model.read_text().replace('("mocapcam.refine"', f'("{name}.refine"')
    model.write_text(text.replace('("mocapcam.mixture"', f'("{name}.mixture"'))


def main(rev: str, rev2: str | None, video: Path, rounds: int) -> None:
    from mocapcam.bench import one_core

    one_core()
    import importlib

    from mocapcam.config import load_config
    from mocapcam.model import PoseModel
    from mocapcam.pipeline import Pipeline
    from mocapcam.sources import open_source

    tmp = Path(tempfile.mkdtemp(prefix="model-ab-"))
    sys.path.insert(0, str(tmp))
    models = {}
    for i, r in enumerate((rev, rev2)):
        if r is None:
            models["tree"] = PoseModel.load()
            continue
        export_old(r, tmp, f"mocapcam_ab{i}")
        models[r] = importlib.import_module(f"mocapcam_ab{i}.model").PoseModel.load()
    cfg = load_config(None)
    host = PoseModel.load()
    times: dict[str, list[tuple[float, float, int, int]]] = {v: [] for v in models}

    def one_pass(v: str, keep: bool = False) -> tuple[float, float, int, int]:
        m = models[v]
        acc = [0.0, 0.0, 0]

        def describe(contour):
            if keep:
                contours.append(contour)
            t = time.thread_time()
            z = m.descriptor.transform_contour(contour)
            acc[1] += time.thread_time() - t
            return z

        def estimate(Z, top_k=None):
            t = time.thread_time()
            e = m.estimate_descriptors(Z)
            acc[0] += time.thread_time() - t
            acc[2] += 1
            return e

        pipe = Pipeline(host, cfg, seed=0, joints=True)
        host.descriptor.transform_contour = describe
        host.estimate_descriptors = estimate
        try:
            pipe.prime(open_source("video", str(video)))
            frames = sum(1 for _ in pipe.process(open_source("video", str(video))))
        finally:
            del host.descriptor.transform_contour, host.estimate_descriptors
        return acc[0], acc[1], acc[2], frames

    contours: list = []  # the clip's silhouettes (the first warm-up pass), for the hot loops
    for i, v in enumerate(models):  # kernel loads, first-call costs
        one_pass(v, keep=i == 0)
    names = list(models)
    for r in range(rounds):
        for v in names if r % 2 == 0 else names[::-1]:
            times[v].append(one_pass(v))
    print(f"{video.name}, {rounds} rounds, CPU ms (thread_time), one core")
    for v, rows in times.items():
        m = np.array([t[0] / t[2] for t in rows]) * 1e3
        d = np.array([t[1] / t[2] for t in rows]) * 1e3
        calls, frames = rows[0][2], rows[0][3]
        f = calls / frames
        print(
            f"{v:>10s}: per call model {m.mean():.3f} (runs {' '.join(f'{x:.3f}' for x in m)}), "
            f"descriptor {d.mean():.3f}; per frame ({calls} calls / {frames} frames) model "
            f"{m.mean() * f:.3f}, descriptor {d.mean() * f:.3f}, "
            f"both {(m.mean() + d.mean()) * f:.3f}"
        )
    hot: dict[str, dict[str, float]] = {v: {"descriptor": 1e9, "model": 1e9} for v in models}
    for r in range(6):
        for v in names if r % 2 == 0 else names[::-1]:
            m = models[v]
            t = time.thread_time()
            Z = [m.descriptor.transform_contour(c)[None] for c in contours]
            t1 = time.thread_time()
            for z in Z:
                m.estimate_descriptors(z)
            t2 = time.thread_time()
            n = len(contours)
            hot[v]["descriptor"] = min(hot[v]["descriptor"], 1e3 * (t1 - t) / n)
            hot[v]["model"] = min(hot[v]["model"], 1e3 * (t2 - t1) / n)
    for v, h in hot.items():
        print(f"{v:>10s}: hot, per call: model {h['model']:.3f}, descriptor {h['descriptor']:.3f}")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("rev")
    ap.add_argument("rev2", nargs="?")
    ap.add_argument("--video", type=Path, default=VIDEO)
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args()
    main(a.rev, a.rev2, a.video, a.rounds)
