"""Background subtraction: BGR frames (in order) -> the person's `Silhouette`.

The paper (Agarwal & Triggs 2005, §1) assumes "a single person, segmentable from the
background"; this stage does that segmentation with an adaptive per-pixel background
model (default "gaussian": one running Gaussian per pixel, learned with
cv2.accumulateWeighted under a mask; or OpenCV's MOG2, Zivkovic 2004, or KNN, Zivkovic &
van der Heijden 2006), at a reduced processing resolution for speed:

0. (`prime`, seekable files only) estimate the background before the run from frames
   sampled over the clip: per pixel the most lasting value, then a ghost check on the
   samples (`_unghost`) takes out a person who stood still long enough to win there, so
   a person in view from the first frame and standing still is not taken for the
   background (live input: no priming; the model learns from the first frames, a person
   standing still there from frame 0 is not found until they move, and the ghost check
   keeps what they leave behind from being reported);
1. resize the frame to `process_width` pixels wide (aspect kept) and divide it by its
   global brightness gain against the reference background (slow lighting drift);
2. foreground = background model's verdict (OpenCV's shadow detector is off: it erases
   clothing of the background's hue that is darker than it);
3. morphological opening (speckle noise); ("gaussian") hysteresis: weaker differences
   connected to the foreground join it (`_hysteresis`: clothing close to the wall's
   colour); a small closing; cast shadows removed
   (`_remove_shadows`: darker by a ratio, the background's chromaticity and texture, in
   the bottom of the blob, not enclosed by the person, beyond the downward reach of the
   legs, or of the shadow's own ratio and joined to the part beyond it); a
   larger "bridging" closing whose added pixels are kept only where they join separate
   parts (a leg cut across by dark trousers on a dark floor), not where they fill a
   concavity of one part (between the legs, under an arm);
4. connected components; keep the largest *plausible* blob (area, height, aspect limits);
5. fill its holes (small ones, or all); ("gaussian") trim its rim (`_trim_rim`): boundary
   pixels whose difference from the background is a small fraction of the person's
   nearby are blends of the edge and the wall (the codec's blur, ringing and block
   residue: low-bitrate video); take its outer contour in full-frame coordinates
   (steps 3b-6 run on a crop around the foreground's bounding box, with results identical
   to whole-image processing; a frame with no foreground stops after step 3);
6. update the background model *selectively*: pixels under the (dilated) person mask
   learn `person_learning_factor` times slower (default: not at all), so a person standing
   still is not absorbed into the background, while the rest of the scene keeps adapting
   (after the warm-up on every `update_every`-th frame, at that many times the rate);
7. (`refine`, when processing below full size) refine the boundary at full resolution:
   a fast guided filter (He & Sun 2015) whose linear coefficients, fitted at the processing
   scale between the person mask and the grey frame, are upsampled to the person's box and
   applied to the full-res grey frame. The Silhouette's mask is then full-frame (scale 1)
   and its contour and bbox come from that refined mask. Without it the processing-scale
   mask's boundary is about one processing pixel off once upsampled.

The evaluation (IoU against rendered ground truth, the condition suite) is in
`mocapcam.conditions`. Speed (issue 11.1): the steps after the resize work on small crops,
where the ~2-10 us cost of each OpenCV / NumPy call, not the pixels, sets the time, so
chains of them are fused into compiled kernels (numba, explicit signatures, cached):
detection with the gain (`_detect`, `_grid_gain`), hysteresis (`_hysteresis`), shadow
removal (`_shadows`), the bridges' selection (`_bridges`), the rim (`_rim`), the ghost check
(`_ghost_energies`) and the full-res refinement (`_refine_mask`), each equal to its
OpenCV / NumPy formulation (`*_opencv`, `*_numpy`: the tests' references). Their loops
run along contiguous rows without branches where they can (vectorised); a (h, w, 3) image
is passed as (h, 3w) rows. Calls that cannot change the result are skipped (no bridging
closing for one part, one labelling and scalar tests for one blob).

Empty scene -> ``present=False`` with an all-zero mask; a frame that is almost all
foreground (a sudden light change, a camera knock) is not a person either.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal

import cv2
import numpy as np
from llvmlite import ir as llvm_ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numpy.typing import NDArray

from .config import Interval, Odd, Options, Rule, validate
from .containers import Frame, Silhouette
from .errors import InputError, ShapeError
from .jit import njit

__all__ = ["BackgroundConfig", "BackgroundSubtractor"]


@dataclass(frozen=True)
class BackgroundConfig:
    """Settings of the background stage (TOML section ``[background]``).

    Sizes in pixels are at the processing scale (`process_width` wide); fractions are of
    the processing frame's area or height.
    """

    #: "gaussian": one running Gaussian per pixel (mean and mean absolute deviation, learned
    #: with cv2.accumulateWeighted under a mask: the selective update costs no second
    #: pass; ~5x cheaper than MOG2), "mog2" (Zivkovic 2004) or "knn" (OpenCV's models).
    method: Literal["gaussian", "mog2", "knn"] = "gaussian"
    #: Width of the processing image; the full frame is resized to it (0 = full size).
    process_width: int = 320
    #: "linear" (fast; at a 4x reduction it averages 2x2 of every 4x4 pixels) or "area"
    #: (averages all pixels: less sensor noise, ~3x slower).
    resize_interpolation: Literal["area", "linear", "nearest"] = "linear"
    #: Frames of history of the background model.
    history: int = 500
    #: MOG2: squared Mahalanobis distance threshold of a background match; "gaussian": a
    #: pixel is foreground when its largest channel difference from the mean exceeds
    #: sqrt(var_threshold) * 1.25 * its mean absolute deviation (1.25 MAD ~ one sigma),
    #: clipped to [min_difference, max_difference] grey levels.
    var_threshold: float = 16.0
    min_difference: float = 18.0
    max_difference: float = 40.0
    #: "gaussian" only: hysteresis (Canny's two thresholds). Pixels whose difference, their
    #: own and its 3x3 mean, exceeds `weak_ratio` times their threshold join the foreground
    #: where they connect to it: clothing a little darker or lighter than the wall behind it
    #: (a coat's lit patch, a trouser leg on a floor of its grey) is found when the rest of
    #: the person is, while noise alone never starts a blob. 0 = one threshold.
    weak_ratio: float = 0.5
    #: Weak pixels that are a faint shadow do not join: darker than the background in every
    #: channel by a ratio in [weak_shadow_ratio, 1), with its chromaticity (the three ratios
    #: within `shadow_chroma` of their mean). A soft shadow the person casts on the wall
    #: beside them (lit from the front, ~5% darker: under the strong threshold, over the
    #: weak one) otherwise grows out of the body as a block down to the floor line (the
    #: shared real clip, most frames). Only regions that show the wall's texture through
    #: them (`_faint_drop`): over a plain wall a faint region may be clothing of its hue, and
    #: stays. 0 = off. (Decided on the shared real clip, whose block wall shows it:
    #: docs/results/wall_shadow.txt; no region of the condition or direction suites'
    #: renders passes the texture test, so their masks are unchanged.)
    weak_shadow_ratio: float = 0.85
    #: KNN: squared distance threshold of a background match.
    dist2_threshold: float = 400.0
    #: OpenCV's own shadow detector (marks 127, removed from the foreground). Off: it calls
    #: clothing of the background's hue that is darker than it shadow (a grey coat on a
    #: light grey wall disappears); `shadow_removal` does the job instead.
    detect_shadows: bool = False
    #: OpenCV's detector: a pixel darker than the background by at most this ratio is shadow.
    shadow_threshold: float = 0.5
    #: Remove cast shadows from the person's blob (`_remove_shadows`): foreground pixels
    #: darker than the background by a ratio in [shadow_min_ratio, shadow_max_ratio], of
    #: its chromaticity (per-channel ratios within `shadow_chroma` of their mean), which do
    #: not hide background texture, lying in the bottom `shadow_band` of the blob's height
    #: (shadows lie on the floor below / beside the feet) and not enclosed by the person.
    shadow_removal: bool = True
    shadow_min_ratio: float = 0.25
    shadow_max_ratio: float = 0.95
    shadow_chroma: float = 0.1
    #: Background gradient (Sobel magnitude, processing scale) that may vanish under a
    #: shadow pixel before it counts as covered by something (clothing hides the texture,
    #: a shadow keeps it).
    shadow_texture: float = 40.0
    shadow_band: float = 0.35
    #: Legs come down from the body: band pixels reached from the band's top row going
    #: down through the foreground, at most this many pixels sideways per row (1 = legs
    #: leaning up to 45 degrees), are the person; a cast shadow spreads sideways along the
    #: floor from the feet, beyond that reach.
    shadow_leg_spread: int = 1
    #: Candidates within this of the shadow's own darkening ratio (the median over the
    #: candidates beyond the legs' reach) and joined to those are the same shadow, also
    #: where the legs' reach covers them (between the legs, under a coat). 0 = off.
    shadow_same_ratio: float = 0.06
    #: The join also grows along the floor (a cast shadow lies on it): a candidate joins a
    #: joined neighbour whose ratio is within `shadow_floor_ratio` of its own when its
    #: background is within `shadow_floor_colour` levels, every channel, of the floor's
    #: colour (the sure shadow's background, median per channel). Under a coat's hem or
    #: between the legs the ratio drifts away from the sure shadow's (a low bitrate blurs
    #: and blocks it) but changes smoothly across the floor; a coat in front of the wall is
    #: not on the floor's colour, a trouser leg's ratio jumps at its edge. -1 = off.
    shadow_floor_colour: int = 16
    shadow_floor_ratio: float = 0.02
    #: The steps go sideways or down, never up (a dark trouser leg on a dark floor, or its
    #: reflection in a shiny one, continues the shadow's ratio smoothly), only in the
    #: bottom `shadow_floor_rise` of the foreground's height (the feet's rows: the shadow
    #: under a hem lies there, a leg rises above them), and only from a sure shadow of at
    #: least `shadow_floor_seed` pixels (dark shoes alone beyond the legs' reach are not a
    #: shadow to grow from).
    shadow_floor_rise: float = 0.12
    shadow_floor_seed: int = 50
    #: The floor's reflection or contact shadow under the feet (a glossy floor mirrors the
    #: shoes and trousers, attenuated): lies within the legs' reach, so the rules above keep
    #: it. The bottom rows of the band whose pixels are nearly all (`_REFLECTION_SHARE`)
    #: shadow candidates (conditions 1-2) are dropped, their candidates, when the median
    #: ratio of those candidates exceeds the median ratio of the band's pixels above them
    #: by at least this (the reflection is lighter than the legs it mirrors; a same-hue
    #: trouser leg, also all candidates, has the ratio of the leg above it); the top 2 of
    #: those rows stay (the soles at the contact row); and only when the rows fade with
    #: depth (`_REFLECTION_FADE`): a shoe of the floor's hue under trousers too dark for a
    #: shadow candidate is lighter than the legs too, but uniform. 0 = off. (Decided on the
    #: shared real clip: the mask's reach under the heels 0.145 -> 0.050 of the height;
    #: docs/results/floor_reflection.txt.)
    shadow_reflection_margin: float = 0.15
    #: Divide each frame by its global brightness gain against the reference background
    #: (median ratio over a pixel grid) before the model sees it: slow lighting drift.
    gain_compensation: bool = True
    #: Frames sampled evenly from a seekable file to estimate the background before the run
    #: (`prime`: temporal median, then the samples with the person replaced by it): a
    #: person in view from the first frame. 0 = no priming. Live input is never primed.
    prime_frames: int = 40
    #: Background learning rate; negative = OpenCV's automatic 1 / min(frames, history).
    learning_rate: float = -1.0
    #: Learning-rate multiplier under the person's dilated mask (0 = frozen there).
    person_learning_factor: float = 0.0
    #: The selective update runs every `update_every` frames with the learning rate scaled
    #: by the same factor (each update costs a second pass of the model; "gaussian": the
    #: model learns, and the gain of `gain_compensation` is measured, on those frames only:
    #: half the cost of the model's upkeep for a background that changes slowly). MOG2 and
    #: "gaussian": KNN's sample-replacement schedule breaks when updates are skipped, so
    #: KNN uses 1.
    update_every: int = 2
    #: Frames at the start during which the whole image learns at the full rate.
    warmup_frames: int = 10
    #: Dilation (pixels) of the person mask that is protected from learning.
    protect_dilate: int = 5
    #: Side of the square opening kernel (speckle removal; odd); 0 or 1 = none.
    open_kernel: int = 3
    #: Side of the elliptical closing kernel (re-joins parts of a limb; odd); 0 or 1 = none.
    #: Small: a larger closing also fills the gap between the legs and under the arms.
    close_kernel: int = 3
    #: Side of the elliptical "bridging" closing (odd; 0 or 1 = none): its added pixels are
    #: kept only where they join two separate parts of the (closed) foreground, e.g. a foot
    #: cut off by dark trousers on a dark floor; filled concavities (between the legs) of a
    #: single part are dropped.
    bridge_kernel: int = 9
    #: Median blur of the raw foreground before morphology (odd, 0/1 = none).
    median_blur: int = 0
    #: A person blob has at least this fraction of the processing image's area (small: a
    #: person half out of view at a border often comes in two pieces) ...
    min_area_fraction: float = 0.0006
    #: ... and at most this fraction (larger = light change, not a person).
    max_area_fraction: float = 0.6
    #: Blob height at least this fraction of the image height.
    min_height_fraction: float = 0.08
    #: Blob height / width must lie in this range (people are taller than wide).
    min_aspect: float = 0.6
    max_aspect: float = 12.0
    #: Also keep other blobs whose area is at least this fraction of the chosen one's and
    #: whose bounding box touches the chosen one's box grown by `merge_margin` (limbs cut
    #: off by the closing). 0 disables.
    merge_min_fraction: float = 0.05
    merge_margin: int = 6
    #: Reject "ghosts" (blobs left where a still object was learned into the background
    #: and then moved away): a blob whose boundary has weaker image gradients in the
    #: frame than in the background image (ratio < ghost_ratio) is not the person, and
    #: is not protected from learning, so it fades away. 0 disables. Active only with the
    #: selective update (after warm-up, person_learning_factor < 1).
    ghost_ratio: float = 0.7
    #: ("gaussian") The person's rim: boundary pixels of the mask whose largest channel
    #: difference from the background is below `rim_ratio` times the largest one of the
    #: mask within `rim_radius` pixels are blends of the edge and the wall, not the person
    #: (`_trim_rim`: codec blur, ringing and block residue at low bitrates). 0 = off.
    rim_ratio: float = 0.25
    rim_radius: int = 2
    #: Fill holes: "all", "small" (area < max_hole_fraction of the blob) or "none".
    fill_holes: Literal["all", "small", "none"] = "small"
    max_hole_fraction: float = 0.05
    #: Refine the person's boundary at full resolution (only with process_width < frame
    #: width): a guided filter (He et al. 2010) of the upsampled low-res mask with the
    #: full-res frame as guide, on the person's bounding box only. The Silhouette's mask is
    #: then full-frame size (scale 1.0). False = the processing-scale mask as is.
    refine: bool = True
    #: Guided-filter window radius in processing pixels (window 2r+1); 0 = 2.
    refine_radius: int = 2
    #: Guided-filter regularisation (guide intensities in 0..1): larger = smoother, closer
    #: to the plain upsampled mask.
    refine_eps: float = 0.003
    #: The refined mask is where the filtered mask exceeds this (0..1).
    refine_threshold: float = 0.65

    constraints: ClassVar[dict[str, Rule]] = {
        "process_width": (Options(0), Interval(32, 8192)),
        "history": Interval(1, 100_000),
        "var_threshold": Interval(0.0, None, "neither"),
        "min_difference": Interval(0.0, 255.0),
        "max_difference": Interval("min_difference", 255.0),
        "weak_ratio": Interval(0.0, 1.0),
        "weak_shadow_ratio": Interval(0.0, 1.0),
        "dist2_threshold": Interval(0.0, None, "neither"),
        "shadow_threshold": Interval(0.0, 1.0, "neither"),
        "shadow_min_ratio": Interval(0.0, 1.0, "neither"),
        "shadow_max_ratio": Interval("shadow_min_ratio", 1.0, "neither"),
        "shadow_chroma": Interval(0.0, 1.0, "right"),
        "shadow_texture": Interval(0.0, 10_000.0),
        "shadow_band": Interval(0.0, 1.0),
        "shadow_leg_spread": Interval(0, 100),
        "shadow_same_ratio": Interval(0.0, 1.0),
        "shadow_floor_colour": Interval(-1, 255),
        "shadow_floor_ratio": Interval(0.0, 1.0),
        "shadow_floor_rise": Interval(0.0, 1.0),
        "shadow_floor_seed": Interval(0, 100_000),
        "shadow_reflection_margin": Interval(0.0, 1.0),
        "prime_frames": Interval(0, 1000),
        "learning_rate": (Interval(None, 0.0, "neither"), Interval(0.0, 1.0)),  # < 0: auto
        "person_learning_factor": Interval(0.0, 1.0),
        "update_every": Interval(1, 100),
        "warmup_frames": Interval(0, 100_000),
        "protect_dilate": Interval(0, 100),
        # even kernels have an off-centre anchor and shift the mask by half a pixel
        "open_kernel": (Options(0, 1), Odd(3, 99)),
        "close_kernel": (Options(0, 1), Odd(3, 99)),
        "bridge_kernel": (Options(0, 1), Odd(3, 99)),
        "median_blur": (Options(0, 1), Odd(3, 99)),
        "min_area_fraction": Interval(0.0, 1.0, "left"),
        "max_area_fraction": Interval("min_area_fraction", 1.0, "right"),
        "min_height_fraction": Interval(0.0, 1.0),
        "min_aspect": Interval(0.0, None, "neither"),
        "max_aspect": Interval("min_aspect", None, "neither"),
        "merge_min_fraction": Interval(0.0, 1.0),
        "merge_margin": Interval(0, 1000),
        "ghost_ratio": Interval(0.0, None),
        "max_hole_fraction": Interval(0.0, 1.0),
        "rim_ratio": Interval(0.0, 1.0),
        "rim_radius": Interval(1, 20),
        "refine_radius": Interval(0, 100),
        "refine_eps": Interval(0.0, None, "neither"),
        "refine_threshold": Interval(0.0, 1.0, "neither"),
    }

    def __post_init__(self) -> None:
        validate(self)


def _ellipse(k: int) -> NDArray[np.uint8] | None:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)) if k > 1 else None


#: Margin (pixels) of the crop that `_segment` works on around the foreground: the ghost
#: check's boundary band reaches 1 pixel outside a blob and its gradients (Sobel 3x3, then a
#: 3x3 dilation) need 2 more to match the full-image values exactly.
_PAD = 3
_SQUARE3 = np.ones((3, 3), np.uint8)


def _gradient(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """|d/dx| + |d/dy| (Sobel) of the grey image, dilated 3x3 to tolerate a pixel of offset."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    mag = cv2.add(
        cv2.convertScaleAbs(cv2.Sobel(g, cv2.CV_16S, 1, 0)),
        cv2.convertScaleAbs(cv2.Sobel(g, cv2.CV_16S, 0, 1)),
    )
    return cv2.dilate(mag, np.ones((3, 3), np.uint8))


_NJIT = {"cache": True, "nogil": True, "boundscheck": False}


@njit(
    "Tuple((uint8[:, ::1], float32[:, ::1]))"
    "(uint8[:, :, ::1], uint8[:, :, ::1], uint8[:, ::1], float64, float64, float64)",
    **_NJIT,
)
def _shadow_photometry(img, bg, fg, lo, hi, chroma):  # pragma: no cover - compiled
    """`_remove_shadows` condition 1 in one pass: (cand, rm), cand 255 where fg is set and
    the frame is darker than the background by a mean channel ratio rm in [lo, hi] with
    each channel's ratio within chroma * rm of it; rm (h, w) float32. Ratios of the values
    plus 1, in float32 (as the NumPy formulation `_shadow_photometry_numpy`)."""
    h, w = fg.shape
    cand = np.zeros((h, w), np.uint8)
    rm = np.empty((h, w), np.float32)
    one, third = np.float32(1.0), np.float32(1.0 / 3.0)
    lo32, hi32, ch32 = np.float32(lo), np.float32(hi), np.float32(chroma)
    for y in range(h):
        for x in range(w):
            r0 = (np.float32(img[y, x, 0]) + one) / (np.float32(bg[y, x, 0]) + one)
            r1 = (np.float32(img[y, x, 1]) + one) / (np.float32(bg[y, x, 1]) + one)
            r2 = (np.float32(img[y, x, 2]) + one) / (np.float32(bg[y, x, 2]) + one)
            m = (r0 + r1 + r2) * third
            rm[y, x] = m
            if fg[y, x] == 0 or m < lo32 or m > hi32:
                continue
            dev = max(abs(r0 - m), abs(r1 - m), abs(r2 - m))
            if dev <= ch32 * m:
                cand[y, x] = 255
    return cand, rm


@njit(inline="always", **_NJIT)
def _r101(i, n):  # pragma: no cover - compiled
    """Index i of an axis of length n with OpenCV's default border (reflect-101)."""
    if i < 0:
        return -i
    if i >= n:
        return 2 * n - 2 - i
    return i


@njit(inline="always", **_NJIT)
def _grey(b, g, r):  # pragma: no cover - compiled
    """cv2.COLOR_BGR2GRAY of one uint8 pixel (OpenCV's 15-bit fixed point; equal)."""
    return (np.int32(b) * 3735 + np.int32(g) * 19235 + np.int32(r) * 9798 + 16384) >> 15


@njit(inline="always", **_NJIT)
def _grey32(b, g, r):  # pragma: no cover - compiled
    """`_grey` in float32 (exact: the weighted sum stays below 2^24, and 2^-15 is a power
    of two): vectorised where numba's int64 arithmetic would not be."""
    v = np.float32(b) * np.float32(3735.0) + np.float32(g) * np.float32(19235.0)
    v = v + np.float32(r) * np.float32(9798.0) + np.float32(16384.0)
    return np.floor(v * np.float32(1.0 / 32768.0))


@njit(**_NJIT)
def _grad_crop(img, oy, ox, h, w):  # pragma: no cover - compiled
    """`_gradient` of the (h, w) crop at (oy, ox) of the BGR image img (h, 3w rows):
    saturated |Sobel dx| + |Sobel dy| of the grey crop (reflect-101 at the crop's borders),
    dilated 3x3 (within the crop); float32 (exact: small integers), as the crop with a
    border of 1 all round, its
    rows laid end to end ((h + 2) (w + 2),: pixel (y, x) at (y + 1) (w + 2) + x + 1). The
    filters run as long passes over that flat array (a crop's rows are ~50 pixels: loops
    along them would run mostly in their unvectorised remainders); what they compute at
    the border columns is cleared or never read. In float32, not int32: numba widens
    int32 arithmetic to int64, whose abs / min / max AVX2 has no vector instructions for
    (the pass ran ~4x slower)."""
    W2 = w + 2
    n = (h + 2) * W2
    g = np.empty(n, np.float32)  # the grey crop, reflect-101 border
    for y in range(h):
        row, gy = img[oy + y, 3 * ox : 3 * (ox + w)], g[(y + 1) * W2 : (y + 2) * W2]
        for x in range(w):
            gy[x + 1] = _grey32(row[3 * x], row[3 * x + 1], row[3 * x + 2])
        gy[0], gy[w + 1] = gy[_r101(-1, w) + 1], gy[_r101(w, w) + 1]
    ya, yb = _r101(-1, h) + 1, _r101(h, h) + 1
    for x in range(W2):  # (loops, not slice assignments: those compile slowly)
        g[x], g[(h + 1) * W2 + x] = g[ya * W2 + x], g[yb * W2 + x]
    m = np.zeros(n, np.float32)  # 0 around: no effect on the dilation's max
    j0, j1 = W2 + 1, (h + 1) * W2 - 1  # from pixel (0, 0) to (h - 1, w - 1)
    a, c = g[j0 - W2 - 1 : j1 - W2 + 1], g[j0 + W2 - 1 : j1 + W2 + 1]  # rows above, below
    b, o = g[j0 - 1 : j1 + 1], m[j0:j1]
    two, top = np.float32(2.0), np.float32(255.0)
    for i in range(j1 - j0):
        gx = a[i + 2] - a[i] + two * (b[i + 2] - b[i]) + c[i + 2] - c[i]
        gy = c[i] - a[i] + two * (c[i + 1] - a[i + 1]) + c[i + 2] - a[i + 2]
        o[i] = min(min(abs(gx), top) + min(abs(gy), top), top)
    for y in range(1, h + 1):  # the border columns back to 0
        m[y * W2], m[y * W2 + w + 1] = 0.0, 0.0
    r = np.zeros(n, np.float32)  # the rows' maxima of 3 (at the border columns: unread)
    a, b, c, o = m[0 : n - 2], m[1 : n - 1], m[2:n], r[1 : n - 1]
    for i in range(n - 2):
        o[i] = max(max(a[i], b[i]), c[i])
    out = np.zeros(n, np.float32)
    a, b, c, o = r[j0 - W2 : j1 - W2], r[j0:j1], r[j0 + W2 : j1 + W2], out[j0:j1]
    for i in range(j1 - j0):
        o[i] = max(max(a[i], b[i]), c[i])
    return out


@njit(
    "UniTuple(float64[::1], 2)"
    "(uint8[:, ::1], uint8[:, ::1], int64, int64, uint8[:, ::1], int32[:, ::1], uint8[::1])",
    **_NJIT,
)
def _ghost_energies(img, bg, oy, ox, fg, labels, cand):  # pragma: no cover - compiled
    """The ghost check's boundary sums in one call (`_ghost_energies_opencv`): per label,
    the sums over its boundary pixels (labels (h, w) of the fg crop at (oy, ox), with cand
    set, with a 0 among their 3x3 neighbours in the crop: the fg part of the 3x3
    morphological gradient) of `_gradient` of the crop of the frame img and of the
    background bg ((h, 3w) BGR rows each; `_grad_crop`). Returns (E_f, E_b), (len(cand),)
    float64."""
    h, w = fg.shape
    n = cand.shape[0]
    ef, eb = np.zeros(n), np.zeros(n)
    # boundary: fg pixels with a 0 among their 3x3 neighbours in the crop (255 around)
    f = np.full((h + 2, w + 2), 255, np.uint8)
    for y in range(h):
        for x in range(w):
            f[y + 1, x + 1] = fg[y, x]
    lo = np.empty((h, w), np.uint8)
    for y in range(h):
        a, b, c, o = f[y], f[y + 1], f[y + 2], lo[y]
        for x in range(w):
            o[x] = min(
                min(min(a[x], a[x + 1]), min(a[x + 2], b[x])),
                min(b[x + 2], min(c[x], min(c[x + 1], c[x + 2]))),
            )
    gf = _grad_crop(img, oy, ox, h, w)
    gb = _grad_crop(bg, oy, ox, h, w)
    for y in range(h):
        for x in range(w):
            lab = labels[y, x]
            if fg[y, x] and lo[y, x] == 0 and cand[lab]:
                j = (y + 1) * (w + 2) + x + 1
                ef[lab] += gf[j]
                eb[lab] += gb[j]
    return ef, eb


@njit("void(uint8[:, ::1], uint8[:, ::1], float32[:, ::1], uint8[:, ::1], float64)", **_NJIT)
def _shadow_texture(gi, gb, rm, cand, texture):  # pragma: no cover - compiled
    """`_remove_shadows` condition 2 in one pass: clear cand (in place) where the 3x3 mean
    of rm * |grad gb| - |grad gi| (Sobel 3x3 magnitudes of the grey frame gi and background
    gb, float32; OpenCV's reflect-101 borders) is >= texture (`_shadow_texture_numpy`).
    The images and the difference are read from copies padded by reflection (loops along
    rows without border tests: vectorised; the same float32 operations in the same order)."""
    h, w = cand.shape
    pi = np.empty((h + 2, w + 2), np.float32)
    pb = np.empty((h + 2, w + 2), np.float32)
    for y in range(h + 2):
        si, sb, oi, ob = gi[_r101(y - 1, h)], gb[_r101(y - 1, h)], pi[y], pb[y]
        for x in range(w):
            oi[x + 1], ob[x + 1] = np.float32(si[x]), np.float32(sb[x])
        xa, xb = _r101(-1, w), _r101(w, w)
        oi[0], ob[0], oi[w + 1], ob[w + 1] = si[xa], sb[xa], si[xb], sb[xb]
    lost = np.empty((h + 2, w + 2), np.float32)
    two = np.float32(2.0)
    for y in range(h):
        ia, ib, ic, ba, bb, bc = pi[y], pi[y + 1], pi[y + 2], pb[y], pb[y + 1], pb[y + 2]
        r, o = rm[y], lost[y + 1]
        for x in range(w):
            gx = (ba[x + 2] - ba[x]) + two * (bb[x + 2] - bb[x]) + (bc[x + 2] - bc[x])
            gy = (bc[x] - ba[x]) + two * (bc[x + 1] - ba[x + 1]) + (bc[x + 2] - ba[x + 2])
            mb = np.sqrt(gx * gx + gy * gy)
            gx = (ia[x + 2] - ia[x]) + two * (ib[x + 2] - ib[x]) + (ic[x + 2] - ic[x])
            gy = (ic[x] - ia[x]) + two * (ic[x + 1] - ia[x + 1]) + (ic[x + 2] - ia[x + 2])
            o[x + 1] = r[x] * mb - np.sqrt(gx * gx + gy * gy)
        xa, xb = _r101(-1, w) + 1, _r101(w, w) + 1
        o[0], o[w + 1] = o[xa], o[xb]
    ya, yb = _r101(-1, h) + 1, _r101(h, h) + 1
    for x in range(w + 2):
        lost[0, x], lost[h + 1, x] = lost[ya, x], lost[yb, x]
    ninth, t32 = np.float32(1.0 / 9.0), np.float32(texture)
    for y in range(h):
        a, b, c, o = lost[y], lost[y + 1], lost[y + 2], cand[y]
        for x in range(w):
            s = np.float32(0.0) + a[x]
            s = s + a[x + 1]
            s = s + a[x + 2]
            s = s + b[x]
            s = s + b[x + 1]
            s = s + b[x + 2]
            s = s + c[x]
            s = s + c[x + 1]
            s = s + c[x + 2]
            o[x] = o[x] if s * ninth < t32 else np.uint8(0)


def _shadow_texture_numpy(
    gi: NDArray[np.uint8],
    gb: NDArray[np.uint8],
    rm: NDArray[np.float32],
    cand: NDArray[np.uint8],
    texture: float,
) -> NDArray[np.uint8]:
    """The OpenCV formulation of `_shadow_texture` (its reference in the tests): the new
    cand."""

    def mag(g: NDArray[np.uint8]) -> NDArray[np.float32]:
        return cv2.magnitude(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))

    lost = cv2.blur(rm * mag(gb) - mag(gi), (3, 3))
    return cv2.bitwise_and(cand, cv2.compare(lost, texture, cv2.CMP_LT))


@njit("uint8[:, ::1](uint8[:, ::1], int64)", **_NJIT)
def _descend(band, spread):  # pragma: no cover - compiled
    """(h, w) uint8, 255 where the pixels of band (h, w) uint8 are reached from its top
    row going down one row at a time and at most `spread` pixels sideways per row through
    band's pixels (a cone of reach below each pixel of the top row)."""
    h, w = band.shape
    out = np.zeros((h, w), np.uint8)
    for x in range(w):
        if band[0, x]:
            out[0, x] = 255
    for y in range(1, h):
        for x in range(w):
            if band[y, x] == 0:
                continue
            for u in range(max(0, x - spread), min(w, x + spread + 1)):
                if out[y - 1, u]:
                    out[y, x] = 255
                    break
    return out


@njit(
    "uint8[:, ::1](uint8[:, ::1], uint8[:, ::1], uint8[:, ::1], int64, int64, int64, int64,"
    " float64)",
    **_NJIT,
)
def _hysteresis(fg, diff, thresh, y0, x0, h, w, ratio):  # pragma: no cover - compiled
    """`BackgroundSubtractor._hysteresis` in one call (its OpenCV formulation:
    `_hysteresis_opencv`) on the (h, w) crop at (y0, x0) of the processing-scale fg, diff
    and thresh images: weak = diff > lo and its 3x3 mean (reflect-101, rounded) > lo,
    lo = round(ratio * thresh); the weak pixels 8-connected through weak pixels to fg
    (a flood fill from fg), opened 3x3 (outside the crop ignored), joined to fg. The loops
    run along rows sliced to the crop, without branches (vectorised), but the flood's."""
    lut = np.empty(256, np.int32)  # lo and the 3x3 sum's bound: mean > lo <=> sum > 9 lo + 4
    for t in range(256):
        lut[t] = min(int(np.rint(t * ratio)), 255)
    lo = np.empty((h, w), np.int32)
    d = np.empty((h + 2, w + 2), np.int32)  # diff, reflect-101 border
    for y in range(h):
        trow, drow = thresh[y0 + y, x0 : x0 + w], diff[y0 + y, x0 : x0 + w]
        ly, dy = lo[y], d[y + 1, 1 : w + 1]
        for x in range(w):
            ly[x] = lut[trow[x]]
            dy[x] = drow[x]
        d[y + 1, 0], d[y + 1, w + 1] = d[y + 1, _r101(-1, w) + 1], d[y + 1, _r101(w, w) + 1]
    ya, yb = _r101(-1, h) + 1, _r101(h, h) + 1
    for x in range(w + 2):  # (loops, not slice assignments: those compile slowly)
        d[0, x], d[h + 1, x] = d[ya, x], d[yb, x]
    # state bits: 1 weak, 2 fg; 0 around the crop
    st = np.zeros((h + 2, w + 2), np.uint8)
    for y in range(h):
        a, b, c, f, l = d[y], d[y + 1], d[y + 2], fg[y0 + y, x0 : x0 + w], lo[y]
        o = st[y + 1, 1 : w + 1]
        for x in range(w):
            s9 = (
                a[x] + a[x + 1] + a[x + 2] + b[x] + b[x + 1] + b[x + 2] + c[x] + c[x + 1] + c[x + 2]
            )
            weak = (b[x + 1] > l[x]) & (s9 > 9 * l[x] + 4)
            o[x] = np.uint8(weak) | (np.uint8(f[x] > 0) << 1)
    # joined (bit 4): weak, not fg, 8-adjacent to fg; then the flood through weak pixels
    stack = np.empty(h * w, np.int64)
    top = 0
    for y in range(1, h + 1):
        a, b, c = st[y - 1], st[y], st[y + 1]
        for x in range(1, w + 1):
            if b[x] == 1:
                nb = a[x - 1] | a[x] | a[x + 1] | b[x - 1] | b[x + 1] | c[x - 1] | c[x] | c[x + 1]
                if nb & 2:
                    b[x] = 5
                    stack[top] = y * (w + 2) + x
                    top += 1
    _flood8(st, stack, top, 5)
    # the joined pixels opened 3x3: erosion (outside the crop counts as set), dilation
    add = np.ones((h + 2, w + 2), np.uint8)
    for y in range(h):
        i, o = st[y + 1, 1 : w + 1], add[y + 1, 1 : w + 1]
        for x in range(w):
            o[x] = i[x] >> 2
    er = np.zeros((h + 2, w + 2), np.uint8)
    for y in range(h):
        a, b, c, o = add[y], add[y + 1], add[y + 2], er[y + 1, 1 : w + 1]
        for x in range(w):
            o[x] = (
                a[x] & a[x + 1] & a[x + 2] & b[x] & b[x + 1] & b[x + 2] & c[x] & c[x + 1] & c[x + 2]
            )
    out = np.empty((h, w), np.uint8)
    for y in range(h):
        a, b, c, o, f = er[y], er[y + 1], er[y + 2], out[y], fg[y0 + y, x0 : x0 + w]
        for x in range(w):
            m = a[x] | a[x + 1] | a[x + 2] | b[x] | b[x + 1] | b[x + 2] | c[x] | c[x + 1] | c[x + 2]
            o[x] = (m | np.uint8(f[x] > 0)) * np.uint8(255)
    return out


@njit(**_NJIT)
def _faint_drop(
    diff, thresh, fg, img, bg, y0, x0, h, w, weak, lo_ratio, chroma, grad_min, tol, min_tex, keep
):  # pragma: no cover - compiled
    """`BackgroundSubtractor._faint_shadows_out` in one call on the (h, w) crop at (y0, x0):
    (h, w) uint8, 1 where a weak-only pixel (diff over round(weak * thresh), not over
    thresh, not fg, no fg within 2 pixels: not the person's blurred rim) is a faint
    shadow: darker than bg in every channel by a ratio in [lo_ratio, 1), the three within
    `chroma` of their mean, in an 8-connected region of such pixels of which at least
    `min_tex` have background texture (|Sobel x| + |Sobel y| of the channels' mean grey,
    times the ratio, >= grad_min) and at least `keep` of those show it in the image
    (|grad I - ratio grad B| <= tol ratio grad B). img, bg: (H, 3W) uint8 rows of the
    processing-scale frame and background; returns (mask, count)."""
    H = diff.shape[0]
    W = diff.shape[1]
    cand = np.zeros((h + 2, w + 2), np.uint8)  # 1 candidate, 2 labelled; border 0
    rat = np.zeros((h, w), np.float32)
    n = 0
    for y in range(h):
        yy = y0 + y
        for x in range(w):
            xx = x0 + x
            t = thresh[yy, xx]
            d = diff[yy, xx]
            if fg[yy, xx] != 0 or d > t or d <= min(int(np.rint(t * weak)), 255):
                continue
            r0 = (np.float32(img[yy, 3 * xx]) + 1) / (np.float32(bg[yy, 3 * xx]) + 1)
            r1 = (np.float32(img[yy, 3 * xx + 1]) + 1) / (np.float32(bg[yy, 3 * xx + 1]) + 1)
            r2 = (np.float32(img[yy, 3 * xx + 2]) + 1) / (np.float32(bg[yy, 3 * xx + 2]) + 1)
            hi = max(r0, r1, r2)
            low = min(r0, r1, r2)
            m = (r0 + r1 + r2) / 3
            if hi < 1 and low >= lo_ratio and max(hi - m, m - low) <= chroma:
                # not the person's blurred rim: no foreground within 2 pixels (the rim
                # would join the shadow to the outline and decide them together)
                near = False
                for v in range(max(yy - 2, 0), min(yy + 3, H)):
                    for u in range(max(xx - 2, 0), min(xx + 3, W)):
                        if fg[v, u] != 0:
                            near = True
                if near:
                    continue
                cand[y + 1, x + 1] = 1
                rat[y, x] = m
                n += 1
    out = np.zeros((h, w), np.uint8)
    if n == 0:
        return out, 0
    stack = np.empty(n, np.int64)
    region = np.empty(n, np.int64)
    dropped = 0
    for y in range(h):
        for x in range(w):
            if cand[y + 1, x + 1] != 1:
                continue
            cand[y + 1, x + 1] = 2
            top, size, tex, seen = 1, 0, 0, 0
            stack[0] = y * w + x
            while top:
                top -= 1
                q = stack[top]
                region[size] = q
                size += 1
                qy, qx = q // w, q % w
                # texture at (qy, qx): Sobel of the mean grey, image and background
                yy, xx = y0 + qy, x0 + qx
                gxi = gyi = gxb = gyb = np.float32(0)
                for dy in range(-1, 2):
                    v = min(max(yy + dy, 0), H - 1)
                    for dx in range(-1, 2):
                        if dx == 0 and dy == 0:
                            continue
                        u = min(max(xx + dx, 0), W - 1)
                        gi = (
                            np.float32(
                                np.int32(img[v, 3 * u]) + img[v, 3 * u + 1] + img[v, 3 * u + 2]
                            )
                            / 3
                        )
                        gb = (
                            np.float32(np.int32(bg[v, 3 * u]) + bg[v, 3 * u + 1] + bg[v, 3 * u + 2])
                            / 3
                        )
                        kx = dx * (2 - abs(dy))
                        ky = dy * (2 - abs(dx))
                        gxi += kx * gi
                        gyi += ky * gi
                        gxb += kx * gb
                        gyb += ky * gb
                gb_ = (abs(gxb) + abs(gyb)) * rat[qy, qx]
                if gb_ >= grad_min:
                    tex += 1
                    if abs(abs(gxi) + abs(gyi) - gb_) <= tol * gb_:
                        seen += 1
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        if cand[qy + 1 + dy, qx + 1 + dx] == 1:
                            cand[qy + 1 + dy, qx + 1 + dx] = 2
                            stack[top] = (qy + dy) * w + qx + dx
                            top += 1
            if tex >= min_tex and seen >= keep * tex:
                for i in range(size):
                    q = region[i]
                    out[q // w, q % w] = 1
                dropped += size
    return out, dropped


def _hysteresis_opencv(
    fg: NDArray[np.uint8], d: NDArray[np.uint8], thresh: NDArray[np.uint8], ratio: float
) -> NDArray[np.uint8]:
    """The OpenCV formulation of `_hysteresis` (its reference in the tests); fg, d, thresh:
    the crops themselves."""
    lo = cv2.multiply(thresh, ratio, dtype=cv2.CV_8U)
    weak = cv2.bitwise_and(
        cv2.compare(d, lo, cv2.CMP_GT), cv2.compare(cv2.blur(d, (3, 3)), lo, cv2.CMP_GT)
    )
    both = cv2.bitwise_or(weak, fg)
    n, lab = cv2.connectedComponents(both, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return fg
    keep = np.zeros(n, np.uint8)
    keep[lab[fg > 0]] = 255
    keep[0] = 0
    # what the weak pixels add, without the rims 1-2 pixels thin that a blurred edge
    # leaves around the person (the added regions that matter are parts of clothing)
    added = cv2.morphologyEx(cv2.subtract(keep[lab], fg), cv2.MORPH_OPEN, _SQUARE3)
    return cv2.bitwise_or(fg, added)


@njit(**_NJIT)
def _flood8(st, stack, top, into):  # pragma: no cover - compiled
    """The 8-connected flood of a state grid st (rows of st.shape[1], a border row and
    column all round that is never 1): pop the flat indices stack[:top], set each of
    their neighbours in state 1 to `into` and push it, until the stack is empty."""
    w = st.shape[1]
    while top:
        top -= 1
        y, x = divmod(stack[top], w)
        for v in range(y - 1, y + 2):
            for u in range(x - 1, x + 2):
                if st[v, u] == 1:
                    st[v, u] = into
                    stack[top] = v * w + u
                    top += 1


@njit(**_NJIT)
def _flood_floor(
    st, stack, top, rm, bg, ground, lo, hi, step, floor, v0
):  # pragma: no cover - compiled
    """The same-ratio join's flood (its NumPy formulation:
    `BackgroundSubtractor._floor_join_numpy`): st a state grid of rm's (h, w) crop with a
    border all round (2 joined, 1 a candidate, 0 neither), stack[:top] the joined pixels'
    flat indices. A candidate 8-adjacent to a joined pixel joins when its ratio rm lies in
    [lo, hi] (the shadow's own), or when the step is along the floor: its ratio within
    `step` of the joined pixel's and each channel of its background bg (h, w, 3) within
    `floor` levels of ground (3,), the floor's colour (floor < 0: off), in st's rows from
    v0 on (the feet's rows), sideways or down (never up: a dark leg above the feet, or its
    reflection in a shiny floor, continues the shadow's ratio smoothly). The joined set is
    what such steps reach, whatever the order of the stack."""
    w = st.shape[1]
    while top:
        top -= 1
        y, x = divmod(stack[top], w)
        ry = rm[y - 1, x - 1]
        for v in range(y - 1, y + 2):
            for u in range(x - 1, x + 2):
                if st[v, u] != 1:
                    continue
                r = rm[v - 1, u - 1]
                ok = lo <= r <= hi
                if not ok and floor >= 0 and v >= max(v0, y) and abs(r - ry) <= step:
                    ok = True
                    for c in range(3):
                        if abs(np.float32(bg[v - 1, u - 1, c]) - ground[c]) > floor:
                            ok = False
                if ok:
                    st[v, u] = 2
                    stack[top] = v * w + u
                    top += 1


@njit(**_NJIT)
def _select(v, k):  # pragma: no cover - compiled
    """The k-th smallest of v (1-D), partitioning v in place around it (Hoare's
    quickselect, middle pivot): v[:k] <= v[k] <= v[k + 1:]. (np.partition compiles ~10x
    slower.)"""
    lo, hi = 0, v.shape[0] - 1
    while lo < hi:
        pivot = v[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while v[i] < pivot:
                i += 1
            while v[j] > pivot:
                j -= 1
            if i <= j:
                v[i], v[j] = v[j], v[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return v[k]


#: the rows of a floor reflection (`shadow_reflection_margin`): at least this share of
#: their pixels are shadow candidates; the top `_REFLECTION_KEEP` of them stay (the soles
#: and toes at the contact row: with 0 the clip's toe landmarks off the mask went 139 ->
#: 152, with 2 they stay 139; docs/results/floor_reflection.txt)
_REFLECTION_SHARE = 0.9
_REFLECTION_KEEP = 2
#: ... and they fade with depth: the lower median ratio of the candidates of their bottom
#: half at least this over that of their top half (a reflection or contact shadow lightens
#: away from the contact row: on the shared clip 0.054 median, >= 0.02 in 93% of its
#: blocks; a shoe of the floor's hue under trousers too dark for a shadow is uniform, ~0)
_REFLECTION_FADE = 0.02


@njit(**_NJIT)
def _ratio_median(out, cand, rm, ys0, xs0, y0, y1, cand_only):  # pragma: no cover - compiled
    """The lower median of rm over the box rows [y0, y1) where out (at (ys0, xs0)) is set,
    and cand too when cand_only, and how many such pixels (0: the median is NaN)."""
    wb = cand.shape[1]
    n = 0
    for y in range(y0, y1):
        for x in range(wb):
            if out[ys0 + y, xs0 + x] and (not cand_only or cand[y, x]):
                n += 1
    if n == 0:
        return np.nan, 0
    v = np.empty(n, np.float32)
    n = 0
    for y in range(y0, y1):
        for x in range(wb):
            if out[ys0 + y, xs0 + x] and (not cand_only or cand[y, x]):
                v[n] = rm[y, x]
                n += 1
    return np.float64(_select(v, (n - 1) // 2)), n


@njit(
    "int64(uint8[:, ::1], uint8[:, ::1], float32[:, ::1], int64, int64, float64, float64)", **_NJIT
)
def _reflection(out, cand, rm, ys0, xs0, margin, share):  # pragma: no cover - compiled
    """The floor's reflection under the feet out of out (in place; its NumPy formulation:
    `BackgroundSubtractor._reflection_numpy`): cand, rm (hb, wb) the shadow candidates
    (conditions 1-2) and ratios of the band's box at (ys0, xs0) of out, the box's row 0 the
    band's top. The bottom rows of out in the box whose pixels are candidates for at least
    `share` of them (rows without pixels pass), up to but not including row 0, are the
    reflection when the lower median ratio of their candidates is at least `margin` over
    the lower median ratio of out's pixels in the box's rows above them; their candidates
    are then dropped, but in the top `_REFLECTION_KEEP` rows of them (the contact row:
    soles, toes). Needs 2 such rows and a row above. Returns the candidates of the rows."""
    hb, wb = cand.shape
    bot = -1
    for y in range(hb - 1, -1, -1):
        for x in range(wb):
            if out[ys0 + y, xs0 + x]:
                bot = y
                break
        if bot >= 0:
            break
    ya = bot + 1
    while ya > 0:
        n, c = 0, 0
        for x in range(wb):
            if out[ys0 + ya - 1, xs0 + x]:
                n += 1
                c += cand[ya - 1, x] > 0
        if n and c < share * n:
            break
        ya -= 1
    if ya == 0 or bot - ya + 1 < 2:
        return 0
    ra, na = _ratio_median(out, cand, rm, ys0, xs0, 0, ya, False)  # the legs above
    rb, nb = _ratio_median(out, cand, rm, ys0, xs0, ya, bot + 1, True)  # the rows' candidates
    if na == 0 or nb == 0 or rb < ra + margin:
        return 0
    # the fade: the bottom half of the rows against the top half (k // 2 rows each)
    half = (bot - ya + 1) // 2
    rt, nt = _ratio_median(out, cand, rm, ys0, xs0, ya, ya + half, True)
    rl, nl = _ratio_median(out, cand, rm, ys0, xs0, bot - half + 1, bot + 1, True)
    if nt == 0 or nl == 0 or rl < rt + _REFLECTION_FADE:
        return 0
    for y in range(ya + _REFLECTION_KEEP, bot + 1):
        for x in range(wb):
            if cand[y, x]:
                out[ys0 + y, xs0 + x] = 0
    return nb


@njit(
    "Tuple((uint8[:, ::1], boolean))(uint8[:, ::1], uint8[:, ::1], uint8[:, ::1], int64, int64,"
    " float64, float64, float64, float64, float64, int64, float64, int64, float64, float64, int64,"
    " float64)",
    **_NJIT,
)
def _shadows(  # pragma: no cover - compiled
    fg, img, bg, oy, ox, lo, hi, chroma, texture, band, spread, same, floor, fstep, rise, seed, refl
):
    """`BackgroundSubtractor._remove_shadows` but its final opening in one call (the
    OpenCV formulation: `BackgroundSubtractor._remove_shadows_opencv`): fg (h, w) the
    crop at (oy, ox) of the processing-scale frame img and background bg ((H, 3W) BGR
    rows). The photometry, texture and leg kernels as there; the enclosure test a 4-connected
    flood from the crop's border through non-core pixels (cv2.floodFill; run in fg's
    bounding box, beyond which every pixel is reached), the same-ratio
    growth a flood from the sure shadow through like pixels (8-connected: the components
    of cv2.connectedComponents that hold it). Returns (the new (h, w) crop, whether the
    opening is due: there were candidates; else the crop is fg itself)."""
    h, w = fg.shape
    top, bot, left, right = h, -1, w, -1  # fg's bounding box
    for y in range(h):
        row = fg[y]
        for x in range(w):
            if row[x]:
                top, bot, left = min(top, y), y, min(left, x)
                break
        for x in range(w - 1, -1, -1):
            if row[x]:
                right = max(right, x)
                break
    if bot < 0:
        return fg, False
    fh = bot - top + 1
    y0 = max(int(np.ceil(top + fh - band * fh)), 0)
    by0, by1, bx0, bx1 = h, -1, w, -1  # the band's foreground box
    for y in range(y0, h):
        row = fg[y]
        for x in range(w):
            if row[x]:
                by0, by1 = min(by0, y), y
                bx0, bx1 = min(bx0, x), max(bx1, x)
    if by1 < 0:
        return fg, False
    ys0, ys1 = y0, min(by1 + 3, h)
    xs0, xs1 = max(bx0 - 2, 0), min(bx1 + 3, w)
    hb, wb = ys1 - ys0, xs1 - xs0
    ib = np.empty((hb, wb, 3), np.uint8)
    bb = np.empty((hb, wb, 3), np.uint8)
    fb = np.empty((hb, wb), np.uint8)
    for y in range(hb):
        ri, rb = img[oy + ys0 + y], bg[oy + ys0 + y]
        for x in range(wb):
            k = 3 * (ox + xs0 + x)
            for c in range(3):
                ib[y, x, c] = ri[k + c]
                bb[y, x, c] = rb[k + c]
            fb[y, x] = fg[ys0 + y, xs0 + x]
    cand, rm = _shadow_photometry(ib, bb, fb, lo, hi, chroma)
    n = 0
    for y in range(hb):
        for x in range(wb):
            n += cand[y, x] > 0
    if texture > 0 and n:
        gi = np.empty((hb, wb), np.uint8)
        gb = np.empty((hb, wb), np.uint8)
        for y in range(hb):
            ri, rb = img[oy + ys0 + y, 3 * (ox + xs0) :], bg[oy + ys0 + y, 3 * (ox + xs0) :]
            oi, ob = gi[y], gb[y]
            for x in range(wb):
                oi[x] = _grey(ri[3 * x], ri[3 * x + 1], ri[3 * x + 2])
                ob[x] = _grey(rb[3 * x], rb[3 * x + 1], rb[3 * x + 2])
        _shadow_texture(gi, gb, rm, cand, texture)
        n = 0
        for y in range(hb):
            for x in range(wb):
                n += cand[y, x] > 0
    if n == 0:
        return fg, False
    # enclosure: non-core pixels (not fg, or a candidate) 4-connected to the crop's border.
    # Outside fg's bounding box every pixel is reached (a straight line of non-fg pixels
    # joins it to the border), so the flood runs in the box, from its border's non-core
    # pixels (a path from outside enters the box there): the same set, fewer pixels
    fh_, fw_ = bot - top + 1, right - left + 1
    free = np.empty((fh_, fw_), np.uint8)  # 1 non-core, 2 reached from the border
    for y in range(fh_):
        src, o = fg[top + y, left : right + 1], free[y]
        for x in range(fw_):
            o[x] = np.uint8(src[x] == 0)
    for y in range(min(hb, bot + 1 - ys0)):
        c_, o = cand[y], free[ys0 + y - top]
        for x in range(wb):
            if c_[x]:
                o[xs0 + x - left] = 1  # a candidate is in fg: in the box
    stack = np.empty(h * w, np.int64)
    sp = 0
    for y in range(fh_):
        for x in range(fw_):
            if (y == 0 or y == fh_ - 1 or x == 0 or x == fw_ - 1) and free[y, x] == 1:
                free[y, x] = 2
                stack[sp] = y * fw_ + x
                sp += 1
    while sp:
        sp -= 1
        y, x = divmod(stack[sp], fw_)
        if y > 0 and free[y - 1, x] == 1:
            free[y - 1, x] = 2
            stack[sp] = (y - 1) * fw_ + x
            sp += 1
        if y < fh_ - 1 and free[y + 1, x] == 1:
            free[y + 1, x] = 2
            stack[sp] = (y + 1) * fw_ + x
            sp += 1
        if x > 0 and free[y, x - 1] == 1:
            free[y, x - 1] = 2
            stack[sp] = y * fw_ + x - 1
            sp += 1
        if x < fw_ - 1 and free[y, x + 1] == 1:
            free[y, x + 1] = 2
            stack[sp] = y * fw_ + x + 1
            sp += 1
    drop = np.zeros((hb, wb), np.uint8)
    nd = 0
    for y in range(min(hb, bot + 1 - ys0)):
        for x in range(wb):
            if cand[y, x] and free[ys0 + y - top, xs0 + x - left] == 2:
                drop[y, x] = 255
                nd += 1
    if nd == 0:
        out = fg.copy()
        if refl > 0:
            _reflection(out, cand, rm, ys0, xs0, refl, _REFLECTION_SHARE)
        return out, True
    legs = _descend(fg[y0:], spread)
    reach = drop.copy()
    nd = 0
    for y in range(hb):
        for x in range(wb):
            if drop[y, x] and legs[ys0 - y0 + y, xs0 + x]:
                drop[y, x] = 0
            nd += drop[y, x] > 0
    if same > 0 and nd >= 20:
        vals = np.empty(nd, np.float32)
        i = 0
        for y in range(hb):
            for x in range(wb):
                if drop[y, x]:
                    vals[i] = rm[y, x]
                    i += 1
        # NumPy's median (float32; sorting would compile seconds longer)
        m = _select(vals, (nd - 1) // 2)
        if nd % 2 == 0:
            m = (m + vals[(nd - 1) // 2 + 1 :].min()) / np.float32(2.0)
        rs = np.float64(m)
        l32, h32 = np.float32(rs - same), np.float32(rs + same)
        # like (1): reach pixels of the shadow's ratio; the flood from drop (2) through them
        st = np.zeros((hb + 2, wb + 2), np.uint8)
        for y in range(hb):
            for x in range(wb):
                if drop[y, x]:
                    st[y + 1, x + 1] = 2
                    stack[sp] = (y + 1) * (wb + 2) + x + 1
                    sp += 1
                elif reach[y, x]:
                    st[y + 1, x + 1] = 1
        ground = np.zeros(3, np.float32)  # the floor's colour: the sure shadow's background
        v0 = hb + 2  # st's first row of the floor steps: none (off, or too small a shadow)
        if floor >= 0 and nd >= seed:
            for c in range(3):
                i = 0
                for y in range(hb):
                    for x in range(wb):
                        if drop[y, x]:
                            vals[i] = bb[y, x, c]
                            i += 1
                ground[c] = _select(vals, (nd - 1) // 2)
            v0 = int(np.ceil(bot - rise * fh)) - ys0 + 1
        _flood_floor(st, stack, sp, rm, bb, ground, l32, h32, np.float32(fstep), floor, v0)
        for y in range(hb):
            for x in range(wb):
                drop[y, x] = 255 if st[y + 1, x + 1] == 2 else 0
    out = fg.copy()
    for y in range(hb):
        for x in range(wb):
            if drop[y, x]:
                out[ys0 + y, xs0 + x] = 0
    if refl > 0:
        _reflection(out, cand, rm, ys0, xs0, refl, _REFLECTION_SHARE)
    return out, True


@njit("uint8[:, ::1](uint8[:, ::1], uint8[:, ::1], int32[:, ::1])", **_NJIT)
def _bridges(fg, big, parts):  # pragma: no cover - compiled
    """`BackgroundSubtractor._bridge`'s selection in one call (its formulation:
    `_bridge_opencv`): the pixels the closing `big` adds to fg (h, w), split into
    8-connected pieces (a flood fill), and those pieces 8-adjacent to two or more of
    fg's parts (labels `parts`) joined to fg; returns the new (h, w) mask."""
    h, w = fg.shape
    piece = np.zeros((h, w), np.int32)  # 0: not added, -1: added, unlabelled; k > 0
    for y in range(h):
        for x in range(w):
            if big[y, x] and not fg[y, x]:
                piece[y, x] = -1
    stack = np.empty(h * w, np.int64)
    first = np.zeros(h * w + 1, np.int32)  # a part touching each piece
    multi = np.zeros(h * w + 1, np.bool_)  # and another one
    k = 0
    for y in range(h):
        for x in range(w):
            if piece[y, x] != -1:
                continue
            k += 1
            piece[y, x] = k
            stack[0] = y * w + x
            top = 1
            while top:
                top -= 1
                v0, u0 = divmod(stack[top], w)
                for v in range(max(v0 - 1, 0), min(v0 + 2, h)):
                    for u in range(max(u0 - 1, 0), min(u0 + 2, w)):
                        q = piece[v, u]
                        if q == -1:
                            piece[v, u] = k
                            stack[top] = v * w + u
                            top += 1
                        lab = parts[v, u]
                        if lab > 0:
                            if first[k] == 0:
                                first[k] = lab
                            elif first[k] != lab:
                                multi[k] = True
    out = fg.copy()
    for y in range(h):
        for x in range(w):
            q = piece[y, x]
            if q > 0 and multi[q]:
                out[y, x] = 255
    return out


@njit("int64(uint8[:, ::1], uint8[:, ::1], int64, int64, float64, int64)", **_NJIT)
def _rim(person, diff, y0, x0, ratio, radius):  # pragma: no cover - compiled
    """`BackgroundSubtractor._trim_rim` in one call (its OpenCV formulation:
    `_trim_rim_opencv`): clear (in place) the pixels of person (h, w) uint8 0/255, the crop
    at (y0, x0) of the processing-scale difference image diff, that have a 0 among their
    8 neighbours (outside the crop counts as 0) and whose difference is below ratio times
    the largest difference of person's pixels within the (2 radius + 1)^2 window (float32,
    as the formulation); unless that would clear them all. Returns the pixels cleared."""
    h, w = person.shape
    r32 = np.float32(ratio)
    # the mask with a 0 border (the 8-neighbour test without border branches), the
    # masked differences with `radius` zero columns each side, and their row-wise window
    # maxima: the window's maximum is then the column maximum of 2 radius + 1 of them
    pad = np.zeros((h + 2, w + 2), np.uint8)
    md = np.zeros((h, w + 2 * radius), np.uint8)
    rmax = np.empty((h, w), np.uint8)
    for y in range(h):
        src, dst, d, m, o = person[y], pad[y + 1], diff[y0 + y, x0 : x0 + w], md[y], rmax[y]
        for x in range(w):
            dst[x + 1] = src[x]
            m[x + radius] = d[x] & src[x]
        for x in range(w):
            o[x] = m[x]
        for k in range(1, 2 * radius + 1):
            for x in range(w):
                o[x] = max(o[x], m[x + k])
    n = area = 0
    for y in range(h):
        a, b, c, d, out = pad[y], pad[y + 1], pad[y + 2], diff[y0 + y, x0 : x0 + w], person[y]
        v0, v1 = max(y - radius, 0), min(y + radius + 1, h)
        for x in range(w):
            if b[x + 1] == 0:
                continue
            area += 1
            if a[x] & a[x + 1] & a[x + 2] & b[x] & b[x + 2] & c[x] & c[x + 1] & c[x + 2]:
                continue
            top = rmax[v0, x]
            for v in range(v0 + 1, v1):
                top = max(top, rmax[v, x])
            if np.float32(d[x]) < np.float32(top) * r32:
                out[x] = 0  # the tests read pad, the mask as it was
                n += 1
    if n == area:  # never the whole blob
        for y in range(h):
            src, out = pad[y + 1], person[y]
            for x in range(w):
                out[x] = src[x + 1]
        return 0
    return n


@njit("uint8[:, ::1](uint8[:, ::1], int64, int64, int64, int64, int64[::1])", **_NJIT)
def _dilate_runs(crop, cy, cx, bh, bw, half):  # pragma: no cover - compiled
    """cv2.dilate of the (bh, bw) box that holds `crop` at (cy, cx) and zeros elsewhere, by
    a structuring element of k = len(half) rows whose row i is the run of columns
    c - half[i] .. c + half[i] (c = k // 2: anchored at its centre; half[i] < 0: an empty
    row), as `_ellipse`'s are; OpenCV's default border (the outside left out).

    The box's rows are padded by R + 1 zero columns each side (R = max(half)) and laid end
    to end: a maximum over 2 d + 1 neighbours of the flat array, d <= R, is then the row's
    own at every box column, so each row maximum H_d (all rows at once) is one long pass
    from H_(d - 1), and the box the maximum over the element's rows of H_half[i] shifted
    by whole rows, one long pass each (the box's rows are short: loops along them would
    run mostly in their unvectorised remainders)."""
    k = half.shape[0]
    c = k // 2
    R = 0
    for i in range(k):
        R = max(R, half[i])
    ch, cw = crop.shape
    W = bw + 2 * R + 2
    n = ch * W
    H = np.zeros((R + 1, n), np.uint8)  # H[d]: the crop rows' maxima over 2 d + 1 columns
    for y in range(ch):
        src, o = crop[y], H[0, y * W + R + 1 + cx : y * W + R + 1 + cx + cw]
        for x in range(cw):
            o[x] = src[x]
    for d in range(1, R + 1):
        a, o = H[d - 1], H[d, 1 : n - 1]
        lft, mid, rgt = a[0 : n - 2], a[1 : n - 1], a[2:n]
        for j in range(n - 2):
            o[j] = max(max(lft[j], mid[j]), rgt[j])
    m = np.zeros(bh * W, np.uint8)  # the box, rows padded as H's
    for i in range(k):
        if half[i] < 0:
            continue
        # box row y reads crop row v = y + i - c - cy
        y0, y1 = max(0, cy + c - i), min(bh, ch + cy + c - i)
        if y1 <= y0:
            continue
        a = H[half[i], (y0 + i - c - cy) * W : (y1 + i - c - cy) * W]
        o = m[y0 * W : y1 * W]
        for j in range((y1 - y0) * W):
            o[j] = max(o[j], a[j])
    out = np.empty((bh, bw), np.uint8)
    for y in range(bh):
        src, o = m[y * W + R + 1 : y * W + R + 1 + bw], out[y]
        for x in range(bw):
            o[x] = src[x]
    return out


def _runs(se: NDArray[np.uint8]) -> NDArray[np.int64]:
    """The half-widths of the rows of a structuring element whose rows are runs centred on
    its middle column (`_ellipse`'s: `_dilate_runs`), -1 for an empty row."""
    k = se.shape[1]
    half = np.full(se.shape[0], -1, np.int64)
    for i, row in enumerate(se > 0):
        on = np.flatnonzero(row)
        if on.size:
            half[i] = k // 2 - on[0]
            expect = np.zeros(k, bool)
            expect[on[0] : k - on[0]] = True
            if not np.array_equal(row, expect):
                raise ValueError("structuring element rows must be centred runs")
    return half


def _shadow_photometry_numpy(
    img: NDArray[np.uint8], bg: NDArray[np.uint8], fg: NDArray[np.uint8], lo, hi, chroma
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """The NumPy formulation of `_shadow_photometry` (its reference in the tests)."""
    r = (img.astype(np.float32) + np.float32(1.0)) / (bg.astype(np.float32) + np.float32(1.0))
    rm = (r[:, :, 0] + r[:, :, 1] + r[:, :, 2]) * np.float32(1.0 / 3.0)
    dev = np.abs(r - rm[:, :, None]).max(axis=2)
    ok = (fg > 0) & (rm >= np.float32(lo)) & (rm <= np.float32(hi))
    ok &= dev <= np.float32(chroma) * rm
    return ok.astype(np.uint8) * 255, rm


def _guided_coefficients(
    guide: NDArray[np.uint8], p: NDArray[np.uint8], r: int, eps: float
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Window-averaged linear coefficients of the grey-guide guided filter.

    He, Sun & Tang 2010 (eqs. 5-8): in each (2r+1)^2 window, p ~ a * I + b with
    a = cov(I, p) / (var(I) + eps), b = mean(p) - a * mean(I); the filter output is
    q = mean(a) * I + mean(b). guide, p: (h, w) uint8 (scaled to 0..1). Returns
    (mean(a), mean(b)), float32 (h, w) each; computing them on a subsampled image and
    upsampling them is the "fast guided filter" (He & Sun 2015). Computed on the 0..255
    values as they are (eps scaled by 255^2: the same a, and b and q in 0..255 units),
    the box means straight from uint8 (cv2.boxFilter / sqrBoxFilter to float32).
    """
    k = (2 * r + 1, 2 * r + 1)
    f32, refl = cv2.CV_32F, cv2.BORDER_REFLECT
    mI = cv2.boxFilter(guide, f32, k, borderType=refl)
    mP = cv2.boxFilter(p, f32, k, borderType=refl)
    cov = cv2.boxFilter(cv2.multiply(guide, p, dtype=f32), -1, k, borderType=refl)
    var = cv2.sqrBoxFilter(guide, f32, k, borderType=refl)
    cov -= mI * mP
    var -= mI * mI
    var += np.float32(eps * 255.0 * 255.0)
    a = np.divide(cov, var, out=cov)
    mP -= a * mI  # b
    return cv2.boxFilter(a, -1, k, borderType=refl), cv2.boxFilter(mP, -1, k, borderType=refl)


@njit(inline="always", **_NJIT)
def _reflect(i, n):  # pragma: no cover - compiled
    """Index i of an axis of length n with OpenCV's BORDER_REFLECT (fedcba|abcdef|fedcba)."""
    if n == 1:
        return 0
    while i < 0 or i >= n:
        i = -i - 1 if i < 0 else 2 * n - 1 - i
    return i


@njit(**_NJIT)
def _box_sum(q, r, c):  # pragma: no cover - compiled
    """Sums over (2r+1)^2 windows with BORDER_REFLECT (cv2.boxFilter without the
    normalisation) of each of the c channels of q (h, w * c) (interleaved: several images
    in one pass, longer rows), in q's dtype: running sums down the columns, then each
    row's window sums on the row padded by reflection (loops along contiguous rows)."""
    h, wc = q.shape
    w = wc // c
    k = 2 * r + 1
    col = np.zeros(wc, q.dtype)
    for d in range(-r, r + 1):
        row = q[_reflect(d, h)]
        for i in range(wc):
            col[i] += row[i]
    pad = np.empty((w + 2 * r) * c, q.dtype)
    out = np.zeros((h, wc), q.dtype)
    for y in range(h):
        if y > 0:
            add, sub = q[_reflect(y + r, h)], q[_reflect(y - r - 1, h)]
            for i in range(wc):
                col[i] += add[i] - sub[i]
        mid = pad[r * c : r * c + wc]
        for i in range(wc):
            mid[i] = col[i]
        for j in range(r):
            for ch in range(c):
                pad[(r - 1 - j) * c + ch] = col[_reflect(-1 - j, w) * c + ch]
                pad[(r + w + j) * c + ch] = col[_reflect(w + j, w) * c + ch]
        o = out[y]
        for d in range(k):
            pd = pad[d * c : d * c + wc]
            for i in range(wc):
                o[i] += pd[i]
    return out


@intrinsic
def _prefetch(typingctx, arr, i, j):  # pragma: no cover - compiled
    """Ask the CPU to fetch the cache line of the 2-D array's element [i, j] (llvm.prefetch:
    a read, kept close; no load, no fault, no effect on any value)."""
    if not isinstance(arr, types.Array) or arr.ndim != 2:
        return None

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        inds = [
            context.cast(builder, v, t, types.intp) for v, t in zip(args[1:], signature.args[1:])
        ]
        ptr = cgutils.get_item_pointer2(
            context,
            builder,
            data=ary.data,
            shape=cgutils.unpack_tuple(builder, ary.shape),
            strides=cgutils.unpack_tuple(builder, ary.strides),
            layout=aryty.layout,
            inds=inds,
            wraparound=False,
            boundscheck=False,
        )
        i8p, i32 = llvm_ir.IntType(8).as_pointer(), llvm_ir.IntType(32)
        fnty = llvm_ir.FunctionType(llvm_ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(arr, i, j), codegen


@njit(
    "Tuple((uint8[:, ::1], int64, int64, int64, int64, int64, int64, int64))"
    "(uint8[:, ::1], int64, int64, uint8[:, ::1], uint8[:, ::1], int64, int64, uint8[::1],"
    " float64, int64, float64, float64)",
    **_NJIT,
)
def _refine_mask(crop, ox, oy, small, image, W, C, lut, s, r, eps, thr):  # pragma: no cover
    """`BackgroundSubtractor._refined`'s mask in one call (its OpenCV formulation:
    `_refine_mask_opencv`): the guided-filter coefficients of the person crop (ch, cw)
    uint8 0/255 at (ox, oy) against the grey processing-scale frame `small` (h, C w)
    (window sums in int32, exact; coefficients in float64), bilinearly upsampled
    (separably: along the rows onto the full-res columns, then between two rows;
    replicated borders) onto the full-res box around the person and applied to the grey
    full-res frame `image` of width W: with C = 3 both are BGR frames, (H, 3W) and (h,
    3w) (2-D rows of B, G, R bytes: ~3x faster to read than (h, w, 3) arrays in compiled
    loops), with C = 1 the decoder's luma at both scales (full-res rows (H, >= W)) and
    `lut` taking luma to grey (`Frame.guide`: no full-frame BGR conversion; lut unused
    with C = 3); s = processing / full scale.
    Returns (person (Y1 - Y0, X1 - X0) uint8 0/255, X0, Y0, and the person's bounding box
    rx, ry, rw, rh in the box and its pixel count); the crop must hold a foreground pixel."""
    ch, cw = crop.shape
    H = image.shape[0]
    # the person's box in the crop (rows and columns holding foreground)
    by0, by1, bx0, bx1 = ch, -1, cw, -1
    for y in range(ch):
        row = crop[y]
        for x in range(cw):
            if row[x]:
                by0, by1 = min(by0, y), y
                bx0, bx1 = min(bx0, x), max(bx1, x)
    inv = 1.0 / s
    m = int(np.ceil(2 * inv)) + 1  # the upsampled mask reaches <= 1 small pixel out
    X0 = max(int(np.floor((ox + bx0) * inv)) - m, 0)
    Y0 = max(int(np.floor((oy + by0) * inv)) - m, 0)
    X1 = min(int(np.ceil((ox + bx1 + 1) * inv)) + m, W)
    Y1 = min(int(np.ceil((oy + by1 + 1) * inv)) + m, H)
    bw, bh = X1 - X0, Y1 - Y0
    # the full-res rows the box reads, fetched into the cache while the coefficients are
    # computed (the decoder wrote the frame a while ago; ~15 us of stalls less per 720p call)
    for y in range(Y0, Y1):
        for x in range(C * X0, C * X1, 64):
            _prefetch(image, y, x)
        _prefetch(image, y, C * X1 - 1)
    # I, P, I * P, I * I interleaved: their window sums in one pass
    Q = np.empty((ch, 4 * cw), np.int32)
    for y in range(ch):
        row, src, qy = crop[y], small[oy + y, C * ox : C * (ox + cw)], Q[y]
        for x in range(cw):
            if C == 3:
                i = _grey(src[3 * x], src[3 * x + 1], src[3 * x + 2])
            else:
                i = np.int32(lut[src[x]])
            p = np.int32(255) if row[x] else np.int32(0)
            qy[4 * x], qy[4 * x + 1], qy[4 * x + 2], qy[4 * x + 3] = i, p, i * p, i * i
    S = _box_sum(Q, r, 4)
    n = 1.0 / ((2 * r + 1) * (2 * r + 1))
    e = eps * 255.0 * 255.0
    ab = np.empty((ch, 2 * cw))  # a, b interleaved
    for y in range(ch):
        sy, oy_ = S[y], ab[y]
        for x in range(cw):
            mi, mp = sy[4 * x] * n, sy[4 * x + 1] * n
            ay = (sy[4 * x + 2] * n - mi * mp) / (sy[4 * x + 3] * n - mi * mi + e)
            oy_[2 * x] = ay
            oy_[2 * x + 1] = mp - ay * mi
    mab = _box_sum(ab, r, 2)
    # along the rows: every crop row's coefficients at the box's columns (pixel centres:
    # small = (full + 0.5) * s - 0.5, in crop coordinates)
    c0 = np.empty(bw, np.int64)
    c1 = np.empty(bw, np.int64)
    w0 = np.empty(bw)
    w1 = np.empty(bw)
    for x in range(bw):
        u = (X0 + x + 0.5) * s - 0.5 - ox
        f = np.floor(u)
        c0[x], c1[x] = min(max(int(f), 0), cw - 1), min(max(int(f) + 1, 0), cw - 1)
        w1[x] = (u - f) * n  # n: the window sums' normalisation
        w0[x] = n - w1[x]
    hA = np.empty((ch, bw), np.float32)
    hB = np.empty((ch, bw), np.float32)
    # (only the crop rows the box's rows read: from the first one's r0 to the last one's r1)
    ra = min(max(int(np.floor((Y0 + 0.5) * s - 0.5 - oy)), 0), ch - 1)
    rb = min(max(int(np.floor((Y1 - 0.5) * s - 0.5 - oy)) + 1, 0), ch - 1)
    for y in range(ra, rb + 1):
        rab, oa, ob = mab[y], hA[y], hB[y]
        for x in range(bw):
            j0, j1 = 2 * c0[x], 2 * c1[x]
            oa[x] = rab[j0] * w0[x] + rab[j1] * w1[x]
            ob[x] = rab[j0 + 1] * w0[x] + rab[j1 + 1] * w1[x]
    t = np.float32(255.0 * thr)
    person = np.empty((bh, bw), np.uint8)
    cols = np.zeros(bw, np.uint8)
    g = np.empty(bw, np.float32)  # the row's grey, its coefficients A and B
    A = np.empty(bw, np.float32)
    B = np.empty(bw, np.float32)
    lutf = np.empty(256, np.float32)
    for i in range(256):
        lutf[i] = np.float32(lut[i])
    ry0, ry1, area = bh, -1, 0
    for y in range(bh):
        v = (Y0 + y + 0.5) * s - 0.5 - oy
        f = np.floor(v)
        r0, r1 = min(max(int(f), 0), ch - 1), min(max(int(f) + 1, 0), ch - 1)
        fy = np.float32(v - f)
        gy = np.float32(1.0) - fy
        a0, a1, b0, b1 = hA[r0], hA[r1], hB[r0], hB[r1]
        src, out = image[Y0 + y, C * X0 : C * X1], person[y]
        if C == 3:
            for x in range(bw):
                g[x] = np.float32(_grey(src[3 * x], src[3 * x + 1], src[3 * x + 2]))
        else:
            for x in range(bw):
                g[x] = lutf[src[x]]
        for x in range(bw):
            A[x] = a0[x] * gy + a1[x] * fy
        for x in range(bw):
            B[x] = b0[x] * gy + b1[x] * fy
        cnt = 0
        for x in range(bw):
            o = np.uint8(g[x] * A[x] + B[x] > t)
            out[x] = o * np.uint8(255)
            cnt += np.int64(o)
        if cnt:
            area += cnt
            ry0, ry1 = min(ry0, y), y
            for x in range(bw):
                cols[x] |= out[x]
    if area == 0:
        return person, X0, Y0, 0, 0, 0, 0, 0
    rx0, rx1 = 0, bw - 1
    while not cols[rx0]:
        rx0 += 1
    while not cols[rx1]:
        rx1 -= 1
    return person, X0, Y0, rx0, ry0, rx1 - rx0 + 1, ry1 - ry0 + 1, area


def _refine_mask_opencv(
    crop: NDArray[np.uint8],
    ox: int,
    oy: int,
    small: NDArray[np.uint8],
    image: NDArray[np.uint8],
    s: float,
    r: int,
    eps: float,
    thr: float,
) -> tuple[NDArray[np.uint8], int, int, NDArray[np.float32]]:
    """The OpenCV formulation of `_refine_mask` (its reference in the tests): (person, X0,
    Y0, q), q the filter's output (0..255 units) on the box, float32."""
    H, W = image.shape[:2]
    inv = 1.0 / s
    ch, cw = crop.shape
    g_small = cv2.cvtColor(small[oy : oy + ch, ox : ox + cw], cv2.COLOR_BGR2GRAY)
    ma, mb = _guided_coefficients(g_small, crop, r, eps)
    bx, by, bw, bh = cv2.boundingRect(crop)
    m = int(np.ceil(2 * inv)) + 1
    X0 = max(int(np.floor((ox + bx) * inv)) - m, 0)
    Y0 = max(int(np.floor((oy + by) * inv)) - m, 0)
    X1 = min(int(np.ceil((ox + bx + bw) * inv)) + m, W)
    Y1 = min(int(np.ceil((oy + by + bh) * inv)) + m, H)
    M = np.array(
        [[s, 0.0, (X0 + 0.5) * s - 0.5 - ox], [0.0, s, (Y0 + 0.5) * s - 0.5 - oy]],
        np.float64,
    )
    size = (X1 - X0, Y1 - Y0)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    A = cv2.warpAffine(ma, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
    B = cv2.warpAffine(mb, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
    guide = cv2.cvtColor(image[Y0:Y1, X0:X1], cv2.COLOR_BGR2GRAY)
    q = cv2.multiply(guide, A, dtype=cv2.CV_32F)
    q += B  # in 0..255 units
    return cv2.compare(q, 255.0 * thr, cv2.CMP_GT), X0, Y0, q


def _agrees(a: NDArray[np.uint8], b: NDArray[np.uint8], tol: int) -> NDArray[np.bool_]:
    """(h, w) True where two (h, w, 3) uint8 images differ by <= tol in every channel."""
    d = cv2.absdiff(a, b)
    return cv2.max(cv2.max(d[:, :, 0], d[:, :, 1]), d[:, :, 2]) <= tol


@njit("UniTuple(uint8[:, ::1], 3)(uint8[:, ::1], float64, uint8[:, ::1], uint8[:, ::1])", **_NJIT)
def _detect(img, alpha, mean, thresh):  # pragma: no cover - compiled
    """`_RunningGaussian.detect` of the frame divided by its gain in one pass (the OpenCV
    formulation: `_detect_opencv`): img, mean (h, 3w) BGR rows (the frame, the model's
    mean as uint8), thresh (h, w). Returns (the frame scaled by alpha (rounded, saturated;
    alpha = 1: img itself), the largest channel difference (h, w), the foreground 0/255)."""
    h, w = thresh.shape
    scaled = alpha != 1.0
    out = np.empty_like(img) if scaled else img
    diff = np.empty((h, w), np.uint8)
    fg = np.empty((h, w), np.uint8)
    a = np.float32(alpha)
    ad = np.empty(3 * w, np.uint8)  # |frame - mean| of a row's bytes
    for y in range(h):
        src, m, o, t, dr, fr = img[y], mean[y], out[y], thresh[y], diff[y], fg[y]
        if scaled:
            for i in range(3 * w):
                o[i] = np.uint8(min(np.rint(np.float32(src[i]) * a), np.float32(255.0)))
        for i in range(3 * w):
            p, q = o[i], m[i]
            ad[i] = max(p, q) - min(p, q)
        for x in range(w):
            d = max(max(ad[3 * x], ad[3 * x + 1]), ad[3 * x + 2])
            dr[x] = d
            fr[x] = np.uint8(255) * np.uint8(d > t[x])
    return out, diff, fg


def _detect_opencv(
    img: NDArray[np.uint8], alpha: float, mean: NDArray[np.uint8], thresh: NDArray[np.uint8]
) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]]:
    """The OpenCV formulation of `_detect` (its reference in the tests); (h, w, 3) images."""
    small = img if alpha == 1.0 else cv2.convertScaleAbs(img, alpha=alpha)
    b, g, r = cv2.split(cv2.absdiff(small, mean))
    diff = cv2.max(cv2.max(b, g), r)
    return small, diff, cv2.compare(diff, thresh, cv2.CMP_GT)


@njit("float64(uint8[:, ::1], float32[:, ::1])", **_NJIT)
def _grid_gain(img, ref):  # pragma: no cover - compiled
    """`BackgroundSubtractor._alpha`'s gain in one call: the median (NumPy's: the mean of
    the two middle values, in float32; `_select`) of (frame + 1) / ref over the grid of every 8th
    pixel from (2, 2) of img (h, 3w) BGR rows, all channels; ref (gh, 3 gw) the reference
    grid (+ 1); clipped to [0.5, 2]."""
    gh, gw3 = ref.shape
    v = np.empty(gh * gw3, np.float32)
    one = np.float32(1.0)
    for i in range(gh):
        row, rr = img[2 + 8 * i], ref[i]
        for j in range(gw3 // 3):
            for c in range(3):
                k = 3 * j + c
                v[i * gw3 + k] = (np.float32(row[3 * (2 + 8 * j) + c]) + one) / rr[k]
    n = v.shape[0]
    k = (n - 1) // 2
    m = _select(v, k)  # v[:k] <= v[k] <= v[k + 1:]
    if n % 2 == 0:
        m = (m + v[k + 1 :].min()) / np.float32(2.0)
    return min(max(np.float64(m), 0.5), 2.0)


def _ghost_energies_opencv(
    img: NDArray[np.uint8],
    bg: NDArray[np.uint8],
    fg: NDArray[np.uint8],
    labels: NDArray[np.int32],
    cand: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The OpenCV formulation of `_ghost_energies` (its reference in the tests); img, bg:
    the (h, w, 3) crops themselves."""
    band = cv2.morphologyEx(fg, cv2.MORPH_GRADIENT, _SQUARE3) > 0
    lab = labels[band]
    keep = cand[lab]
    lab = lab[keep]
    n = cand.shape[0]
    ef, eb = (np.bincount(lab, weights=_gradient(im)[band][keep], minlength=n) for im in (img, bg))
    return ef, eb


@njit("Tuple((float32[:, ::1], float32[:, ::1]))(uint8[:, :, ::1], int64)", **_NJIT)
def _lasting(stack, tol):  # pragma: no cover - compiled
    """`_RunningGaussian.prime`'s background in one pass (its NumPy formulation:
    `_lasting_numpy`, equal to the bit): stack (k, h, 3w) BGR rows of the k samples ->
    (mean (h, 3w) float32 BGR rows, mean deviation (h, w) float32). Per pixel each pair's
    agreement (largest channel difference <= tol) is computed once (it is symmetric:
    k (k - 1) / 2 comparisons instead of the formulation's k^2 full-image passes), with
    each sample's first and last agreeing sample and its support on the way."""
    k, h, w3 = stack.shape
    w = w3 // 3
    mean = np.empty((h, w3), np.float32)
    dev = np.empty((h, w), np.float32)
    P = np.empty((k, 3, w), np.int32)  # one row of every sample, planar
    first = np.empty((k, w), np.int32)
    last = np.empty((k, w), np.int32)
    support = np.empty((k, w), np.int32)
    half = k // 2
    t = np.int32(tol)
    for y in range(h):
        for i in range(k):
            row = stack[i, y]
            for x in range(w):
                P[i, 0, x], P[i, 1, x], P[i, 2, x] = row[3 * x], row[3 * x + 1], row[3 * x + 2]
                first[i, x], last[i, x], support[i, x] = i, i, 1
        # each pair once, along the row (vectorised): i ascends, so the first agreeing i
        # of j is the smallest; j ascends, so the last agreeing j of i is the largest
        for i in range(k):
            bi, gi, ri = P[i, 0], P[i, 1], P[i, 2]
            si, li = support[i], last[i]
            for j in range(i + 1, k):
                bj, gj, rj = P[j, 0], P[j, 1], P[j, 2]
                sj, fj = support[j], first[j]
                miss = np.int32(i + k)
                for x in range(w):
                    d = max(abs(bj[x] - bi[x]), abs(gj[x] - gi[x]), abs(rj[x] - ri[x]))
                    ok = np.int32(d <= t)
                    si[x] += ok
                    sj[x] += ok
                    li[x] = max(li[x], ok * np.int32(j))
                    fj[x] = min(fj[x], miss - ok * np.int32(k))
        for x in range(w):
            # the winner: the longest steady span (ties: the largest support, then the
            # first sample)
            top, choice = -1, 0
            for i in range(k):
                span = last[i, x] - first[i, x]
                score = span * (k + 1) + support[i, x]
                if 2 * support[i, x] < span + 1:
                    score = -1
                if score > top:
                    top, choice = score, i
            # the first sample wherever its value is seen in the second half (or none won)
            late = False
            for j in range(half, k):
                d = max(
                    abs(P[j, 0, x] - P[0, 0, x]),
                    abs(P[j, 1, x] - P[0, 1, x]),
                    abs(P[j, 2, x] - P[0, 2, x]),
                )
                late = late or d <= t
            if late or top < 0:
                choice = 0
            sb = sg = sr = sd = n = 0
            mb, mg, mr = P[choice, 0, x], P[choice, 1, x], P[choice, 2, x]
            for j in range(k):
                pb, pg, pr = P[j, 0, x], P[j, 1, x], P[j, 2, x]
                d = max(abs(pb - mb), abs(pg - mg), abs(pr - mr))
                if d <= t:
                    sb += pb
                    sg += pg
                    sr += pr
                    sd += d
                    n += 1
            n = max(n, 1)
            mean[y, 3 * x] = np.float32(sb / n)
            mean[y, 3 * x + 1] = np.float32(sg / n)
            mean[y, 3 * x + 2] = np.float32(sr / n)
            dev[y, x] = np.float32(sd / n)
    return mean, dev


def _lasting_numpy(
    stack: NDArray[np.uint8], tol: int
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """The NumPy formulation of `_lasting` (its reference in the tests): stack (k, h, w, 3)
    -> (mean (h, w, 3) float32, dev (h, w) float32)."""
    S = stack.astype(np.int16)
    k = len(S)
    best = np.full(S.shape[1:3], -1, np.int32)
    pick = np.zeros(S.shape[1:3], np.int16)
    agree = np.empty((k, *S.shape[1:3]), bool)
    for i in range(k):
        for j in range(k):  # (k, h, w); sample i agrees with itself
            agree[j] = _agrees(stack[i], stack[j], tol)
        first = agree.argmax(axis=0).astype(np.int32)
        last = (k - 1) - agree[::-1].argmax(axis=0).astype(np.int32)
        support = np.count_nonzero(agree, axis=0).astype(np.int32)
        score = (last - first) * (k + 1) + support
        # only a steady value (agreeing in at least half of its time span) can be the
        # scene: a person walking through gives shifting values
        score[2 * support < last - first + 1] = -1
        better = score > best
        best[better] = score[better]
        pick[better] = i
    # the first sample is the scene wherever its value is still seen in the second half
    # of the clip (an empty start); elsewhere something stood there only at the start
    first_seen_late = (np.abs(S[k // 2 :] - S[0]).max(axis=3) <= tol).any(axis=0)
    pick[first_seen_late | (best < 0)] = 0
    mode = np.take_along_axis(S, pick[None, :, :, None].astype(np.intp), axis=0)[0]
    d = np.abs(S - mode).max(axis=3)
    close = d <= tol
    n = np.maximum(close.sum(axis=0), 1)[:, :, None]
    mean = ((S * close[..., None]).sum(axis=0) / n).astype(np.float32)
    dev = ((d * close).sum(axis=0) / n[:, :, 0]).astype(np.float32)
    return mean, dev


class _RunningGaussian:
    """One Gaussian per pixel: mean (h, w, 3) and mean absolute deviation (h, w) of the
    largest channel difference, float32, learned by exponential forgetting
    (cv2.accumulateWeighted) only where a mask allows (the selective update)."""

    def __init__(self, cfg: BackgroundConfig) -> None:
        self.k = 1.25 * float(np.sqrt(cfg.var_threshold))
        self.lo, self.hi = cfg.min_difference, cfg.max_difference
        self.mean: NDArray[np.float32] | None = None
        self.dev: NDArray[np.float32] | None = None
        self.mean_u8: NDArray[np.uint8] | None = None
        self._thresh: NDArray[np.uint8] | None = None
        self._diff: NDArray[np.uint8] | None = None

    def _refresh(self) -> None:
        assert self.mean is not None and self.dev is not None
        self.mean_u8 = cv2.convertScaleAbs(self.mean)
        t = cv2.convertScaleAbs(self.dev, alpha=self.k)
        self._thresh = cv2.min(cv2.max(t, int(self.lo)), int(self.hi))

    def prime(self, stack: NDArray[np.uint8], tol: int = 25) -> None:
        """Start from the most lasting value of (S, h, w, 3) samples spread over the clip.

        Per pixel, the sample whose group of agreeing samples (largest channel difference
        <= tol) spans the longest time (first to last agreeing sample; ties: the largest
        group) and is steady (agrees in at least half of that span) wins: the scene is seen
        before, between and after the person's passes, a
        person standing still or walking through only for a while. The mean of the group
        is the background, their mean deviation the noise. Except where the first sample's
        value is seen again in the second half of the samples: there the first sample is
        the scene (an empty start; a walk towards the camera covers the middle of the
        picture in most samples, which would defeat a median or a mode).
        """
        k, h, w = stack.shape[:3]
        # compiled (`_lasting`): 40 samples at 320 x 180 cost ~0.45 s CPU in the NumPy
        # formulation (`_lasting_numpy`), the bulk of a file's priming
        mean, dev = _lasting(np.ascontiguousarray(stack).reshape(k, h, -1), int(tol))
        self.mean = mean.reshape(h, w, 3)
        self.dev = dev
        self._refresh()

    def detect(self, img: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """(h, w) uint8 foreground 0/255 of a frame; the first frame starts the model."""
        if self.mean is None:
            self.mean = img.astype(np.float32)
            self.dev = np.full(img.shape[:2], 4.0, np.float32)
            self._refresh()
        d = cv2.absdiff(img, self.mean_u8)
        b, g, r = cv2.split(d)
        self._diff = cv2.max(cv2.max(b, g), r)
        return cv2.compare(self._diff, self._thresh, cv2.CMP_GT)

    def detect_scaled(
        self, img: NDArray[np.uint8], alpha: float
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """`detect` of img scaled by alpha (the gain compensation; 1 = as is) in one
        compiled pass (`_detect`): (the scaled frame, its foreground)."""
        if self.mean is None:
            small = img if alpha == 1.0 else cv2.convertScaleAbs(img, alpha=alpha)
            return small, self.detect(small)
        assert self.mean_u8 is not None and self._thresh is not None
        h = img.shape[0]
        out, self._diff, fg = _detect(
            img.reshape(h, -1), alpha, self.mean_u8.reshape(h, -1), self._thresh
        )
        return out.reshape(img.shape), fg

    def learn(
        self,
        img: NDArray[np.uint8],
        lr: float,
        protect: tuple[NDArray[np.uint8], slice, slice] | None,
    ) -> None:
        """Blend the frame in at rate lr, except under `protect`: (mask, rows, cols), a box
        of the image and its mask (255 = keep the model there).

        The whole image is blended without a mask and the protected pixels of the box are
        then put back (the same values as accumulateWeighted under a mask, which is ~3x
        slower than without one).
        """
        assert self.mean is not None and self.dev is not None and self._diff is not None
        if lr <= 0:
            return
        if protect is not None:
            prot, ys, xs = protect
            keep = cv2.compare(prot, 0, cv2.CMP_GT)
            mean0, dev0 = self.mean[ys, xs].copy(), self.dev[ys, xs].copy()
        cv2.accumulateWeighted(img, self.mean, lr)
        cv2.accumulateWeighted(self._diff, self.dev, lr)
        if protect is not None:
            cv2.copyTo(mean0, keep, self.mean[ys, xs])
            cv2.copyTo(dev0, keep, self.dev[ys, xs])
        self._refresh()


@njit("uint8[:, ::1](uint8[:, :], int64, int64)", **_NJIT)
def _quarter(img, oh, ow):  # pragma: no cover - compiled
    """cv2.resize(INTER_LINEAR) of the (4 oh, 4 ow) plane img (any row stride: a decoder's
    padded plane) to (oh, ow) (`linear_resize`): at an exact 4x reduction each output pixel
    is the rounded mean (a + b + c + d + 2) >> 2 of the 2 x 2 pixels at rows and columns
    4 i + 1 and 4 i + 2 (OpenCV's fixed point with both weights 1/2: 11-bit horizontal
    weights of 1024, then ((S0 >> 4) * 1024 >> 16) + ((S1 >> 4) * 1024 >> 16) + 2 >> 2).
    Reads only those 2 of every 4 rows, with constant strides (vectorised)."""
    out = np.empty((oh, ow), np.uint8)
    for y in range(oh):
        a, b, o = img[4 * y + 1], img[4 * y + 2], out[y]
        for x in range(ow):
            s = np.int32(a[4 * x + 1]) + np.int32(a[4 * x + 2])
            s += np.int32(b[4 * x + 1]) + np.int32(b[4 * x + 2])
            o[x] = np.uint8((s + 2) >> 2)
    return out


def linear_resize(img: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    """cv2.resize(img, size, interpolation=INTER_LINEAR), the same bytes: by `_quarter`
    for a writeable single-channel image reduced exactly 4x (the 720p luma to 320 x 180:
    ~100 against ~180 us on a freshly decoded frame; OpenCV's generic path computes both
    taps of every sample), else OpenCV's (its 2x path, the chroma's, is as fast as a
    compiled loop). size: (w, h)."""
    w, h = size
    if img.ndim == 2 and img.shape == (4 * h, 4 * w) and img.flags.writeable and w and h:
        return _quarter(img, h, w)
    return cv2.resize(img, size, interpolation=cv2.INTER_LINEAR)


def _kernel_ready(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The frame as the compiled kernels take it: itself when it is a writeable
    C-contiguous array (the decoders' frames), else a copy (a read-only frame, e.g. from a
    memory-mapped or cached clip, or a strided view), where numba raises "No matching
    definition" on a read-only or strided array."""
    if image.flags.c_contiguous and image.flags.writeable:
        return image
    return np.require(image, np.uint8, ("C", "W"))


#: `_refine_mask`'s table argument when it reads a BGR frame (unused there).
_NO_LUT = np.arange(256, dtype=np.uint8)

#: The crop of an absent person's Silhouette (its mask is all zero; `Silhouette.from_crop`).
_NO_PERSON = np.zeros((0, 0), np.uint8)


class _Input:
    """One frame as the stage reads it: a BGR array, or a `Frame` whose decoder gives the
    processing-scale frame (`Frame.small`) and the full-res luma guide (`Frame.guide`)
    without the full-frame BGR conversion; `image()` converts (once) only when a path
    needs the BGR frame (a frame without those paths, a processing scale of 1)."""

    __slots__ = ("_frame", "_image")

    def __init__(self, frame: NDArray[np.uint8] | Frame) -> None:
        if isinstance(frame, Frame):
            self._frame: Frame | None = frame
            self._image: NDArray[np.uint8] | None = None
        else:
            self._frame, self._image = None, frame

    @property
    def shape(self) -> tuple[int, int]:
        if self._frame is not None:
            return self._frame.shape
        return (int(self._image.shape[0]), int(self._image.shape[1]))  # type: ignore[union-attr]

    def image(self) -> NDArray[np.uint8]:
        if self._image is None:
            # a decoder's BGR frame can be strided (PyAV pads its rows) or read-only
            self._image = _kernel_ready(self._frame.image)  # type: ignore[union-attr]
        return self._image

    def small(self, size: tuple[int, int], interpolation: str) -> NDArray[np.uint8] | None:
        return None if self._frame is None else self._frame.small(size, interpolation)

    def guide(
        self, size: tuple[int, int], interpolation: str
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]] | None:
        return None if self._frame is None else self._frame.guide(size, interpolation)


class BackgroundSubtractor:
    """Stateful background stage: feed frames in order with `apply`.

    All frames of one stream must have the same (H, W, 3) uint8 BGR shape; call `reset`
    before a new stream. Not thread-safe (the OpenCV model is shared state).
    """

    def __init__(self, cfg: BackgroundConfig | None = None) -> None:
        self.cfg = cfg or BackgroundConfig()
        self._open = (
            np.ones((self.cfg.open_kernel,) * 2, np.uint8) if self.cfg.open_kernel > 1 else None
        )
        self._close = _ellipse(self.cfg.close_kernel)
        self._bridge_se = _ellipse(self.cfg.bridge_kernel)
        # crop margin: the ghost check's band (_PAD) and the bridging closing with a zero
        # border (its dilation reaches k // 2 beyond the foreground, the erosion as far again)
        self._pad = self.cfg.bridge_kernel if self._bridge_se is not None else 0
        self._update_every = self.cfg.update_every if self.cfg.method != "knn" else 1
        self._protect = (
            _ellipse(2 * self.cfg.protect_dilate + 1) if self.cfg.protect_dilate > 0 else None
        )
        self._protect_runs = _runs(self._protect) if self._protect is not None else None
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the background model and the stream's frame size."""
        c = self.cfg
        self._model: cv2.BackgroundSubtractor | None = None
        if c.method == "mog2":
            m = cv2.createBackgroundSubtractorMOG2(c.history, c.var_threshold, c.detect_shadows)
            m.setShadowThreshold(c.shadow_threshold)
            self._model = m
        elif c.method == "knn":
            m = cv2.createBackgroundSubtractorKNN(c.history, c.dist2_threshold, c.detect_shadows)
            m.setShadowThreshold(c.shadow_threshold)
            self._model = m
        self._gauss = _RunningGaussian(c) if c.method == "gaussian" else None
        self._shape: tuple[int, int] | None = None
        self._small: tuple[int, int] = (0, 0)  # (w, h) at processing scale
        self._scale = 1.0
        self.frames_seen = 0
        self._bg: NDArray[np.uint8] | None = None
        #: Reference grid of the background (gain compensation) and the last frame's gain.
        self._ref: NDArray[np.float32] | None = None
        self.gain = 1.0

    @property
    def model(self) -> cv2.BackgroundSubtractor | None:
        """The underlying OpenCV background model (None with method "gaussian")."""
        return self._model

    # ------------------------------------------------------------------ checks
    def _input(self, frame: NDArray[np.uint8] | Frame) -> _Input:
        """Check one frame (a BGR array or a `Frame`) and wrap it for the stage."""
        if not isinstance(frame, Frame):
            self._check(frame)
            return _Input(_kernel_ready(frame))
        h, w = frame.shape
        if h < 16 or w < 16:
            raise ShapeError(f"frame must be at least 16x16 pixels, got {(h, w, 3)}")
        self._size((h, w))
        return _Input(frame)

    def _check(self, image: np.ndarray) -> None:
        if not isinstance(image, np.ndarray):
            raise ShapeError(
                f"frame must be a numpy array of shape (H, W, 3), got {type(image).__name__}"
            )
        if image.ndim != 3 or image.shape[2] != 3:
            raise ShapeError(f"frame must be a BGR image of shape (H, W, 3), got {image.shape}")
        if image.dtype != np.uint8:
            raise ShapeError(f"frame must be uint8, got {image.dtype}")
        if image.shape[0] < 16 or image.shape[1] < 16:
            raise ShapeError(f"frame must be at least 16x16 pixels, got {image.shape}")
        self._size((int(image.shape[0]), int(image.shape[1])))

    def _size(self, hw: tuple[int, int]) -> None:
        """The stream's frame size: set by the first frame, then the same for every frame."""
        if self._shape is None:
            self._shape = hw
            h, w = hw
            if self.cfg.process_width == 0 or self.cfg.process_width >= w:
                self._small, self._scale = (w, h), 1.0
            else:
                sw = self.cfg.process_width
                sh = max(1, round(h * sw / w))
                self._small, self._scale = (sw, sh), sw / w
        elif hw != self._shape:
            raise InputError(
                f"frame size changed mid-stream from {self._shape[1]}x{self._shape[0]} to "
                f"{hw[1]}x{hw[0]} (call reset() for a new stream)"
            )

    # ------------------------------------------------------------------ main
    def apply(self, image: NDArray[np.uint8] | Frame) -> Silhouette:
        """Segment one BGR frame of shape (H, W, 3), uint8, or a `Frame`; returns its
        `Silhouette`.

        The mask is (h, w) at the processing scale (`Silhouette.scale` = w / W), or (H, W)
        with scale 1.0 when the boundary is refined (`refine` and a reduced processing
        size; then for every frame, present or not); contour (N, 2) float32 and bbox are in
        full-frame pixels. A `Frame` from a decoder with planes (PyAV) is read at the
        processing scale and through its luma (`Frame.small`, `Frame.guide`): its BGR
        `image` is never converted here.
        """
        frame = self._input(image)
        c = self.cfg
        selective = self.frames_seen >= c.warmup_frames and c.person_learning_factor < 1.0
        # "gaussian": after the warm-up the model learns on every `update_every`-th frame
        k = self._update_every if selective else 1
        learns = (self.frames_seen - c.warmup_frames) % k == 0
        unlit = self._processing_frame(frame)
        if self._gauss is not None:
            alpha = self._alpha(unlit, measure=learns) if c.gain_compensation else 1.0
            small, raw = self._gauss.detect_scaled(unlit, alpha)
            blob = self._segment(raw, small, ghosts=selective)
            if learns:
                lr = min(1.0, self._lr() * k)
                self._gauss.learn(small, lr, self._protected(blob) if selective else None)
                self._learned()
            self.frames_seen += 1
            if blob is not None and c.refine and self._scale != 1.0:
                return self._refined(blob, unlit, frame)
            return self._silhouette(blob)
        small = self._compensate(unlit, measure=learns) if c.gain_compensation else unlit
        lr = c.learning_rate
        if selective:
            # detection only (no learning), then a learning pass on a composite.
            raw = self._model.apply(small, learningRate=0.0)
        else:
            raw = self._model.apply(small, learningRate=lr)
            self._learned()
        blob = self._segment(raw, small, ghosts=selective)
        if selective and (self.frames_seen - c.warmup_frames) % self._update_every == 0:
            self._update(small, blob)
        self.frames_seen += 1
        if blob is not None and c.refine and self._scale != 1.0:
            return self._refined(blob, unlit, frame)
        return self._silhouette(blob)

    def _processing_frame(self, frame: _Input) -> NDArray[np.uint8]:
        """The frame at the processing scale: from the decoder's planes when the frame
        has them (`Frame.small`, the same interpolation), else `_resize` of the BGR frame."""
        if self._scale != 1.0:
            small = frame.small(self._small, self.cfg.resize_interpolation)
            if small is not None:
                return small
        return self._resize(frame.image())

    def _resize(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The frame at the processing scale (the frame itself at scale 1)."""
        if self._scale == 1.0:
            return image
        if self.cfg.resize_interpolation == "linear":
            return linear_resize(image, self._small)
        interp = {"area": cv2.INTER_AREA, "nearest": cv2.INTER_NEAREST}[
            self.cfg.resize_interpolation
        ]
        return cv2.resize(image, self._small, interpolation=interp)

    def _compensate(self, small: NDArray[np.uint8], measure: bool = True) -> NDArray[np.uint8]:
        """Divide the processing-scale frame by its global gain against the reference.

        The gain is the median ratio frame / reference over a grid of every 8th pixel (a
        person covers too few of them to move the median); the reference is the primed
        background, else the first frame. Sets `gain` (measured when `measure`, else the
        last one is kept: a slow drift); returns the compensated frame.
        """
        alpha = self._alpha(small, measure)
        return small if alpha == 1.0 else cv2.convertScaleAbs(small, alpha=alpha)

    def _alpha(self, small: NDArray[np.uint8], measure: bool = True) -> float:
        """The factor `_compensate` scales the frame by: 1 / `gain`, or 1 (the first frame,
        a gain within 1% of 1)."""
        if self._ref is None:
            self._ref = small[2::8, 2::8].astype(np.float32) + 1.0
            return 1.0
        if measure:
            h = small.shape[0]
            self.gain = _grid_gain(small.reshape(h, -1), self._ref.reshape(self._ref.shape[0], -1))
        if abs(self.gain - 1.0) < 0.01:
            return 1.0
        return 1.0 / self.gain

    def _gain_numpy(self, small: NDArray[np.uint8]) -> float:
        """The NumPy formulation of `_grid_gain` (its reference in the tests)."""
        grid = small[2::8, 2::8].astype(np.float32)
        grid += 1.0
        grid /= self._ref
        return float(np.clip(np.median(grid), 0.5, 2.0))

    def prime(self, frames: Iterable[NDArray[np.uint8]]) -> None:
        """Estimate the background from frames spread over the whole stream, before the run.

        For seekable files (`mocapcam run video`, the evaluations): frames (H, W, 3) uint8
        or `Frame`s sampled over the clip (`prime_frames` of them). Their temporal median at
        the processing scale is the reference of the gain compensation; the "gaussian"
        model starts from their per-pixel most lasting value (`_RunningGaussian.prime`), the
        scene wherever it is seen over a longer time than the person, e.g. behind someone
        standing still in view from the first frame who walks off later. (MOG2 / KNN instead learn
        each sample with the pixels that differ from the median replaced by it.) The stream
        then starts with the selective update (no warm-up). Live input is never
        primed: the model learns from the first frames and the ghost check removes what a
        person standing there at the start leaves behind once they move.
        """
        imgs = [self._processing_frame(self._input(f)) for f in frames]
        if not imgs:
            return
        stack = np.stack(imgs)
        # the reference grid of the gain compensation: the median on the grid's pixels
        # only ("gaussian": nothing else uses it; 40 samples at 320 x 180: 0.6 ms, not 40)
        grid = np.median(stack[:, 2::8, 2::8], axis=0).astype(np.uint8)
        self._ref = grid.astype(np.float32) + 1.0
        if self._gauss is not None:
            if self.cfg.gain_compensation:
                stack = np.stack([self._compensate(im) for im in imgs])
            self._gauss.prime(stack)
            self._learned()
            if self.cfg.ghost_ratio > 0:
                self._unghost(stack)
            self.gain = 1.0
            self.frames_seen = max(self.frames_seen, self.cfg.warmup_frames, len(imgs))
            return
        med = np.median(stack, axis=0).astype(np.uint8)
        grow = _ellipse(7)
        for k, im in enumerate(imgs):
            if self.cfg.gain_compensation:
                im = self._compensate(im)
            far = (cv2.absdiff(im, med).max(axis=2) > 30).astype(np.uint8)
            far = cv2.dilate(far, grow)
            comp = im.copy()
            np.copyto(comp, med, where=far[:, :, None] > 0)
            self._model.apply(comp, learningRate=1.0 / (k + 1))
        self._learned()
        self.gain = 1.0
        self.frames_seen = max(self.frames_seen, self.cfg.warmup_frames, len(imgs))

    __call__ = apply

    def _unghost(self, stack: NDArray[np.uint8]) -> None:
        """Take out of the primed background what was only a person standing still.

        A person in view from the first frame who stands still for a good part of the clip
        can win the primed background where they stood (their value lasts as long as the
        scene's). Each sample is then compared with the model: a blob whose boundary has
        weaker image gradients in the sample than in the model image (`ghost_ratio`, as
        `_ghosts` at run time) is the person's outline left in the model while the
        sample shows the scene; the model there (dilated by `protect_dilate`) takes the
        sample's values. stack: (S, h, w, 3) uint8 samples at the processing scale.
        """
        g = self._gauss
        assert g is not None
        full = (slice(None), slice(None))
        grow = self._protect
        for img in stack:
            g.detect(img)
            fg = cv2.compare(g._diff, g._thresh, cv2.CMP_GT)
            if self._open is not None:
                fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, self._open)
            n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, 8, cv2.CV_32S)
            if n <= 1:
                continue
            h, w = fg.shape
            big = stats[:, cv2.CC_STAT_AREA] >= self.cfg.min_area_fraction * h * w
            big[0] = False
            if not big.any():
                continue
            ghost = self._ghosts(img, fg, labels, big, full)
            if not ghost.any():
                continue
            where = ghost.astype(np.uint8)[labels] * 255
            if grow is not None:
                where = cv2.dilate(where, grow)
            np.copyto(g.mean, img.astype(np.float32), where=where[:, :, None] > 0)
            g._refresh()
            self._learned()

    def _update(
        self, small: NDArray[np.uint8], blob: tuple[NDArray[np.uint8], int, int] | None
    ) -> None:
        """Selective update: learn everywhere except (slowly) under the person.

        blob: the `_segment` result (person crop and its corner) or None. The composite
        (background image under the dilated person, the frame elsewhere) is built on the
        crop grown by the dilation radius only.
        """
        c = self.cfg
        lr = c.learning_rate if c.learning_rate >= 0 else 1.0 / min(self.frames_seen + 1, c.history)
        lr = min(1.0, lr * self._update_every)
        if blob is None:
            self._model.apply(small, learningRate=lr)
            self._learned()
            return
        crop, x0, y0 = blob
        h, w = small.shape[:2]
        r = c.protect_dilate if self._protect is not None else 0
        ys = slice(max(y0 - r, 0), min(y0 + crop.shape[0] + r, h))
        xs = slice(max(x0 - r, 0), min(x0 + crop.shape[1] + r, w))
        person = np.zeros((ys.stop - ys.start, xs.stop - xs.start), np.uint8)
        cy, cx = y0 - ys.start, x0 - xs.start
        person[cy : cy + crop.shape[0], cx : cx + crop.shape[1]] = crop
        prot = cv2.dilate(person, self._protect) if self._protect is not None else person
        bg = self._background()[ys, xs]
        comp = small.copy()
        if c.person_learning_factor > 0:
            # the person's pixels still learn, at a reduced rate: blend toward the frame.
            f = c.person_learning_factor
            bg = cv2.addWeighted(comp[ys, xs], f, bg, 1.0 - f, 0.0)
        np.copyto(comp[ys, xs], bg, where=prot[:, :, None] > 0)
        self._model.apply(comp, learningRate=lr)
        self._learned()

    def _lr(self) -> float:
        """This frame's learning rate: `learning_rate`, or 1 / min(frames seen + 1, history)."""
        c = self.cfg
        if c.learning_rate >= 0:
            return c.learning_rate
        return 1.0 / min(self.frames_seen + 1, c.history)

    def _protected(
        self, blob: tuple[NDArray[np.uint8], int, int] | None
    ) -> tuple[NDArray[np.uint8], slice, slice] | None:
        """The person dilated by `protect_dilate` on the box that holds it: (mask (bh, bw)
        uint8, 255 = protected; its rows and columns in the processing image), or None
        (no person: nothing protected)."""
        if blob is None:
            return None
        w, h = self._small
        crop, x0, y0 = blob
        r = self.cfg.protect_dilate if self._protect is not None else 0
        ys = slice(max(y0 - r, 0), min(y0 + crop.shape[0] + r, h))
        xs = slice(max(x0 - r, 0), min(x0 + crop.shape[1] + r, w))
        if r == 0:
            return crop, ys, xs
        # cv2.dilate of the crop in a zero box by the ellipse, in one compiled call
        cy, cx = y0 - ys.start, x0 - xs.start
        bh, bw = ys.stop - ys.start, xs.stop - xs.start
        prot = _dilate_runs(np.ascontiguousarray(crop), cy, cx, bh, bw, self._protect_runs)
        return prot, ys, xs

    def _background(self) -> NDArray[np.uint8]:
        """The model's background image (h, w, 3), cached until the model next learns."""
        if self._bg is None:
            self._bg = (
                self._gauss.mean_u8 if self._gauss is not None else self._model.getBackgroundImage()
            )
        return self._bg

    def _learned(self) -> None:
        """The model changed: drop the cached background image."""
        self._bg = None

    def _ghosts(
        self,
        small: NDArray[np.uint8],
        fg: NDArray[np.uint8],
        labels: NDArray[np.integer],
        cand: NDArray[np.bool_],
        roi: tuple[slice, slice],
    ) -> NDArray[np.bool_]:
        """(n_components,) True for candidate blobs whose boundary is a ghost's.

        Mean gradient magnitude over each blob's boundary band, in the frame (E_f) and in
        the background image (E_b); a ghost has E_f < ghost_ratio * E_b (the edges are
        in the model, not in the scene). fg and labels are the `roi` crop (at least
        `_PAD` pixels around every foreground pixel) of the processing-scale image `small`;
        the gradients are computed on that crop only (exact: the band lies at least 2
        pixels inside it, beyond the reach of the Sobel and dilation borders), in one
        compiled call (`_ghost_energies`).
        """
        bg = self._background()
        h = small.shape[0]
        ef, eb = _ghost_energies(
            small.reshape(h, -1),
            bg.reshape(h, -1),
            roi[0].start or 0,
            roi[1].start or 0,
            np.ascontiguousarray(fg),
            labels,
            cand.view(np.uint8),
        )
        return cand & (ef < self.cfg.ghost_ratio * eb)

    def _segment(
        self, raw: NDArray[np.uint8], small: NDArray[np.uint8], ghosts: bool = False
    ) -> tuple[NDArray[np.uint8], int, int] | None:
        """Raw model output (0/127/255) -> the filled person mask or None.

        Returns (crop, x0, y0): the mask (uint8, 0/255) cropped to the foreground's bounding
        box plus a `_PAD`-pixel margin, with its top-left corner (x0, y0) in the (h, w)
        processing image; everything outside the crop is background. Shadow removal,
        connected components, the ghost check (when `ghosts`) and hole filling run on that
        crop only. small: the processing-scale frame.
        """
        c = self.cfg
        # shadows (127) -> 0 ("gaussian": already 0/255)
        fg = raw if self._gauss is not None else cv2.threshold(raw, 200, 255, cv2.THRESH_BINARY)[1]
        if c.median_blur > 1:
            fg = cv2.medianBlur(fg, c.median_blur)
        if self._open is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, self._open)
        bx, by, bw_, bh_ = cv2.boundingRect(fg)  # of the nonzero pixels
        if bw_ == 0:
            return None  # no foreground at all
        h, w = fg.shape
        pad = max(_PAD, self._pad)
        x0, y0 = max(bx - pad, 0), max(by - pad, 0)
        roi = (slice(y0, min(by + bh_ + pad, h)), slice(x0, min(bx + bw_ + pad, w)))
        if self._gauss is not None and c.weak_ratio > 0:
            fg = self._hysteresis(fg, roi, small)
        else:
            fg = fg[roi]
        if self._close is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, self._close)
        if c.shadow_removal and self.frames_seen > 0:
            fg = self._remove_shadows(fg, small, roi)
        labels = None
        if self._bridge_se is not None:
            fg, n, labels = self._bridge_labelled(fg)
        if labels is None:
            n, labels = cv2.connectedComponents(fg, connectivity=8, ltype=cv2.CV_32S)
        if n <= 1:
            return None
        if n == 2:  # one blob (the common case): scalar tests, no second labelling
            _, _, bw1, bh1 = cv2.boundingRect(fg)
            area1, bw1, bh1 = float(cv2.countNonZero(fg)), float(bw1), float(bh1)
            aspect1 = bh1 / max(bw1, 1.0)
            ok1 = (
                c.min_area_fraction * h * w <= area1 <= c.max_area_fraction * h * w
                and bh1 >= c.min_height_fraction * h
                and c.min_aspect <= aspect1 <= c.max_aspect
            )
            if ghosts and c.ghost_ratio > 0 and ok1:
                ok1 = not self._ghosts(small, fg, labels, np.array([False, True]), roi)[1]
            if not ok1:
                return None
            person = fg.copy()
            if c.fill_holes != "none":
                person = self._fill(person, area1)
            return self._trim_rim(person, x0, y0), x0, y0
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, 8, cv2.CV_32S)
        st = stats[1:]
        area = st[:, cv2.CC_STAT_AREA].astype(np.float64)
        bw = st[:, cv2.CC_STAT_WIDTH].astype(np.float64)
        bh = st[:, cv2.CC_STAT_HEIGHT].astype(np.float64)
        aspect = bh / np.maximum(bw, 1.0)
        ok = (
            (area >= c.min_area_fraction * h * w)
            & (area <= c.max_area_fraction * h * w)
            & (bh >= c.min_height_fraction * h)
            & (aspect >= c.min_aspect)
            & (aspect <= c.max_aspect)
        )
        if ghosts and c.ghost_ratio > 0 and ok.any():
            ok &= ~self._ghosts(small, fg, labels, np.concatenate([[False], ok]), roi)[1:]
        if not ok.any():
            return None
        best = int(np.argmax(np.where(ok, area, -1.0)))
        keep = np.zeros(n, np.uint8)
        keep[best + 1] = 255
        if c.merge_min_fraction > 0:
            mx0, my0 = st[best, 0] - c.merge_margin, st[best, 1] - c.merge_margin
            mx1, my1 = (
                st[best, 0] + st[best, 2] + c.merge_margin,
                st[best, 1] + st[best, 3] + c.merge_margin,
            )
            near = (
                (st[:, 0] < mx1)
                & (st[:, 0] + st[:, 2] > mx0)
                & (st[:, 1] < my1)
                & (st[:, 1] + st[:, 3] > my0)
                & (area >= c.merge_min_fraction * area[best])
            )
            keep[1:][near] = 255
        # (crop) uint8 0/255; every blob kept (one blob): fg itself
        person = fg.copy() if keep[1:].all() else keep[labels]
        if c.fill_holes != "none":
            person = self._fill(person, area[best])
        return self._trim_rim(person, x0, y0), x0, y0

    def _trim_rim(self, person: NDArray[np.uint8], x0: int, y0: int) -> NDArray[np.uint8]:
        """Drop the blend pixels of the person's rim (in place; `rim_ratio`): boundary
        pixels of the mask whose difference from the background is below `rim_ratio`
        times the largest difference of the mask's pixels within `rim_radius`.

        A rim pixel is a mix of the person's edge and the wall behind, and a low bitrate
        makes more of them: x264 blurs an edge, rings around it and leaves blocks of the
        person's colour where it has just left (the trailing edge of a walk), all a
        fraction of the edge's own contrast, yet above the noise threshold next to a
        strong edge. person: the (h, w) uint8 0/255 crop at (x0, y0) of the processing
        image ("gaussian" only: the model's difference image); returns it.
        """
        c = self.cfg
        g = self._gauss
        if c.rim_ratio <= 0 or g is None or g._diff is None:
            return person
        # one compiled pass over the crop (~7 OpenCV calls in `_trim_rim_opencv`)
        _rim(person, g._diff, y0, x0, c.rim_ratio, c.rim_radius)
        return person

    def _trim_rim_opencv(
        self, person: NDArray[np.uint8], diff: NDArray[np.uint8]
    ) -> NDArray[np.uint8]:
        """The OpenCV formulation of `_trim_rim` (`_rim`; its reference in the tests):
        person (h, w) uint8 0/255 and diff (h, w) the difference image on the same crop;
        returns the new mask."""
        c = self.cfg
        k = 2 * c.rim_radius + 1
        near = cv2.dilate(cv2.bitwise_and(diff, person), np.ones((k, k), np.uint8))
        inner = cv2.erode(person, _SQUARE3, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        rim = cv2.subtract(person, inner)
        blend = cv2.compare(
            diff.astype(np.float32), near.astype(np.float32) * np.float32(c.rim_ratio), cv2.CMP_LT
        )
        drop = cv2.bitwise_and(rim, blend)
        if cv2.countNonZero(drop) == cv2.countNonZero(person):  # never the whole blob
            return person.copy()
        return cv2.subtract(person, drop)

    def _hysteresis(
        self,
        fg: NDArray[np.uint8],
        roi: tuple[slice, slice],
        small: NDArray[np.uint8] | None = None,
    ) -> NDArray[np.uint8]:
        """Grow the (opened) foreground crop into the weak pixels connected to it.

        fg: (H, W) uint8 0/255, the opened foreground of the processing image; the `roi`
        crop of it is grown and returned, in one compiled call (`_hysteresis`). Weak: the pixel's
        largest channel difference from the model and its 3x3 mean both exceed
        `weak_ratio` times its threshold (the mean keeps a strong edge from spilling a
        pixel outwards, the pixel's own value keeps noise from adding up). The connected
        pieces of (foreground | weak) that hold a foreground pixel are kept; the growth
        reaches at most the crop's margin beyond the foreground's box.
        """
        g = self._gauss
        assert g is not None and g._diff is not None and g._thresh is not None
        ys, xs = roi
        diff = g._diff
        if self.cfg.weak_shadow_ratio > 0 and small is not None:
            diff = self._faint_shadows_out(fg, roi, small, diff, g._thresh)
        return _hysteresis(
            fg,
            diff,
            g._thresh,
            ys.start,
            xs.start,
            ys.stop - ys.start,
            xs.stop - xs.start,
            self.cfg.weak_ratio,
        )

    #: texture evidence of a faint shadow: background gradient (|Sobel x| + |Sobel y| of the
    #: grey) at least this, the image's within this fraction of it times the darkening,
    #: on at least `_FAINT_MIN_TEXTURED` pixels of a region and `_FAINT_PRESERVED` of them.
    #: 12 pixels, not 6: with 6, small regions near the threshold flip with the decoder's
    #: rounding (the shared clip's masks from the YUV planes against the BGR frames' min
    #: IoU 0.835; 0.868 with 12, 0.883 without the rule)
    _FAINT_GRAD = 24.0
    _FAINT_TOL = 0.5
    _FAINT_MIN_TEXTURED = 12
    _FAINT_PRESERVED = 0.6

    def _faint_shadows_out(
        self,
        fg: NDArray[np.uint8],
        roi: tuple[slice, slice],
        small: NDArray[np.uint8],
        diff: NDArray[np.uint8],
        thresh: NDArray[np.uint8],
    ) -> NDArray[np.uint8]:
        """diff with the faint shadows' weak pixels set to 0 (`weak_shadow_ratio`, one
        compiled call: `_faint_drop`): the weak-only pixels of the crop (over the weak
        threshold, not over the strong one, not foreground) darker than the background in
        every channel by a ratio in [weak_shadow_ratio, 1) with its chromaticity, in regions
        (8-connected) that show the background's texture through them darkened by their
        ratio (`_FAINT_*`). A shadow keeps the wall's texture, clothing of the wall's hue
        covers it, and a region over a plain background shows neither and stays a
        candidate for the person (clothing of the wall's colour)."""
        c = self.cfg
        ys, xs = roi
        h = small.shape[0]
        drop, n = _faint_drop(
            diff,
            thresh,
            fg,
            small.reshape(h, -1),
            self._background().reshape(h, -1),
            ys.start or 0,
            xs.start or 0,
            ys.stop - (ys.start or 0),
            xs.stop - (xs.start or 0),
            c.weak_ratio,
            c.weak_shadow_ratio,
            c.shadow_chroma,
            self._FAINT_GRAD,
            self._FAINT_TOL,
            self._FAINT_MIN_TEXTURED,
            self._FAINT_PRESERVED,
        )
        if not n:
            return diff
        out = diff.copy()
        out[roi][drop > 0] = 0
        return out

    def _remove_shadows(
        self, fg: NDArray[np.uint8], small: NDArray[np.uint8], roi: tuple[slice, slice]
    ) -> NDArray[np.uint8]:
        """`_remove_shadows_opencv` of the `roi` crop fg of the processing-scale frame
        `small`, in one compiled call (`_shadows`) and the final opening: the same crop."""
        c = self.cfg
        bg = self._background()
        h = small.shape[0]
        out, due = _shadows(
            np.ascontiguousarray(fg),
            small.reshape(h, -1),
            bg.reshape(h, -1),
            roi[0].start or 0,
            roi[1].start or 0,
            c.shadow_min_ratio,
            c.shadow_max_ratio,
            c.shadow_chroma,
            c.shadow_texture,
            c.shadow_band,
            c.shadow_leg_spread,
            c.shadow_same_ratio,
            c.shadow_floor_colour,
            c.shadow_floor_ratio,
            c.shadow_floor_rise,
            c.shadow_floor_seed,
            c.shadow_reflection_margin,
        )
        if not due or self._open is None:
            return out
        _, top, _, fh = cv2.boundingRect(fg)
        y0 = max(int(np.ceil(top + fh - c.shadow_band * fh)), 0)
        out[y0:] = cv2.morphologyEx(out[y0:], cv2.MORPH_OPEN, self._open)
        return out

    def _remove_shadows_opencv(
        self, fg: NDArray[np.uint8], img: NDArray[np.uint8], bg: NDArray[np.uint8]
    ) -> NDArray[np.uint8]:
        """Drop the cast shadow from a foreground crop, keeping clothing of the same hue.

        fg: (h, w) uint8 0/255 crop; img, bg: the frame and the background image on the
        same crop (processing scale). A pixel is shadow when all of these hold:
        1. photometry: darker than the background by a ratio in [shadow_min_ratio,
           shadow_max_ratio] with the background's chromaticity (the three channel ratios
           within `shadow_chroma` of their mean);
        2. texture: the background's gradient has not vanished there (a shadow keeps the
           floor's texture, clothing covers it): mean(ratio * |grad B| - |grad I|) over 3x3
           below `shadow_texture`;
        3. geometry: in the bottom `shadow_band` of the foreground's height (a shadow on
           the floor lies below / beside the feet; a grey coat on a grey wall is above);
        4. not enclosed by the rest of the person (holes of the non-shadow part are
           clothing, e.g. the lit core of a trouser leg between its darker rims);
        5. beyond the legs' reach: not reached from the band's top row going down with at
           most `shadow_leg_spread` pixels sideways per row (`_descend`): legs come down
           from the body, a cast shadow spreads sideways along the floor from the feet;
        6. or, within the reach, a pixel of condition 1-4 whose ratio is within
           `shadow_same_ratio` of the shadow's (the median ratio of the pixels of 1-5)
           and that is joined (8-connected, through such pixels) to those: the same
           shadow where the reach covers it (between the legs, under a coat's hem); a
           same-hue trouser leg beside it differs in ratio (it is not darkened by the
           same amount everywhere) or is not joined to it; and, with
           `shadow_floor_colour` >= 0, a candidate reached by steps along the floor
           (`_floor_join_numpy`: ratios within `shadow_floor_ratio` of the neighbour's,
           the background of the floor's colour, in the feet's rows, sideways or down):
           the shadow under a coat's hem whose
           ratio a low bitrate drifted away from the sure shadow's;
        7. or, with `shadow_reflection_margin` > 0, a candidate of the floor's reflection
           or contact shadow under the feet, which lies within the legs' reach
           (`_reflection_numpy`): the bottom rows nearly all candidates, their ratio
           clearly lighter than the band's pixels above them (the legs it mirrors), but
           the top 2 of those rows (the soles at the contact row).
        Only the band's rows are examined, and of the photometry and texture only the box
        of the band's foreground (with the 2 pixels of context its 3x3 filters read).
        Returns the new (h, w) uint8 crop.
        """
        c = self.cfg
        h, w = fg.shape
        _, top, _, fh = cv2.boundingRect(fg)
        y0 = max(int(np.ceil(top + fh - c.shadow_band * fh)), 0)
        band = fg[y0:]
        bx, by, bw, bh = cv2.boundingRect(band)
        if bw == 0:
            return fg
        # the box: from the band's top row (its border as before), 2 pixels beyond the rest
        ys = slice(y0, min(y0 + by + bh + 2, h))
        xs = slice(max(bx - 2, 0), min(bx + bw + 2, w))
        cand, rm = _shadow_photometry(
            np.ascontiguousarray(img[ys, xs]),
            np.ascontiguousarray(bg[ys, xs]),
            np.ascontiguousarray(fg[ys, xs]),
            c.shadow_min_ratio,
            c.shadow_max_ratio,
            c.shadow_chroma,
        )
        if c.shadow_texture > 0 and cv2.countNonZero(cand):
            grey = cv2.COLOR_BGR2GRAY
            _shadow_texture(
                cv2.cvtColor(img[ys, xs], grey),
                cv2.cvtColor(bg[ys, xs], grey),
                rm,
                cand,
                c.shadow_texture,
            )
        if not cv2.countNonZero(cand):
            return fg
        core = fg.copy()
        core[ys, xs] = cv2.subtract(core[ys, xs], cand)
        # pixels of the candidates not reachable from the crop's border through non-core
        # pixels are enclosed by the person: a border of non-core makes the outside one region
        outside = cv2.copyMakeBorder(
            cv2.bitwise_not(core), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=255
        )
        cv2.floodFill(outside, None, (0, 0), 128)
        drop = cv2.bitwise_and(cand, cv2.compare(outside[1:-1, 1:-1][ys, xs], 128, cv2.CMP_EQ))
        out = fg.copy()
        if cv2.countNonZero(drop):
            # legs come down from the body: what the band's top row reaches going down
            # (`shadow_leg_spread` pixels sideways per row) is the person; a cast shadow
            # spreads along the floor from the feet, further sideways than that
            legs = _descend(np.ascontiguousarray(band), c.shadow_leg_spread)
            reach = drop  # candidates reachable from outside the person
            drop = cv2.subtract(drop, legs[ys.start - y0 : ys.stop - y0, xs])
            if c.shadow_same_ratio > 0 and cv2.countNonZero(drop) >= 20:
                # the shadow's own ratio (the sure part: beside the feet): candidates of
                # that ratio joined to it are the same shadow (between the legs, under a coat)
                rs = float(np.median(rm[drop > 0]))
                like = cv2.bitwise_and(
                    reach, cv2.inRange(rm, rs - c.shadow_same_ratio, rs + c.shadow_same_ratio)
                )
                like = cv2.bitwise_or(like, drop)
                if c.shadow_floor_colour < 0 or cv2.countNonZero(drop) < c.shadow_floor_seed:
                    n, lab = cv2.connectedComponents(like, connectivity=8, ltype=cv2.CV_32S)
                    keep = np.zeros(n, np.uint8)
                    keep[lab[drop > 0]] = 255
                    keep[0] = 0
                    drop = keep[lab]
                else:
                    bot = top + fh - 1  # the feet's rows: from row0 of the box on
                    row0 = int(np.ceil(bot - c.shadow_floor_rise * fh)) - ys.start
                    drop = self._floor_join_numpy(drop, reach, like, rm, bg[ys, xs], row0)
            out[ys, xs] = cv2.subtract(out[ys, xs], drop)
        if c.shadow_reflection_margin > 0:
            out[ys, xs] = self._reflection_numpy(out[ys, xs], cand, rm)
        if self._open is not None:  # speckle and thin rims left at the shadow's edge
            out[y0:] = cv2.morphologyEx(out[y0:], cv2.MORPH_OPEN, self._open)
        return out

    def _reflection_numpy(
        self, out: NDArray[np.uint8], cand: NDArray[np.uint8], rm: NDArray[np.float32]
    ) -> NDArray[np.uint8]:
        """Condition 7 (`shadow_reflection_margin`; `_reflection`'s NumPy formulation, its
        reference in the tests): out (h, w) the band's box of the mask after conditions
        1-6 (row 0 the band's top), cand and rm its shadow candidates (1-2) and ratios.
        The bottom rows of out whose pixels are candidates for at least `_REFLECTION_SHARE`
        of them (empty rows pass), not row 0, are the floor's reflection or contact shadow
        when the lower median ratio of their candidates is `shadow_reflection_margin` or
        more over the lower median ratio of out's pixels above them: their candidates are
        dropped, but in their top `_REFLECTION_KEEP` rows (the contact row: soles, toes).
        Returns the new (h, w) box."""
        fg, cd = out > 0, cand > 0
        rows = np.flatnonzero(fg.any(1))
        if not len(rows):
            return out
        bot = int(rows[-1])
        n, c = fg.sum(1), (fg & cd).sum(1)
        ok = (n == 0) | (c >= _REFLECTION_SHARE * n)
        ya = bot + 1
        while ya > 0 and ok[ya - 1]:
            ya -= 1
        if ya == 0 or bot - ya + 1 < 2:
            return out
        va, vb = rm[:ya][fg[:ya]], rm[ya : bot + 1][(fg & cd)[ya : bot + 1]]
        if not len(va) or not len(vb):
            return out
        ra, rb = (float(np.sort(v)[(len(v) - 1) // 2]) for v in (va, vb))
        if rb < ra + self.cfg.shadow_reflection_margin:
            return out
        half = (bot - ya + 1) // 2  # the fade: bottom half of the rows against the top half
        fc = fg & cd
        vt, vl = (
            rm[ya : ya + half][fc[ya : ya + half]],
            rm[bot - half + 1 : bot + 1][fc[bot - half + 1 : bot + 1]],
        )
        if not len(vt) or not len(vl):
            return out
        rt, rl = (float(np.sort(v)[(len(v) - 1) // 2]) for v in (vt, vl))
        if rl < rt + _REFLECTION_FADE:
            return out
        new = out.copy()
        new[ya + _REFLECTION_KEEP : bot + 1][cd[ya + _REFLECTION_KEEP : bot + 1]] = 0
        return new

    def _floor_join_numpy(
        self,
        drop: NDArray[np.uint8],
        reach: NDArray[np.uint8],
        like: NDArray[np.uint8],
        rm: NDArray[np.float32],
        bg: NDArray[np.uint8],
        row0: int,
    ) -> NDArray[np.uint8]:
        """The same-ratio join with steps along the floor (`_flood_floor`'s NumPy
        formulation, its reference in the tests): the pixels of reach (h, w) joined to the
        sure shadow drop (h, w) through 8-neighbour steps into a pixel of like (the
        shadow's own ratio) or into one whose ratio rm is within `shadow_floor_ratio` of
        the step's origin and whose background bg (h, w, 3) is within
        `shadow_floor_colour` levels of the floor's colour in every channel (the lower
        median of the sure shadow's background per channel), in the rows from row0 on
        (`shadow_floor_rise`: the feet's), sideways or down from the step's origin; no
        such steps from a sure shadow of fewer than `shadow_floor_seed` pixels."""
        c = self.cfg
        h, w = drop.shape
        seeds = np.sort(bg[drop > 0].astype(np.float32), axis=0)
        ground = seeds[(len(seeds) - 1) // 2]
        on_floor = (np.abs(bg.astype(np.float32) - ground) <= c.shadow_floor_colour).all(2)
        on_floor[: max(row0, 0)] = False
        step = np.float32(c.shadow_floor_ratio)
        joined = np.zeros((h + 2, w + 2), bool)
        joined[1:-1, 1:-1] = drop > 0
        open_ = (reach > 0) & ~joined[1:-1, 1:-1]
        r = np.zeros((h + 2, w + 2), np.float32)
        r[1:-1, 1:-1] = rm
        while True:
            new = np.zeros((h, w), bool)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    src = joined[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx]
                    near = np.abs(rm - r[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx]) <= step
                    near &= dy <= 0  # sideways or down: never up from the joined pixel
                    new |= src & ((like > 0) | (near & on_floor))
            new &= open_
            if not new.any():
                break
            joined[1:-1, 1:-1] |= new
            open_ &= ~new
        return joined[1:-1, 1:-1].astype(np.uint8) * 255

    def _bridge(self, fg: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Add the pixels of a closing by `bridge_kernel` that join separate parts of fg.

        fg: (h, w) uint8 0/255 crop (zero border beyond it). The closing's added pixels
        are split into connected pieces; a piece 8-adjacent to two or more components of
        fg is a bridge (a limb cut across) and is kept, others (concavities of one part,
        e.g. between the legs) are not. Returns the new (h, w) uint8 mask.
        """
        return self._bridge_labelled(fg)[0]

    def _bridge_labelled(
        self, fg: NDArray[np.uint8]
    ) -> tuple[NDArray[np.uint8], int, NDArray[np.int32] | None]:
        """`_bridge`, and when it leaves fg as it is (a single part), fg's labelling
        (n labels, labels (h, w) int32, 8-connected) for the blob selection to reuse;
        else (the new mask, 0, None)."""
        ns, lab_s = cv2.connectedComponents(fg, connectivity=8, ltype=cv2.CV_32S)
        if ns <= 2:  # a single part: nothing to join
            return fg, ns, lab_s
        big = cv2.morphologyEx(
            fg, cv2.MORPH_CLOSE, self._bridge_se, borderType=cv2.BORDER_CONSTANT, borderValue=0
        )
        return _bridges(fg, big, lab_s), 0, None

    def _bridge_opencv(self, fg: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The OpenCV / NumPy formulation of `_bridge` (`_bridges`; its reference in the
        tests)."""
        ns, lab_s = cv2.connectedComponents(fg, connectivity=8, ltype=cv2.CV_32S)
        if ns <= 2:
            return fg
        big = cv2.morphologyEx(
            fg, cv2.MORPH_CLOSE, self._bridge_se, borderType=cv2.BORDER_CONSTANT, borderValue=0
        )
        add = cv2.subtract(big, fg)
        if not cv2.countNonZero(add):
            return fg
        nd, lab_d = cv2.connectedComponents(add, connectivity=8, ltype=cv2.CV_32S)
        # (part, piece) label pairs of 8-neighbours: shift the piece labels by each offset
        pd = np.pad(lab_d, 1)
        h, w = fg.shape
        sel = lab_s > 0
        parts = lab_s[sel]
        pairs = []
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy or dx:
                    nb = pd[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w][sel]
                    hit = nb > 0
                    pairs.append(parts[hit].astype(np.int64) * nd + nb[hit])
        uniq = np.unique(np.concatenate(pairs))
        n_parts = np.bincount(uniq % nd, minlength=nd)  # distinct parts touching each piece
        bridge = (n_parts >= 2).astype(np.uint8) * 255
        bridge[0] = 0
        return cv2.bitwise_or(fg, bridge[lab_d])

    def _fill(self, person: NDArray[np.uint8], blob_area: float) -> NDArray[np.uint8]:
        """Fill the holes of a 0/255 mask (in place; `fill_holes`); returns it."""
        contours, hier = cv2.findContours(person, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        if hier is None:
            return person
        holes = np.flatnonzero(hier[0][:, 3] >= 0)
        if holes.size:
            self._fill_holes(person, holes, contours, blob_area)
        return person

    def _fill_holes(
        self,
        person: NDArray[np.uint8],
        holes: Iterable[int],
        contours: Sequence[NDArray[np.int32]],
        blob_area: float,
        offset: tuple[int, int] = (0, 0),
    ) -> None:
        """Draw the hole contours `holes` (indices into `contours`, drawn at `offset`) filled
        into `person`: all, or ("small") those of area < max_hole_fraction * blob_area."""
        c = self.cfg
        if c.fill_holes == "small":
            holes = [
                i for i in holes if cv2.contourArea(contours[i]) < c.max_hole_fraction * blob_area
            ]
        else:
            holes = list(holes)
        if holes:
            cv2.drawContours(
                person, [contours[i] for i in holes], -1, 255, thickness=cv2.FILLED, offset=offset
            )

    def _refined(
        self,
        blob: tuple[NDArray[np.uint8], int, int],
        small: NDArray[np.uint8],
        frame: _Input,
    ) -> Silhouette:
        """Silhouette with the boundary refined at full resolution (mask (H, W), scale 1).

        Fast guided filter (`_guided_coefficients`) as joint upsampling: the linear
        coefficients relating the processing-scale person mask (crop, corner (ox, oy)) to
        the processing-scale grey frame `small` are computed on the crop, bilinearly
        upsampled onto the full-res box around the person (pixel centres:
        small = (full + 0.5) * scale - 0.5) and applied to the full-res grey frame `image`;
        the person is where the result exceeds `refine_threshold`. Only that box is
        processed at full resolution, in one compiled call (`_refine_mask`; ~20 OpenCV
        calls in its formulation `_refine_mask_opencv`). The full-res grey is the BGR
        frame's, or the decoder's luma through its grey table (`Frame.guide`).
        """
        c = self.cfg
        crop, ox, oy = blob
        H, W = self._shape  # type: ignore[misc]
        r = c.refine_radius if c.refine_radius > 0 else 2
        guide = frame.guide(self._small, c.resize_interpolation)
        if guide is not None:  # the decoder's luma at both scales
            rows, sg, lut, C = guide[0], guide[1], guide[2], 1
        else:
            rows, lut, C = frame.image().reshape(H, 3 * W), _NO_LUT, 3
            sg = small.reshape(small.shape[0], 3 * small.shape[1])
        person, X0, Y0, rx, ry, rw, rh, area = _refine_mask(
            crop,
            ox,
            oy,
            sg,
            rows,
            W,
            C,
            lut,
            self._scale,
            r,
            c.refine_eps,
            c.refine_threshold,
        )
        if area == 0:
            return self._silhouette(None)
        # one contour pass: the outer contours (full-frame coordinates) and the holes
        contours, hier = cv2.findContours(
            person, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE, offset=(X0, Y0)
        )
        if not contours:
            return self._silhouette(None)
        top = hier[0][:, 3] < 0
        if c.fill_holes != "none" and not top.all():
            self._fill_holes(
                person,
                [k for k in np.flatnonzero(~top)],
                contours,
                float(area),
                (-X0, -Y0),
            )
        outer = [contours[k] for k in np.flatnonzero(top)]
        big = max(outer, key=cv2.contourArea) if len(outer) > 1 else outer[0]
        # the (H, W) mask is made from the box only if it is read (Silhouette.from_crop)
        return Silhouette.from_crop(
            person,
            (X0, Y0),
            (H, W),
            scale=1.0,
            contour=big[:, 0, :].astype(np.float32),
            bbox=(X0 + rx, Y0 + ry, rw, rh),
            present=True,
        )

    def _silhouette(self, blob: tuple[NDArray[np.uint8], int, int] | None) -> Silhouette:
        """The Silhouette of a `_segment` result (None: no person)."""
        w, h = self._small
        if blob is None:
            refined = self.cfg.refine and self._scale != 1.0
            H, W = self._shape if refined else (h, w)  # type: ignore[misc]
            return Silhouette.from_crop(
                _NO_PERSON,
                (0, 0),
                (H, W),
                scale=1.0 if refined else self._scale,
                contour=np.zeros((0, 2), np.float32),
                bbox=(0, 0, 0, 0),
                present=False,
            )
        crop, ox, oy = blob
        contours, _ = cv2.findContours(
            crop, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(ox, oy)
        )
        big = max(contours, key=cv2.contourArea)
        inv = 1.0 / self._scale
        # pixel centres: full = (small + 0.5) / scale - 0.5
        contour = big[:, 0, :].astype(np.float32)
        contour += 0.5
        contour *= inv
        contour -= 0.5
        bx, by, bw, bh = cv2.boundingRect(crop)
        x0, x1 = (ox + bx) * inv, (ox + bx + bw) * inv
        y0, y1 = (oy + by) * inv, (oy + by + bh) * inv
        H, W = self._shape  # type: ignore[misc]
        fx, fy = int(np.floor(x0)), int(np.floor(y0))
        bbox = (fx, fy, min(int(np.ceil(x1)), W) - fx, min(int(np.ceil(y1)), H) - fy)
        return Silhouette.from_crop(
            crop, (ox, oy), (h, w), scale=self._scale, contour=contour, bbox=bbox, present=True
        )
