"""Pinhole camera (OpenCV axes: x right, y down, z forward) and random views of a person.

World coordinates are the mocap world: Y up, millimetres. A camera maps a world point X to
camera coordinates ``Xc = R_cw @ X + t`` and to pixels ``u = fx * x/z + cx, v = fy * y/z + cy``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .config import Interval, Rule, check, validate
from .errors import ShapeError


@dataclass(frozen=True)
class Camera:
    """A pinhole camera. R_cw: (3, 3) world -> camera rotation; t: (3,) mm, Xc = R_cw X + t."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    R_cw: NDArray[np.float64]
    t: NDArray[np.float64]

    def __post_init__(self) -> None:
        R = np.asarray(self.R_cw, dtype=float)
        t = np.asarray(self.t, dtype=float)
        if R.shape != (3, 3):
            raise ShapeError(f"Camera.R_cw must be an array of shape (3, 3), got {R.shape}")
        if t.shape != (3,):
            raise ShapeError(f"Camera.t must be an array of shape (3,), got {t.shape}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ShapeError("Camera.R_cw must be a rotation matrix (orthonormal, det +1)")
        check(self.fx > 0 and self.fy > 0, "fx", "focal lengths must be > 0", (self.fx, self.fy))
        check(
            self.width > 0 and self.height > 0,
            "width",
            "image size must be > 0",
            (self.width, self.height),
        )
        object.__setattr__(self, "R_cw", R)
        object.__setattr__(self, "t", t)

    @property
    def K(self) -> NDArray[np.float64]:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def centre(self) -> NDArray[np.float64]:
        """(3,) camera centre in world coordinates (mm)."""
        return -self.R_cw.T @ self.t

    def to_camera(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """World points (..., 3) mm -> camera-frame points (..., 3) mm."""
        p = np.asarray(points, dtype=float)
        if p.shape[-1] != 3:
            raise ShapeError(f"points must be an array of shape (..., 3), got {p.shape}")
        return p @ self.R_cw.T + self.t

    def project_camera(self, points_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        """Camera-frame points (..., 3) -> pixels (..., 2). z is clamped to >= 1 mm."""
        p = np.asarray(points_cam, dtype=float)
        z = np.maximum(p[..., 2], 1.0)
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], -1)

    def project(self, points_world: NDArray[np.float64]) -> NDArray[np.float64]:
        """World points (N, 3) mm -> pixel coordinates (N, 2) (u right, v down)."""
        return self.project_camera(self.to_camera(points_world))

    def to_arrays(self, prefix: str) -> dict[str, NDArray]:
        """Plain arrays: {prefix}K (3,3), {prefix}R_cw (3,3), {prefix}t (3,), {prefix}size (2,)."""
        return {
            f"{prefix}K": self.K,
            f"{prefix}R_cw": self.R_cw,
            f"{prefix}t": self.t,
            f"{prefix}size": np.array([self.width, self.height], dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, NDArray], prefix: str) -> Camera:
        K = np.asarray(arrays[f"{prefix}K"], dtype=float)
        w, h = (int(v) for v in arrays[f"{prefix}size"])
        return cls(
            K[0, 0],
            K[1, 1],
            K[0, 2],
            K[1, 2],
            w,
            h,
            np.asarray(arrays[f"{prefix}R_cw"], float),
            np.asarray(arrays[f"{prefix}t"], float),
        )


def look_at(
    eye: NDArray[np.float64], target: NDArray[np.float64], up: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """World->camera rotation (3, 3) of a camera at `eye` looking at `target`, world `up` up.

    Camera rows: x right, y down (image), z forward (towards the target). up: (3,),
    default world +Y.
    """
    up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, float)
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # right = forward x up (x = y x z with y = -up)
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ShapeError("look_at: the viewing direction is parallel to the up vector")
    x /= n
    y = np.cross(z, x)
    return np.stack([x, y, z])


@dataclass(frozen=True)
class CameraConfig:
    """Random views around a person (degrees, mm, pixels).

    Azimuth is uniform over [azimuth_min, azimuth_max); elevation (camera above the person's
    centre, looking down) uniform in [elevation_min, elevation_max]; distance from the
    person's centre uniform in [distance_min, distance_max]; vertical field of view uniform
    in [fov_min, fov_max]. If the whole body (a box of the person's height) does not fit in
    the image with `margin` (fraction of the image size) the camera is moved back.
    roll_max: the camera is rolled about its optical axis by U(+-roll_max) degrees (a camera
    not quite level). offcentre: the camera looks at a point displaced from the person's
    centre by up to this fraction of the half field of view (the person off the optical
    axis, as anywhere in a wide shot, with its perspective).
    """

    azimuth_min: float = 0.0
    azimuth_max: float = 360.0
    elevation_min: float = -5.0
    elevation_max: float = 25.0
    distance_min: float = 3000.0
    distance_max: float = 6000.0
    fov_min: float = 40.0
    fov_max: float = 60.0
    width: int = 640
    height: int = 480
    margin: float = 0.03
    roll_max: float = 0.0
    offcentre: float = 0.0

    constraints: ClassVar[dict[str, Rule]] = {
        "azimuth_min": Interval(-3600.0, 3600.0),
        "azimuth_max": Interval("azimuth_min", 3600.0),
        "elevation_min": Interval(-60.0, 80.0),
        "elevation_max": Interval("elevation_min", 80.0),
        "distance_min": Interval(500.0, 100_000.0),
        "distance_max": Interval("distance_min", 100_000.0),
        "fov_min": Interval(5.0, 120.0),
        "fov_max": Interval("fov_min", 120.0),
        "width": Interval(16, 8192),
        "height": Interval(16, 8192),
        "margin": Interval(0.0, 0.4, "left"),
        "roll_max": Interval(0.0, 45.0),
        "offcentre": Interval(0.0, 1.0, "left"),
    }

    def __post_init__(self) -> None:
        validate(self)


def camera_from_view(
    azimuth_deg: float,
    elevation_deg: float,
    distance_mm: float,
    fov_deg: float,
    width: int,
    height: int,
    target_world: NDArray[np.float64],
) -> Camera:
    """A camera on a sphere around `target_world` (3,), looking at it.

    Azimuth 0 puts the camera on the world +Z side of the target (seeing a person who faces
    +Z from the front), increasing towards +X; elevation > 0 is above the target.
    """
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    target = np.asarray(target_world, dtype=float)
    direction = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
    eye = target + distance_mm * direction
    R = look_at(eye, target)
    f = 0.5 * height / np.tan(np.radians(fov_deg) / 2)
    return Camera(f, f, width / 2.0, height / 2.0, int(width), int(height), R, -R @ eye)


def body_box(target_world: NDArray[np.float64], person_height_mm: float) -> NDArray[np.float64]:
    """(8, 3) corners of a box around a person centred near `target_world` (the pelvis).

    Vertically 0.56 h below to 0.56 h above the pelvis (feet, head, hands at head height),
    0.3 h either side horizontally (arms swinging out, long strides).
    """
    h = float(person_height_mm)
    c = np.asarray(target_world, dtype=float)
    s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return c + s * np.array([0.3 * h, 0.56 * h, 0.3 * h])


def sample_camera(
    rng: np.random.Generator,
    cfg: CameraConfig,
    target_world: NDArray[np.float64],
    person_height_mm: float,
) -> Camera:
    """A random camera (see CameraConfig) looking at `target_world` (3,) with the body in view.

    The box of :func:`body_box` must project inside the image shrunk by `cfg.margin`;
    otherwise the camera is moved back along its viewing ray (by 8% steps).
    """
    az = rng.uniform(cfg.azimuth_min, cfg.azimuth_max)
    el = rng.uniform(cfg.elevation_min, cfg.elevation_max)
    d = rng.uniform(cfg.distance_min, cfg.distance_max)
    fov = rng.uniform(cfg.fov_min, cfg.fov_max)
    box = body_box(target_world, person_height_mm)
    mx, my = cfg.margin * cfg.width, cfg.margin * cfg.height
    look = np.asarray(target_world, dtype=float)
    roll = np.eye(3)
    if cfg.roll_max > 0 or cfg.offcentre > 0:  # extra draws only then: old seeds unchanged
        r = np.radians(rng.uniform(-cfg.roll_max, cfg.roll_max))
        roll = np.array([[np.cos(r), -np.sin(r), 0.0], [np.sin(r), np.cos(r), 0.0], [0, 0, 1]])
        R0 = camera_from_view(az, el, d, fov, cfg.width, cfg.height, look).R_cw
        half = d * np.tan(np.radians(fov) / 2) * cfg.offcentre
        ux, uy = rng.uniform(-1.0, 1.0, size=2) * half
        look = look + ux * (cfg.width / cfg.height) * R0[0] + uy * R0[1]
    for _ in range(60):
        cam = camera_from_view(az, el, d, fov, cfg.width, cfg.height, look)
        if cfg.roll_max > 0:
            R = roll @ cam.R_cw
            eye = cam.centre
            cam = Camera(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, R, -R @ eye)
        zc = cam.to_camera(box)[:, 2]
        uv = cam.project(box)
        if (
            zc.min() > 100.0
            and uv[:, 0].min() >= mx
            and uv[:, 0].max() <= cfg.width - mx
            and uv[:, 1].min() >= my
            and uv[:, 1].max() <= cfg.height - my
        ):
            return cam
        d *= 1.08
    return cam
