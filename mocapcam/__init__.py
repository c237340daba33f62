"""mocapcam: markerless 3D human motion capture from a single static camera.

Pipeline (one module per stage):
    sources -> background -> descriptor -> kpca / mixture (model) -> tracker -> sinks
Training side:
    motion (BVH / ASF+AMC readers, FK) -> pose (learning representation) -> bodies + render
    (synthetic silhouettes) -> synth (datasets) -> train (fitting) -> evaluate
Results: export (BVH / CSV / TRC / C3D), batch (many videos, local / Dask / Ray), api
(`mocapcam.track("clip.mp4")`).
"""

from __future__ import annotations

__version__ = "0.1.0"

#: The Python API (mocapcam/api.py), imported on first use so that `import mocapcam` and the
#: command line stay quick: `mocapcam.track("clip.mp4") -> Track`.
_API = ("track", "Track", "DEMO_VIDEO")


def __getattr__(name: str):
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'mocapcam' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])
