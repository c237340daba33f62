"""Fast silhouette renderer: 3D joints + body model + camera -> binary mask (person = 255).

The body is a set of convex 3D primitives built from the joints (paper §1, Fig. 1: synthetic
silhouettes of several characters from real mocap poses):

* limbs, neck, clavicles, hands and feet: tapered capsules (convex hull of two spheres);
* torso: a loft of elliptic rings (hips, pelvis, waist, chest, shoulders), each pair of
  consecutive rings a convex frustum;
* head: an ellipsoid; long hair: an ellipsoid behind and below the head;
* skirt / dress / long coat: a frustum from the hip ring to an elliptic hem spanning the legs.

Under perspective, the image of a convex body is the convex hull of the images of its points;
a sphere of radius r at depth z projects (to first order) to a circle of radius f r / z.
So each primitive is projected as a handful of points and filled with one
``cv2.fillConvexPoly`` call (sub-pixel vertices): no per-pixel work in Python.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray

from .bodies import BodyLayout, BodyModel, body_layout
from .camera import Camera
from .config import Interval, Rule, validate
from .errors import ShapeError

#: Part labels (for colours in render_person).
SKIN, TOP, BOTTOM, SHOES, HAIR = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class RenderConfig:
    """circle_points: vertices per projected sphere; ring_points: vertices per torso ring;
    subpixel_bits: fixed-point bits of polygon vertices (cv2 `shift`)."""

    circle_points: int = 12
    ring_points: int = 12
    subpixel_bits: int = 3

    constraints: ClassVar[dict[str, Rule]] = {
        "circle_points": Interval(6, 64),
        "ring_points": Interval(6, 64),
        "subpixel_bits": Interval(0, 8),
    }

    def __post_init__(self) -> None:
        validate(self)


@lru_cache(maxsize=64)
def _layout_cached(names: tuple[str, ...], parents: tuple[int, ...]) -> BodyLayout:
    return body_layout(names, parents)


def as_layout(skeleton: Any) -> BodyLayout:
    """A BodyLayout from a BodyLayout, or from anything with `.names` and `.parents`."""
    if isinstance(skeleton, BodyLayout):
        return skeleton
    return _layout_cached(tuple(skeleton.names), tuple(int(p) for p in skeleton.parents))


def _dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.einsum("...i,...i->...", a, b)[..., None]


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    a, b = np.broadcast_arrays(a, b)
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        -1,
    )


def _unit(
    v: NDArray[np.float64], fallback: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """v / |v| over the last axis; where |v| ~ 0, `fallback` (same shape) or +z."""
    n = np.sqrt(_dot(v, v))
    fb = np.broadcast_to([0.0, 0.0, 1.0], v.shape) if fallback is None else fallback
    return np.where(n > 1e-9, v / np.maximum(n, 1e-9), fb)


def _ortho(v: NDArray[np.float64], up: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit part of v orthogonal to the unit vector up (..., 3)."""
    return _unit(
        v - up * _dot(v, up), _unit(_cross(up, np.broadcast_to([0.0, 0.0, 1.0], up.shape)))
    )


@dataclass(frozen=True)
class Primitives:
    """3D primitives of N posed bodies (camera or world frame, mm).

    cap_a, cap_b: (N, S, 3) capsule end centres; cap_ra, cap_rb: (S,) radii in mm;
    cap_part: (S,) labels. hulls: list of H arrays (N, M_i, 3), each a convex solid given by
    points; hull_part: (H,) labels; hull_cover: (H,) True for garments that cover other
    parts (skirt, coat): painted in the order of their nearest point, not their mean depth.
    """

    cap_a: NDArray[np.float64]
    cap_b: NDArray[np.float64]
    cap_ra: NDArray[np.float64]
    cap_rb: NDArray[np.float64]
    cap_part: NDArray[np.int64]
    hulls: list[NDArray[np.float64]]
    hull_part: NDArray[np.int64]
    hull_cover: NDArray[np.bool_]


_SPHERE_CACHE: dict[int, NDArray[np.float64]] = {}


def _sphere_dirs(n: int = 26) -> NDArray[np.float64]:
    """(n, 3) roughly uniform unit vectors (Fibonacci sphere)."""
    if n not in _SPHERE_CACHE:
        i = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * i / n)
        th = np.pi * (1 + 5**0.5) * i
        _SPHERE_CACHE[n] = np.stack(
            [np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1
        )
    return _SPHERE_CACHE[n]


def _ring(c: NDArray, lat: NDArray, fwd: NDArray, a: Any, b: Any, k: int) -> NDArray[np.float64]:
    """(N, k, 3) points of ellipses centred c (N, 3), semi-axes a, b (scalars or (N,))."""
    th = np.linspace(0, 2 * np.pi, k, endpoint=False)
    a = np.reshape(np.asarray(a, float), (-1, 1, 1))
    b = np.reshape(np.asarray(b, float), (-1, 1, 1))
    return (
        c[:, None]
        + a * np.cos(th)[None, :, None] * lat[:, None]
        + b * np.sin(th)[None, :, None] * fwd[:, None]
    )


def _ellipsoid(
    c: NDArray, axes: tuple[NDArray, NDArray, NDArray], semi: Any
) -> NDArray[np.float64]:
    """(N, 26, 3) points on ellipsoids centred c (N, 3) with unit axes (3 x (N, 3)) and
    semi-axes (3 scalars or (N,) arrays)."""
    d = _sphere_dirs()
    out = c[:, None].copy()
    for i in range(3):
        s = np.reshape(np.asarray(semi[i], float), (-1, 1, 1))
        out = out + s * d[None, :, i : i + 1] * axes[i][:, None]
    return out


def _along(pts: list[NDArray[np.float64]], frac: float) -> NDArray[np.float64]:
    """(N, 3) points at arc-length fraction `frac` along polylines of (N, 3) vertices."""
    p = np.stack(pts, 1)  # (N, V, 3)
    seg = np.linalg.norm(np.diff(p, axis=1), axis=2)  # (N, V-1)
    s = np.concatenate([np.zeros((len(p), 1)), np.cumsum(seg, 1)], 1)
    target = frac * s[:, -1:]
    t = np.clip((target - s[:, :-1]) / np.maximum(seg, 1e-9), 0.0, 1.0)  # (N, V-1)
    # sum of clipped segment pieces walks exactly `target` along the polyline
    return p[:, 0] + np.einsum("nv,nvi->ni", t, np.diff(p, axis=1))


@dataclass(frozen=True)
class _BodyFrames:
    """Per-pose body axes (N, 3) unit vectors and landmarks, from the scaled joints P.

    up_low / up_high: spine directions of the lower / upper torso; lat_*: left-right axes
    at the hips and shoulders; fwd_*: the forward axes (lat x up); hip_c: hip centre.
    """

    P: NDArray[np.float64]
    pelvis: NDArray[np.float64]
    neck: NDArray[np.float64]
    head: NDArray[np.float64]
    spine: list[NDArray[np.float64]]
    hip_c: NDArray[np.float64]
    up_low: NDArray[np.float64]
    up_high: NDArray[np.float64]
    lat_hip: NDArray[np.float64]
    lat_sh: NDArray[np.float64]
    fwd_low: NDArray[np.float64]
    fwd_high: NDArray[np.float64]


class _Capsules:
    """Accumulates capsules: end centres (N, 3) each, radii in mm, part labels."""

    def __init__(self) -> None:
        self.a: list[NDArray] = []
        self.b: list[NDArray] = []
        self.ra: list[float] = []
        self.rb: list[float] = []
        self.part: list[int] = []

    def add(self, a: NDArray, b: NDArray, ra: float, rb: float, part: int) -> None:
        self.a.append(a)
        self.b.append(b)
        self.ra.append(ra)
        self.rb.append(rb)
        self.part.append(part)


def _posed_joints(joints: NDArray, layout: BodyLayout, body: BodyModel) -> NDArray[np.float64]:
    """Phase 1: joints (N, J, 3) or (J, 3) -> (N, J, 3), scaled by height_scale about the
    pelvis."""
    P = np.asarray(joints, dtype=float)
    if P.ndim == 2:
        P = P[None]
    if P.ndim != 3 or P.shape[2] != 3:
        raise ShapeError(f"joints must be an array of shape (N, J, 3) or (J, 3), got {P.shape}")
    pelvis = P[:, layout.pelvis]
    if body.height_scale != 1.0:
        P = pelvis[:, None] + (P - pelvis[:, None]) * body.height_scale
    return P


def _body_frames(P: NDArray[np.float64], layout: BodyLayout) -> _BodyFrames:
    """Phase 2: torso axes at the hips and the shoulders."""
    L, R = layout.limbs["L"], layout.limbs["R"]
    pelvis = P[:, layout.pelvis]
    spine = [P[:, j] for j in layout.spine]
    neck, head = P[:, layout.neck], P[:, layout.head]
    up_low = _unit(_along(spine, 0.35) - pelvis, _unit(neck - pelvis))
    up_high = _unit(neck - _along(spine, 0.6), up_low)
    lat_hip = _ortho(P[:, L["hip"]] - P[:, R["hip"]], up_low)
    lat_sh = _ortho(P[:, L["shoulder"]] - P[:, R["shoulder"]], up_high)
    return _BodyFrames(
        P,
        pelvis,
        neck,
        head,
        spine,
        0.5 * (P[:, L["hip"]] + P[:, R["hip"]]),
        up_low,
        up_high,
        lat_hip,
        lat_sh,
        _cross(lat_hip, up_low),
        _cross(lat_sh, up_high),
    )


def _leg_radii(body: BodyModel) -> tuple[float, float, float]:
    """Leg capsule radii (mm) at the hip, knee and ankle, loose trousers included."""
    rs, tl = body.radius_scale, body.trousers_loose
    return body.thigh * rs + 0.4 * tl, body.shin * 1.12 * rs + 0.7 * tl, body.shin * 0.62 * rs + tl


def _limb_capsules(f: _BodyFrames, layout: BodyLayout, body: BodyModel, caps: _Capsules) -> None:
    """Phase 3: legs, feet, clavicles, arms and hands as tapered capsules."""
    P, rs = f.P, body.radius_scale
    ct = body.coat_thickness if body.coat_length > 0 else 0.0
    r_hip, r_knee, r_ank = _leg_radii(body)
    for S in (layout.limbs["L"], layout.limbs["R"]):
        hip, knee, ankle = P[:, S["hip"]], P[:, S["knee"]], P[:, S["ankle"]]
        toe = P[:, S["toe"]] if S["toe"] >= 0 else ankle + 130.0 * f.fwd_low - 60.0 * f.up_low
        caps.add(hip, knee, r_hip, r_knee, BOTTOM)
        caps.add(knee, ankle, r_knee, r_ank, BOTTOM)
        fr = body.foot * rs
        caps.add(ankle - 0.25 * (toe - ankle), toe, 0.95 * fr, 0.8 * fr, SHOES)
        caps.add(toe, toe + 0.55 * (toe - ankle), 0.8 * fr, 0.55 * fr, SHOES)
        cl = P[:, S["clavicle"]] if S["clavicle"] >= 0 else f.neck
        sh, el, wr = P[:, S["shoulder"]], P[:, S["elbow"]], P[:, S["wrist"]]
        ua, fa = body.upper_arm * rs + 0.6 * ct, body.forearm * rs + 0.6 * ct
        caps.add(0.5 * (cl + sh), sh, 0.9 * ua, 1.1 * ua, TOP)
        caps.add(sh, el, ua, 1.02 * fa, TOP)
        caps.add(el, wr, fa, 0.72 * fa, TOP)
        hr = body.hand * rs
        caps.add(wr, wr + 0.5 * (wr - el), 0.7 * hr, 0.95 * hr, SKIN)


def _head_parts(
    f: _BodyFrames, body: BodyModel, caps: _Capsules
) -> tuple[list[NDArray[np.float64]], list[int]]:
    """Phase 4: the neck capsule; head, hair volume and long hair ellipsoids (hulls)."""
    b = body
    up_head = _unit(f.head - f.neck, f.up_high)
    lat_head = _ortho(f.lat_sh, up_head)
    fwd_head = _cross(lat_head, up_head)
    hr = b.head_radius * b.height_scale
    hc = f.head + up_head * 0.8 * hr + fwd_head * 0.12 * hr
    rn = b.neck * b.radius_scale
    caps.add(f.neck, f.head + up_head * 0.2 * hr, rn, rn * 0.9, SKIN)
    axes = (lat_head, up_head, fwd_head)
    hv = b.hair_volume * b.height_scale
    hulls = [
        _ellipsoid(hc, axes, (0.82 * hr, 1.05 * hr, 0.95 * hr)),
        _ellipsoid(
            hc + up_head * 0.12 * hr - fwd_head * 0.12 * hr,
            axes,
            (0.84 * hr + hv, 0.95 * hr + hv, 0.9 * hr + hv),
        ),
    ]
    parts = [SKIN, HAIR]
    if b.hair_length > 0:
        hl = b.hair_length * b.height_scale
        top_h, bottom_h = 0.9 * hr + hv, 0.6 * hr + hl
        c = hc + up_head * 0.5 * (top_h - bottom_h) - fwd_head * 0.6 * hr
        hulls.append(
            _ellipsoid(c, axes, (0.85 * hr + hv, 0.5 * (top_h + bottom_h), 0.45 * hr + hv))
        )
        parts.append(HAIR)
    return hulls, parts


def _torso_rings(f: _BodyFrames, body: BodyModel, k: int) -> list[NDArray[np.float64]]:
    """Phase 5: elliptic rings (N, k, 3) at the hips, pelvis, waist, chest and shoulders."""
    b, rs = body, body.radius_scale
    ct = b.coat_thickness if b.coat_length > 0 else 0.0
    belly = 1.12 if b.build == "heavy" else 1.0
    specs = [
        (
            f.hip_c - f.up_low * 0.45 * b.pelvis_width * rs,
            f.lat_hip,
            f.fwd_low,
            0.92 * b.pelvis_width * rs,
            0.95 * b.pelvis_depth * rs,
        ),
        (0.5 * (f.hip_c + f.pelvis), f.lat_hip, f.fwd_low, b.pelvis_width * rs,
         b.pelvis_depth * rs),
        (
            _along(f.spine, 0.4),
            _ortho(0.6 * f.lat_hip + 0.4 * f.lat_sh, f.up_low),
            f.fwd_low,
            b.waist_width * rs,
            b.waist_depth * rs * belly,
        ),
        (
            _along(f.spine, 0.75),
            _ortho(0.2 * f.lat_hip + 0.8 * f.lat_sh, f.up_high),
            f.fwd_high,
            b.chest_width * rs,
            b.chest_depth * rs,
        ),
        (
            f.neck - f.up_high * 0.15 * b.chest_depth * rs,
            f.lat_sh,
            f.fwd_high,
            b.shoulder_width * rs,
            0.75 * b.chest_depth * rs,
        ),
    ]  # fmt: skip
    return [_ring(c, lat, fwd, wa + ct, wb + ct, k) for c, lat, fwd, wa, wb in specs]


def _garment(
    f: _BodyFrames, layout: BodyLayout, body: BodyModel, top_ring: NDArray, k: int
) -> NDArray[np.float64] | None:
    """Phase 6: skirt / dress / coat, a frustum from the pelvis ring to an elliptic hem
    spanning both legs (None without one)."""
    b = body
    hem = b.skirt_length or b.coat_length
    if hem <= 0:
        return None
    flare = b.skirt_flare if b.skirt_length > 0 else b.coat_thickness + 0.5 * b.skirt_flare
    P = f.P
    legs = (layout.limbs["L"], layout.limbs["R"])
    pts = [_along([P[:, S["hip"]], P[:, S["knee"]], P[:, S["ankle"]]], hem) for S in legs]
    rad = float(np.interp(hem, [0.0, 0.5, 1.0], list(_leg_radii(b))))
    hem_c = 0.5 * (pts[0] + pts[1])
    axis = _unit(f.hip_c - hem_c, f.up_low)
    spread = pts[0] - pts[1]
    lat = _ortho(
        np.where(np.linalg.norm(spread, axis=1, keepdims=True) > 1.0, spread, f.lat_hip), axis
    )
    fwd = _cross(lat, axis)
    half_lat = 0.5 * np.abs(_dot(spread, lat)[:, 0]) + rad + flare
    half_fwd = 0.5 * np.abs(_dot(spread, fwd)[:, 0]) + 1.3 * rad + 0.8 * flare
    return np.concatenate([top_ring, _ring(hem_c, lat, fwd, half_lat, half_fwd, k)], 1)


def body_primitives(
    joints: NDArray[np.float64], layout: BodyLayout, body: BodyModel, ring_points: int = 12
) -> Primitives:
    """Dress poses: joints (N, J, 3) or (J, 3) mm in any right-handed frame -> Primitives.

    Joints are scaled by body.height_scale about the pelvis; radii by body.radius_scale.
    """
    P = _posed_joints(joints, layout, body)  # 1. scaled joints
    f = _body_frames(P, layout)  # 2. torso axes
    caps = _Capsules()
    _limb_capsules(f, layout, body, caps)  # 3. legs, feet, arms, hands
    hulls, hpart = _head_parts(f, body, caps)  # 4. neck, head, hair
    rings = _torso_rings(f, body, ring_points)  # 5. torso loft
    for r0, r1 in itertools.pairwise(rings):
        hulls.append(np.concatenate([r0, r1], 1))
        hpart.append(TOP)
    garment = _garment(f, layout, body, rings[1], ring_points)  # 6. skirt / dress / coat
    cover = np.zeros(len(hulls) + (garment is not None), bool)
    if garment is not None:
        hulls.append(garment)
        hpart.append(TOP if body.coat_length > 0 else BOTTOM)
        cover[-1] = True
    return Primitives(
        np.stack(caps.a, 1),
        np.stack(caps.b, 1),
        np.array(caps.ra),
        np.array(caps.rb),
        np.array(caps.part, dtype=np.int64),
        hulls,
        np.array(hpart, dtype=np.int64),
        cover,
    )


def _capsule_outline(
    c1: NDArray, r1: NDArray, c2: NDArray, r2: NDArray, k: int
) -> NDArray[np.float64]:
    """Convex outline of the hull of two circles, vectorised: (..., 2k, 2) vertices in order.

    c1, c2: (..., 2) centres; r1, r2: (...,) radii. The outer tangents touch circle 1 at
    angles phi +- alpha from the direction c1 -> c2 with cos(alpha) = (r1 - r2) / d; the
    outline is the arc of circle 1 facing away from c2, then the arc of circle 2 facing away
    from c1 (a circle containing the other is returned whole).
    """
    d = c2 - c1
    dist = np.sqrt(np.sum(d * d, -1))
    phi = np.arctan2(d[..., 1], d[..., 0])
    cosa = np.clip((r1 - r2) / np.maximum(dist, 1e-9), -1.0, 1.0)
    alpha = np.arccos(cosa)
    contained = dist <= np.abs(r1 - r2)
    alpha = np.where(contained, np.where(r1 >= r2, 0.0, np.pi), alpha)
    s = np.linspace(0.0, 1.0, k)
    a1 = (phi + alpha)[..., None] + s * (2 * np.pi - 2 * alpha)[..., None]  # circle 1 far arc
    a2 = (phi - alpha)[..., None] + s * (2 * alpha)[..., None]  # circle 2 far arc
    p1 = c1[..., None, :] + r1[..., None, None] * np.stack([np.cos(a1), np.sin(a1)], -1)
    p2 = c2[..., None, :] + r2[..., None, None] * np.stack([np.cos(a2), np.sin(a2)], -1)
    return np.concatenate([p1, p2], -2)


def project_primitives(
    prims: Primitives, camera: Camera, *, world: bool, circle_points: int = 12
) -> tuple[list[list[NDArray[np.float32]]], NDArray[np.int64], NDArray[np.float64]]:
    """Image-plane convex polygons of all primitives of N bodies.

    Returns (polygons: N lists of (n_i, 2) float32 pixel vertices in outline order,
    parts: (Q,) labels of the Q primitives, depth: (N, Q) mean camera depth in mm).
    """
    to_cam = camera.to_camera if world else (lambda p: np.asarray(p, float))
    a, bb = to_cam(prims.cap_a), to_cam(prims.cap_b)  # (N, S, 3)
    za, zb = np.maximum(a[..., 2], 1.0), np.maximum(bb[..., 2], 1.0)
    ua, ub = camera.project_camera(a), camera.project_camera(bb)
    ra, rb = camera.fy * prims.cap_ra / za, camera.fy * prims.cap_rb / zb  # f r / z
    caps = _capsule_outline(ua, ra, ub, rb, max(3, circle_points // 2)).astype(np.float32)
    N = caps.shape[0]
    polys: list[list[NDArray[np.float32]]] = [list(caps[n]) for n in range(N)]
    depth = [0.5 * (za + zb)]
    if prims.hulls:
        sizes = [h.shape[1] for h in prims.hulls]
        pc = to_cam(np.concatenate(prims.hulls, 1))  # (N, M, 3)
        puv = camera.project_camera(pc).astype(np.float32)
        offs = np.cumsum([0] + sizes)
        for n in range(N):
            polys[n] += [cv2.convexHull(puv[n, s:e])[:, 0, :] for s, e in itertools.pairwise(offs)]
        mean = np.add.reduceat(pc[..., 2], offs[:-1], axis=1) / np.array(sizes)
        near = np.minimum.reduceat(pc[..., 2], offs[:-1], axis=1)
        depth.append(np.where(prims.hull_cover, near, mean))
    parts = np.concatenate([prims.cap_part, prims.hull_part])
    return polys, parts, np.concatenate(depth, 1)


def _fill(
    img: NDArray[np.uint8],
    polys: list[NDArray[np.float32]],
    value: Any,
    bits: int,
    scale: float = 1.0,
    offset: tuple[float, float] = (0.0, 0.0),
) -> None:
    """Fill convex polygons (float pixel vertices) with `value`, sub-pixel vertices."""
    sizes = [len(p) for p in polys]
    q = np.concatenate(polys).astype(np.float64)
    m = float(1 << bits)
    q = np.rint((q * scale + np.asarray(offset)) * m).astype(np.int32)
    for p in np.split(q, np.cumsum(sizes)[:-1]):
        cv2.fillConvexPoly(img, p, value, cv2.LINE_8, bits)


def render_silhouette(
    joints: NDArray[np.float64],
    skeleton: Any,
    body: BodyModel,
    camera: Camera,
    *,
    world: bool = True,
    cfg: RenderConfig = RenderConfig(),
) -> NDArray[np.uint8]:
    """Binary mask (camera.height, camera.width) uint8, person = 255.

    joints: (J, 3) mm, world frame (world=True) or camera frame (world=False).
    skeleton: a motion Skeleton (`.names`, `.parents`) or a BodyLayout.
    """
    prims = body_primitives(joints, as_layout(skeleton), body, cfg.ring_points)
    polys, _, _ = project_primitives(prims, camera, world=world, circle_points=cfg.circle_points)
    mask = np.zeros((camera.height, camera.width), np.uint8)
    _fill(mask, polys[0], 255, cfg.subpixel_bits)
    return mask


def render_silhouettes_canvas(
    joints: NDArray[np.float64],
    skeleton: Any,
    body: BodyModel,
    camera: Camera,
    canvas: tuple[int, int] = (128, 96),
    *,
    world: bool = True,
    fill: float = 0.94,
    cfg: RenderConfig = RenderConfig(),
) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """N silhouettes as they appear in `camera`, each scaled and centred into a fixed canvas.

    joints: (N, J, 3) mm (world or camera frame, see `world`). canvas: (height, width) px.
    Each silhouette's bounding box is scaled uniformly to fill `fill` of the canvas in its
    limiting dimension and centred (shape-context descriptors are translation and scale
    invariant, so nothing is lost for learning).
    Returns (masks (N, h, w) uint8 person = 255, bboxes (N, 4) float64: x, y, w, h of each
    silhouette in the full camera image, px). Canvas px = (image px - (x, y)) * s + o with
    s = fill * min(h_c / h, w_c / w) and o centring the box.
    """
    J = np.asarray(joints, dtype=float)
    if J.ndim == 2:
        J = J[None]
    prims = body_primitives(J, as_layout(skeleton), body, cfg.ring_points)
    polys, _, _ = project_primitives(prims, camera, world=world, circle_points=cfg.circle_points)
    hc, wc = canvas
    masks = np.zeros((len(J), hc, wc), np.uint8)
    boxes = np.zeros((len(J), 4))
    for n, pl in enumerate(polys):
        allp = np.concatenate(pl)
        lo, hi = allp.min(0).astype(float), allp.max(0).astype(float)
        wh = np.maximum(hi - lo, 1e-3)
        s = fill * min(hc / wh[1], wc / wh[0])
        off = (0.5 * (wc - s * wh[0]) - s * lo[0], 0.5 * (hc - s * wh[1]) - s * lo[1])
        _fill(masks[n], pl, 255, cfg.subpixel_bits, s, off)
        boxes[n] = (lo[0], lo[1], wh[0], wh[1])
    return masks, boxes


def render_silhouette_canvas(
    joints: NDArray[np.float64],
    skeleton: Any,
    body: BodyModel,
    camera: Camera,
    canvas: tuple[int, int] = (128, 96),
    *,
    world: bool = True,
    fill: float = 0.94,
    cfg: RenderConfig = RenderConfig(),
) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """One pose (J, 3): (mask (h, w), bbox (4,)); see :func:`render_silhouettes_canvas`."""
    m, b = render_silhouettes_canvas(
        np.asarray(joints, float)[None],
        skeleton,
        body,
        camera,
        canvas,
        world=world,
        fill=fill,
        cfg=cfg,
    )
    return m[0], b[0]


def contour_canvas(
    contour: NDArray[np.float32],
    canvas: tuple[int, int] = (128, 96),
    fill: float = 0.94,
    *,
    pad: float = 0.0,
    bits: int = 3,
) -> NDArray[np.uint8]:
    """An observed outline (N, 2) x, y (any pixel units) filled into a canvas (h, w) the way
    :func:`render_silhouettes_canvas` places a rendered body: its bounding box, grown by
    `pad` on every side (0.5 source px for a contour through the outer pixels' centres),
    scaled uniformly to fill `fill` of the canvas in its limiting dimension and centred.
    Returns (h, w) uint8 person = 255 (all zero for fewer than 3 points)."""
    hc, wc = canvas
    out = np.zeros((hc, wc), np.uint8)
    c = np.asarray(contour, np.float64).reshape(-1, 2)
    if len(c) < 3:
        return out
    lo, hi = c.min(0) - pad, c.max(0) + pad
    wh = np.maximum(hi - lo, 1e-3)
    s = fill * min(hc / wh[1], wc / wh[0])
    off = (0.5 * (wc - s * wh[0]) - s * lo[0], 0.5 * (hc - s * wh[1]) - s * lo[1])
    q = np.rint((c * s + np.asarray(off)) * float(1 << bits)).astype(np.int32)
    cv2.fillPoly(out, [q], 255, cv2.LINE_8, bits)
    return out


def _shade(colour: tuple[int, int, int], f: float) -> tuple[int, int, int]:
    return tuple(int(np.clip(c * f, 0, 255)) for c in colour)  # type: ignore[return-value]


def render_person(
    joints: NDArray[np.float64],
    skeleton: Any,
    body: BodyModel,
    camera: Camera,
    *,
    world: bool = True,
    light: tuple[float, float] = (-0.3, -0.5),
    cfg: RenderConfig = RenderConfig(),
) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """A shaded colour image of the person (J, 3) joints and its mask, for synthetic videos.

    Primitives are painted far to near (painter's algorithm) in the body's clothing colours,
    each as a darker rim plus a lighter core shifted towards `light` (image-plane direction),
    then softened. Returns (image (H, W, 3) uint8 BGR, black outside the person;
    mask (H, W) uint8 person = 255).
    """
    prims = body_primitives(joints, as_layout(skeleton), body, cfg.ring_points)
    polys, parts, depth = project_primitives(
        prims, camera, world=world, circle_points=cfg.circle_points
    )
    polys, depth = polys[0], depth[0]
    colours = {
        SKIN: body.skin_colour,
        TOP: body.top_colour,
        BOTTOM: body.bottom_colour,
        SHOES: body.shoe_colour,
        HAIR: body.hair_colour,
    }
    img = np.zeros((camera.height, camera.width, 3), np.uint8)
    mask = np.zeros((camera.height, camera.width), np.uint8)
    _fill(mask, polys, 255, cfg.subpixel_bits)
    if not mask.any():
        return img, mask
    lx, ly = light
    zmin, zmax = float(depth.min()), float(depth.max())
    for i in np.argsort(-depth, kind="stable"):
        p = polys[i]
        far = 0.0 if zmax - zmin < 1e-6 else (depth[i] - zmin) / (zmax - zmin)
        col = colours[int(parts[i])]
        _fill(img, [p], _shade(col, 0.62 - 0.12 * far), cfg.subpixel_bits)
        c = p.mean(0)
        size = float(np.sqrt(max(cv2.contourArea(p), 1.0)))
        inner = (c + 0.62 * (p - c) + np.array([lx, ly]) * 0.12 * size).astype(np.float32)
        _fill(img, [inner], _shade(col, 1.0 - 0.12 * far), cfg.subpixel_bits)
    img = cv2.GaussianBlur(img, (0, 0), 1.2)
    img[mask == 0] = 0
    return img, mask
