"""mocapcam: markerless 3D human motion capture from a single static camera.

Pipeline (one module per stage):
    sources -> background -> descriptor -> kpca / mixture (model) -> tracker -> sinks
Training side:
    motion (BVH / ASF+AMC readers, FK) -> pose (learning representation) -> bodies + render
    (synthetic silhouettes) -> synth (datasets) -> train (fitting) -> evaluate
"""

from __future__ import annotations

__version__ = "0.1.0"
