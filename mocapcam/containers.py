"""Small typed containers that travel between pipeline stages.

source -> Frame -> background -> Silhouette -> descriptor -> (100,) histogram
-> model -> PoseEstimate -> tracker -> TrackState -> sinks (FrameResult).
Each validates itself in __post_init__ with a message naming the field and shapes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from .errors import ShapeError
from .numerics import diag_gauss_logpdf, logsumexp


def _shape(name: str, arr: np.ndarray, ndim: int, last: int | None = None) -> None:
    if (
        not isinstance(arr, np.ndarray)
        or arr.ndim != ndim
        or (last is not None and arr.shape[-1] != last)
    ):
        want = (
            "("
            + ", ".join(
                ["_"] * (ndim - (last is not None)) + ([str(last)] if last is not None else [])
            )
            + ")"
        )
        got = getattr(arr, "shape", type(arr).__name__)
        raise ShapeError(f"{name} must be an array of shape {want}, got {got}")


class Frame:
    """One camera frame.

    index: 0-based frame number in the source. time_ns: presentation / log time in ns.
    image: BGR uint8 array of shape (H, W, 3).

    A decoder that holds the picture in another layout (PyAV's YUV planes,
    `sources.VideoSource`) passes `picture` instead of `image`: an object with `shape`
    ((H, W)), `bgr()` (the (H, W, 3) BGR frame), `small(size, interpolation)` (BGR at
    another (w, h), or None) and `guide(size, interpolation)` (luma at both scales and
    its grey table, or None); `image` is then
    converted on first access and kept (a full 720p conversion costs ~0.5 ms, and the
    stages that run on every frame do not need it: the background stage reads `small` and
    `guide`, the Rerun sink of a file references the video). Read-only after construction.
    """

    __slots__ = ("_image", "_picture", "index", "time_ns")

    def __init__(
        self,
        index: int,
        time_ns: int,
        image: NDArray[np.uint8] | None = None,
        *,
        picture: Picture | None = None,
    ) -> None:
        if image is None and picture is None:
            raise ShapeError("Frame needs an image or a picture")
        if image is not None:
            _check_image(image)
        object.__setattr__(self, "index", index)
        object.__setattr__(self, "time_ns", time_ns)
        object.__setattr__(self, "_image", image)
        object.__setattr__(self, "_picture", picture)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"Frame is read-only (cannot set {name})")

    def __repr__(self) -> str:
        h, w = self.shape
        return f"Frame(index={self.index}, time_ns={self.time_ns}, {w}x{h})"

    @property
    def image(self) -> NDArray[np.uint8]:
        """The (H, W, 3) uint8 BGR frame (converted from the picture on first access)."""
        if self._image is None:
            img = self._picture.bgr()  # type: ignore[union-attr]
            _check_image(img)
            object.__setattr__(self, "_image", img)
        return self._image  # type: ignore[return-value]

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) without converting anything."""
        if self._image is not None:
            return (int(self._image.shape[0]), int(self._image.shape[1]))
        return self._picture.shape  # type: ignore[union-attr]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        h, w = self.shape
        return (w, h)

    def small(self, size: tuple[int, int], interpolation: str) -> NDArray[np.uint8] | None:
        """The frame in BGR at (w, h) = `size` straight from the decoder's planes
        (interpolation "area", "linear" or "nearest"), or None when the frame has no such
        path (then resize `image`)."""
        if self._picture is None:
            return None
        return self._picture.small(size, interpolation)

    def guide(
        self, size: tuple[int, int], interpolation: str
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]] | None:
        """(rows, small, lut): the full-res luma rows ((H, >= W) uint8, C-contiguous), the
        luma at (w, h) = `size` ((h, w) uint8, the luma plane `small` resizes) and the (256,)
        uint8 table taking luma to the grey (cv2.COLOR_BGR2GRAY) of its BGR pixel at
        neutral chroma: a grey guide at both scales without a BGR conversion; None
        without a picture that has one."""
        if self._picture is None:
            return None
        return self._picture.guide(size, interpolation)


class Picture(Protocol):
    """A decoded picture in the decoder's own layout (see `Frame`)."""

    @property
    def shape(self) -> tuple[int, int]: ...

    def bgr(self) -> NDArray[np.uint8]: ...

    def small(self, size: tuple[int, int], interpolation: str) -> NDArray[np.uint8] | None: ...

    def guide(
        self, size: tuple[int, int], interpolation: str
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]] | None: ...


def _check_image(image: NDArray[np.uint8]) -> None:
    _shape("Frame.image", image, 3, 3)
    if image.dtype != np.uint8:
        raise ShapeError(f"Frame.image must be uint8, got {image.dtype}")


class Silhouette:
    """The person's silhouette in one frame.

    mask: uint8 (h, w), person = 255, at the background stage's processing scale.
    scale: mask pixels per full-frame pixel (mask = frame resized by `scale`).
    contour: float32 (N, 2) outer contour in full-frame pixel coordinates (x, y); (0, 2) if none.
    bbox: (x, y, w, h) in full-frame pixels; (0, 0, 0, 0) if none.
    present: a person-sized foreground blob was found.

    `Silhouette(mask, scale, contour, bbox, present)` holds a whole mask;
    `Silhouette.from_crop(crop, origin, shape, ...)` holds only the part of it that can be
    nonzero (`crop`, its top-left corner `origin` = (x, y) in mask pixels; zero elsewhere
    in the mask of (h, w) = `shape`) and builds `mask` on first access (kept): the
    background stage's full-res (H, W) mask is a 0.9 MB memset and copy per 720p frame,
    and the stages that run on every frame do not read it (the descriptor reads `contour`,
    the tracker `bbox` and `shape`, the Rerun sink reduces `crop`). Read-only after
    construction.
    """

    __slots__ = ("_crop", "_mask", "_origin", "_shape", "bbox", "contour", "present", "scale")

    def __init__(
        self,
        mask: NDArray[np.uint8],
        scale: float,
        contour: NDArray[np.float32],
        bbox: tuple[int, int, int, int],
        present: bool,
    ) -> None:
        _shape("Silhouette.mask", mask, 2)
        self._init(mask, mask, (0, 0), mask.shape, scale, contour, bbox, present)

    @classmethod
    def from_crop(
        cls,
        crop: NDArray[np.uint8],
        origin: tuple[int, int],
        shape: tuple[int, int],
        scale: float,
        contour: NDArray[np.float32],
        bbox: tuple[int, int, int, int],
        present: bool,
    ) -> Silhouette:
        """The silhouette whose (h, w) = `shape` mask is `crop` at `origin` = (x, y) and
        zero elsewhere; the mask is built on first access of `mask`."""
        _shape("Silhouette.crop", crop, 2)
        h, w = int(shape[0]), int(shape[1])
        x, y = int(origin[0]), int(origin[1])
        ch, cw = crop.shape
        if x < 0 or y < 0 or x + cw > w or y + ch > h:
            raise ShapeError(
                f"Silhouette.crop of shape {crop.shape} at {(x, y)} is not inside a mask of "
                f"shape {(h, w)}"
            )
        sil = cls.__new__(cls)
        sil._init(None, crop, (x, y), (h, w), scale, contour, bbox, present)
        return sil

    def _init(
        self,
        mask: NDArray[np.uint8] | None,
        crop: NDArray[np.uint8],
        origin: tuple[int, int],
        shape: tuple[int, ...],
        scale: float,
        contour: NDArray[np.float32],
        bbox: tuple[int, int, int, int],
        present: bool,
    ) -> None:
        _shape("Silhouette.contour", contour, 2, 2)
        for name, value in (
            ("_mask", mask),
            ("_crop", crop),
            ("_origin", origin),
            ("_shape", (int(shape[0]), int(shape[1]))),
            ("scale", scale),
            ("contour", contour),
            ("bbox", bbox),
            ("present", present),
        ):
            object.__setattr__(self, name, value)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"Silhouette is read-only (cannot set {name})")

    def __repr__(self) -> str:
        h, w = self._shape
        return (
            f"Silhouette({w}x{h}, scale={self.scale}, bbox={self.bbox}, "
            f"present={self.present}, contour of {len(self.contour)} points)"
        )

    def __reduce__(self) -> tuple:
        """Pickles as the crop (the mask is rebuilt where it is read)."""
        return (
            Silhouette.from_crop,
            (self._crop, self._origin, self._shape, self.scale, self.contour, self.bbox,
             self.present),
        )  # fmt: skip

    @property
    def mask(self) -> NDArray[np.uint8]:
        """The (h, w) uint8 mask (built from the crop on first access)."""
        if self._mask is None:
            x, y = self._origin
            ch, cw = self._crop.shape
            mask = np.zeros(self._shape, np.uint8)
            mask[y : y + ch, x : x + cw] = self._crop
            object.__setattr__(self, "_mask", mask)
        return self._mask  # type: ignore[return-value]

    @property
    def shape(self) -> tuple[int, int]:
        """(h, w) of `mask`, without building it."""
        return self._shape

    @property
    def crop(self) -> tuple[NDArray[np.uint8], int, int]:
        """(crop, x, y): a part of `mask` outside which the mask is zero, and its top-left
        corner (the whole mask at (0, 0) for a silhouette made from one)."""
        x, y = self._origin
        return self._crop, x, y


@dataclass(frozen=True)
class PoseDensity:
    """p(x | z) as a mixture of Gaussians with diagonal covariances (paper eq. 2).

    weights: (K,) summing to 1, sorted descending. means: (K, P). variances: (K, P).
    """

    weights: NDArray[np.float64]
    means: NDArray[np.float64]
    variances: NDArray[np.float64]

    def __post_init__(self) -> None:
        _shape("PoseDensity.weights", self.weights, 1)
        _shape("PoseDensity.means", self.means, 2)
        _shape("PoseDensity.variances", self.variances, 2)
        k = self.weights.shape[0]
        if self.means.shape[0] != k or self.variances.shape != self.means.shape:
            raise ShapeError(
                f"PoseDensity: weights {self.weights.shape}, means {self.means.shape} and "
                f"variances {self.variances.shape} disagree"
            )

    def log_pdf(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """log p(x) for x of shape (N, P); returns (N,)."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return logsumexp(diag_gauss_logpdf(x, self.means, self.variances, self.weights), axis=1)

    def sample(self, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """n draws, shape (n, P)."""
        comp = rng.choice(len(self.weights), size=n, p=self.weights / self.weights.sum())
        return self.means[comp] + rng.standard_normal((n, self.means.shape[1])) * np.sqrt(
            self.variances[comp]
        )


@dataclass(frozen=True)
class DensityBatch:
    """p(x | z) with presence for M descriptors at once (a regressor's answer, as arrays).

    weights: (M, K), rows summing to 1, in the regressor's own mode order. means: (M, K, P).
    variances: (K, P), per mode (shared by the rows). presence: (M,) in [0, 1].
    """

    weights: NDArray[np.float64]
    means: NDArray[np.float64]
    variances: NDArray[np.float64]
    presence: NDArray[np.float64]

    def __post_init__(self) -> None:
        _shape("DensityBatch.weights", self.weights, 2)
        _shape("DensityBatch.means", self.means, 3)
        _shape("DensityBatch.variances", self.variances, 2)
        _shape("DensityBatch.presence", self.presence, 1)
        m, k = self.weights.shape
        if (
            self.means.shape[:2] != (m, k)
            or self.variances.shape != (k, self.means.shape[2])
            or self.presence.shape != (m,)
        ):
            raise ShapeError(
                f"DensityBatch: weights {self.weights.shape}, means {self.means.shape}, "
                f"variances {self.variances.shape} and presence {self.presence.shape} disagree"
            )

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    def densities(self, top_k: int | None = None) -> list[PoseDensity]:
        """One PoseDensity per row, modes sorted by probability (stable); with top_k, only
        the top_k most probable modes, weights renormalised."""
        order = np.argsort(-self.weights, axis=1, kind="stable")
        if top_k is not None:
            if top_k < 1:
                raise ShapeError(f"top_k must be >= 1, got {top_k}")
            order = order[:, :top_k]
        ws = np.take_along_axis(self.weights, order, axis=1)
        ws = ws / ws.sum(axis=1, keepdims=True)
        return [
            PoseDensity(weights=ws[i], means=self.means[i, o], variances=self.variances[o])
            for i, o in enumerate(order)
        ]

    def estimates(self, top_k: int | None = None) -> list[PoseEstimate]:
        """One PoseEstimate per row (see densities)."""
        return [PoseEstimate(d, float(p)) for d, p in zip(self.densities(top_k), self.presence)]


@dataclass(frozen=True)
class PoseEstimate:
    """The model's answer for one silhouette.

    density: p(x | z) over pose vectors in the learning representation.
    presence: probability in [0, 1] that the descriptor is a human silhouette at all.
    phi: optional feature vector of the descriptor (None: not computed; the model does not
      compute one at inference).
    """

    density: PoseDensity
    presence: float
    phi: NDArray[np.float64] | None = None

    def solutions(self, min_probability: float = 0.1) -> int:
        """Number of modes with probability above `min_probability` (paper Fig. 4)."""
        return int(np.sum(self.density.weights > min_probability))


@dataclass(frozen=True)
class TrackState:
    """The tracker after one frame.

    tracked: the tracker is on. reinitialised: particles were drawn afresh this frame.
    pose: (P,) best estimate (most likely particle); NaN when not tracked.
    modes: (M, P) weighted modes of the particle set, with mode_weights (M,) summing to 1.
    log_likelihood: log of the particles' mean observation likelihood.
    """

    tracked: bool
    reinitialised: bool
    pose: NDArray[np.float64]
    modes: NDArray[np.float64]
    mode_weights: NDArray[np.float64]
    log_likelihood: float


@dataclass(frozen=True)
class LaggedPose:
    """The fixed-lag smoother's pose of an earlier frame, output with a later one (live
    streams: `TrackerConfig.fixed_lag` frames late, the branch consistent with what came
    after). frame / time_ns: of the frame it belongs to; pose (P,); joints (J, 3) mm, camera
    frame, pelvis-relative, or None when the pipeline computes no joints."""

    frame: int
    time_ns: int
    pose: NDArray[np.float64]
    joints: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class FrameResult:
    """Everything the sinks need about one processed frame.

    hypotheses_joints: (K, J, 3) 3D joints (mm, camera frame, pelvis-relative) of the top-K
    modes, with probabilities (K,). track_joints: (J, 3) of the tracker's pose, or None.
    truth_error_deg: RMS joint-angle error against ground truth when it is known.
    lagged: the fixed-lag smoother's pose of an earlier frame, new with this one (None
    before the first lag and where the tracker was off at that frame).
    """

    frame: Frame
    silhouette: Silhouette
    estimate: PoseEstimate | None
    track: TrackState | None
    hypotheses_joints: NDArray[np.float64] | None = None
    probabilities: NDArray[np.float64] | None = None
    track_joints: NDArray[np.float64] | None = None
    truth_error_deg: float | None = None
    extras: dict = field(default_factory=dict)
    lagged: LaggedPose | None = None


@dataclass(frozen=True)
class SmoothedTrack:
    """The tracker's smoothed trajectory over a whole run (`Pipeline.smoothed()`).

    frame: (T,) frame indices, time_ns: (T,) source times, pose: (T, P) smoothed pose
    vectors (NaN rows where the tracker was off), joints: (T, J, 3) camera-frame mm joints
    (pelvis-relative, NaN where off) or None for models without a skeleton.
    """

    frame: NDArray[np.int64]
    time_ns: NDArray[np.int64]
    pose: NDArray[np.float64]
    joints: NDArray[np.float64] | None = None
