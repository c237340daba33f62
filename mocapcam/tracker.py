"""Self-(re)initialising Condensation tracker over the multimodal pose density (paper §5).

Each frame: the particles (poses in the learning representation) are propagated with the
learned AR dynamics (:mod:`mocapcam.dynamics`), weighted by the mixture-of-regressors
observation density p(x | z) evaluated at each particle (paper eq. 2, treated as the
observation likelihood as in §5), summarised (best pose, weighted modes) and resampled
(systematic, :mod:`mocapcam.resampling`). Isard & Blake 1998 (Condensation).

Self-(re)initialisation:
- presence: a two-state (person absent / present) HMM filters the model's presence
  probability with a per-frame switching probability, and the tracker switches on when the
  posterior rises above ``presence_on`` and off when it falls below ``presence_off``
  (hysteresis on a filtered quantity, so single-frame glitches neither start nor stop it).
- lost track: the particles' mean likelihood is compared with what the density's own
  samples give, E_p[p(x)] = integral p(x)^2 dx (closed form for a Gaussian mixture); when
  the per-dimension log ratio stays below ``-lost_log_ratio`` for ``lost_frames`` frames,
  the particles are drawn afresh from the current mixture.
- probabilistic re-initialisation: every frame a fraction ``reinit_fraction`` of the
  particles is replaced by fresh draws from the current mixture, importance weighted
  against a small per-frame jump probability (so they take over only from a poor track).

Heading (with a pose space): each particle carries its front/back belief (the
depth-mirror twin), the travel direction on the ground plane weighs the heading (walkers
face where they go), and the dynamics include a jump that turns the pose to face the
travel direction (`heading_jump`, about the pelvis's own up axis: `turn_upright`), so that
a heading the observation misses for seconds (sideways walks) is still proposed.

Proposal: plain Condensation ("prior": propagate, weight by p(z | x)) or, the default, the
"optimal" proposal for a Gaussian-mixture observation (each particle drawn from its
dynamics prior times the mixture, weighted by the predictive likelihood), which keeps 200
particles accurate in ~100 dimensions where plain Condensation lags the observations.

:meth:`CondensationTracker.smooth` runs Viterbi over a stored subset of the particles
(Godsill, Doucet & West 2001, "Maximum a posteriori sequence estimation using Monte Carlo
particle filters"), per tracked segment.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from . import kernels, ziggurat
from .config import Interval, Rule, check, validate
from .containers import PoseDensity, PoseEstimate, Silhouette, TrackState
from .dynamics import Dynamics
from .errors import ShapeError
from .numerics import diag_gauss_logpdf, logsumexp
from .resampling import resample, systematic_resample

if TYPE_CHECKING:
    from .pose import PoseSpace


@dataclass(frozen=True)
class TrackerConfig:
    """Condensation tracker settings.

    n_particles: particle count. presence_on / presence_off: hysteresis thresholds on the
    HMM-filtered presence probability (on > off). presence_switch: the HMM's per-frame
    probability that the person appears / leaves. lost_log_ratio: lost track when
    (log mean particle likelihood - log E_p[p]) / P < -lost_log_ratio for lost_frames
    consecutive frames. reinit_fraction: fraction of particles drawn afresh from the
    density each frame (the proposal). jump_probability: the model's per-frame probability
    that the pose jumps anywhere (a draw from the training pose prior); fresh particles are
    importance weighted accordingly, so they take over only when the track is poor.
    likelihood_power: exponent on p(x | z) in the weights (1 = plain
    Condensation; < 1 tempers a very peaked density). n_modes: modes reported per frame.
    pose_from: "mode" (weighted mean of the top mode), "particle" (most likely
    particle) or "observation" (the mean of the observation density's component that holds
    most particle mass: the tracker picks among the per-frame solutions).
    history_particles / history_frames: particles stored per frame for smooth()
    and how many recent tracked frames keep them (default 900 = 30 s at 30 fps: a bound on
    memory, so a long stream costs the same at its end as at its start; frames older than
    that keep their filtered pose in smooth()). smooth_noise_scale: standard-deviation multiplier
    of Q in the smoother's transition (the stored subset is sparser than the filter's
    particle cloud). resampler: resampling scheme. proposal: "prior" (plain Condensation:
    propagate with the dynamics, weight by p(z | x)) or "optimal" (draw each particle from
    its dynamics prior times the observation mixture, weight by the predictive likelihood;
    far better in ~100 dimensions with 200 particles; the proposal uses diag(Q)).
    smooth_output: what smooth() returns per frame: "particle" (the Viterbi particle) or
    "mode" (mean of the stored particles in the Viterbi particle's density component).
    off_frames: the tracker switches off after this many consecutive frames below
    presence_off (coasting on the dynamics meanwhile; at once without a silhouette), so
    that on/off does not flicker. Front/back (with a pose space): twin_weight: share of
    each observation
    component's weight given to its depth-mirror twin (0.5: the silhouette says nothing about
    front/back; 0 disables twins and travel evidence); heading_kappa: von Mises concentration
    of the heading about the travel direction at full confidence (walkers face where they
    go; the causal filter's confidence is capped by how steady the direction has been, see
    _travel_steady); heading_jump: the dynamics' per-frame probability, at full travel confidence,
    that a particle's pose turns (root yaw) to face the travel direction (the proposal
    draws such jumps at the same rate, so the weights stay exact; 0 disables them: then
    a heading the observation keeps missing is never among the particles); jump_turn: the
    axis such a jump turns the root about: "upright", the pelvis's own up axis (a walker
    turns about the vertical, which the pelvis's up axis follows: the body stays as upright
    as it was), or "camera", the camera's y axis (leans the body by up to 2 tau
    sin(delta / 2) under a camera tilted tau: 30 degrees for a half turn under 15; tilt
    suite, seeds 0-7, tracker err 142 -> 133 mm);
    flip_probability: the per-frame hazard that the front/back branch changes (each
    particle's belief about it leaks towards 1/2 by this much per frame); travel_window:
    frames of image trajectory for the travel direction, at TRAVEL_FPS (30) frames/s: a
    stream at another rate uses the same time span (`travel_frames`; 21 frames = 0.7 s, most
    of a gait cycle, so that the foot point's bob over each step averages out: at 15 the
    direction swung by tens of degrees on the shared real clip);
    travel_speed: ground speed (body heights per second) at which the travel direction's
    confidence is 1/2; focal_fov_deg: the vertical field of view assumed to place the
    person on the ground plane (the depth axis' scale; its sign does not depend on it).
    cut_width: a box cut by the left or right image border still places the person (a
    walker coming in at the side: the box height holds), its centre taken cut_width / 2
    box heights inside its inner edge (the body's box width / height, median 0.41 on the
    main direction suite; 0: cut boxes place nobody, as before). height_drop: a box more
    than this fraction lower than the highest of the last 3 places nobody (the mask lost
    the feet or the legs; the height is not the person's), nor does a box cut at the side
    that is more than this fraction higher than the lowest of the last 3 (still coming in).
    depth_cue: weight of the depth-only travel cue of boxes cut by the bottom border (a
    walker near the camera, feet out of the image: no ground position, so no travel
    direction): their depth from the head top's image row (bottom_cut_depth; the camera's
    horizon and height from the whole boxes seen before, _horizon) grows walking away and shrinks
    walking towards, so its trend over travel_window frames says front/back (the twin's
    question) while the ground positions say nothing; its confidence times depth_cue weighs
    the front/back step only (no heading jumps: it does not know the lateral direction);
    0 disables it. width_cue: the same for a stream's first pass, while no horizon is fitted
    yet (the head row says nothing without it): the bottom-cut boxes' depth from their
    width (bottom_cut_width_depth; the width shrinks walking away and grows walking towards
    whatever the camera's height and tilt, but the swinging arms make it noisier than the
    head row, so the head row takes over once the horizon is known); its confidence times
    width_cue weighs the front/back step only; 0: such a pass has no cue until its feet
    appear (a coin flip). head_row_min: the head row's cue needs the camera at least this
    far (body heights) above or below the head top (|1 - c|, c the fitted camera height):
    the head top's row moves by f |1 - c| dz / z^2 for a depth step dz, so with the camera
    near the head's height (a camera tilted 15 degrees down from 3.3 m: c = 1.14) the
    gait's bob outweighs it (walking away read as towards for 10 frames); there the width
    cue serves instead (tilt suite, seeds 0-3: flips 3.6/1.8/1.9 -> 2.8/1.5/1.6; main's
    cameras, c 0.66-0.75, keep the head row: at 0.35 main's flips grew 2.1 -> 2.9).
    swap_margin: a particle is replaced by its twin once its front/back belief favours the
    twin by more than this (log-odds; hysteresis against flip-flopping on sideways walks).
    fixed_lag: frames of delay of the fixed-lag smoother (`fixed_lag()`, the per-frame
    output for live streams; at least travel_window // 2; 0: the smoother's forward pass
    runs only in smooth(), at the end). split_legs (with a pose space): the "mode" outputs
    (pose_from and smooth_output) average only the particles whose leg order (which foot
    is ahead along the pelvis's forward axis, `leg_order`) is the heavier one in
    their density component: one component's particles hold both orders in about half the
    walking frames, and their mean puts the feet together (issue 10: tracker stride 0.50
    of the truth's, below the top mode's 0.54, main direction suite). Off by default: it
    brings the stride to the top mode's (0.50 -> 0.54) but adds joint jumps > 200 mm (main
    suite, seeds 0-3: tracker 59 -> 71, smoothed 39 -> 54) and ~0.28 ms/frame of forward
    kinematics; the smoothed track's continuity is what exports show. leg_switch: the
    causal output's leg order changes only when the other order holds more than this
    share of the top mode's particle weight (0.5: the heavier order every frame;
    hysteresis against jumps between a left- and a right-foot-ahead stride when the
    weight is split). seed: default seed.
    """

    n_particles: int = 200
    presence_on: float = 0.6
    presence_off: float = 0.4
    presence_switch: float = 0.1
    lost_log_ratio: float = 2.0
    lost_frames: int = 2
    reinit_fraction: float = 0.05
    jump_probability: float = 1e-3
    likelihood_power: float = 1.0
    n_modes: int = 4
    pose_from: Literal["mode", "particle", "observation"] = "mode"
    history_particles: int = 32
    history_frames: int = 900
    smooth_noise_scale: float = 3.0
    resampler: Literal["systematic", "stratified", "residual", "multinomial"] = "systematic"
    proposal: Literal["prior", "optimal"] = "optimal"
    smooth_output: Literal["mode", "particle"] = "mode"
    off_frames: int = 8
    twin_weight: float = 0.5
    heading_kappa: float = 6.0
    heading_jump: float = 0.05
    jump_turn: Literal["upright", "camera"] = "upright"
    flip_probability: float = 0.02
    swap_margin: float = 3.0
    travel_window: int = 21
    travel_speed: float = 0.25
    focal_fov_deg: float = 50.0
    cut_width: float = 0.4
    height_drop: float = 0.12
    depth_cue: float = 1.0
    width_cue: float = 1.0
    head_row_min: float = 0.2
    fixed_lag: int = 30
    split_legs: bool = False
    leg_switch: float = 0.7
    seed: int = 0

    constraints: ClassVar[dict[str, Rule]] = {
        "n_particles": Interval(2, 100_000),
        "presence_off": Interval(0.0, 1.0, "neither"),
        "presence_on": Interval("presence_off", 1.0, "neither"),
        "presence_switch": Interval(0.0, 0.5, "neither"),
        "lost_log_ratio": Interval(0.0, None, "neither"),
        "lost_frames": Interval(1, 100_000),
        "reinit_fraction": Interval(0.0, 1.0, "left"),
        "jump_probability": Interval(0.0, 1.0, "neither"),
        "likelihood_power": Interval(0.0, 1.0, "right"),
        "n_modes": Interval(1, 64),
        "history_particles": Interval(1, "n_particles"),
        "history_frames": Interval(0, 1_000_000),
        "smooth_noise_scale": Interval(0.0, None, "neither"),
        "off_frames": Interval(1, 100_000),
        "twin_weight": Interval(0.0, 1.0, "left"),
        "heading_kappa": Interval(0.0, 1000.0),
        "heading_jump": Interval(0.0, 1.0, "left"),
        "flip_probability": Interval(0.0, 0.5, "neither"),
        "swap_margin": Interval(0.0, 100.0),
        "travel_window": Interval(3, 10_000),
        "travel_speed": Interval(0.0, None, "neither"),
        "focal_fov_deg": Interval(5.0, 150.0),
        "cut_width": Interval(0.0, 2.0),
        "height_drop": Interval(0.0, 1.0, "right"),
        "depth_cue": Interval(0.0, 1.0),
        "width_cue": Interval(0.0, 1.0),
        "head_row_min": Interval(0.0, 10.0),
        "fixed_lag": Interval(0, 100_000),
        "leg_switch": Interval(0.5, 1.0, "left"),
        "seed": Interval(0, 2**63 - 1),
    }
    #: Stored smoothing history (history_particles x history_frames poses): memory bound.
    MAX_HISTORY = 20_000_000

    def __post_init__(self) -> None:
        validate(self)
        n = self.history_particles * self.history_frames
        check(
            n <= self.MAX_HISTORY,
            "history_frames",
            f"history_particles * history_frames must be <= {self.MAX_HISTORY:,} (memory)",
            n,
        )


# --------------------------------------------------------------------- kernels
def component_log_likelihoods(density: PoseDensity, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """log(w_k N(x_i; mu_k, diag(v_k))) for particles x (N, P) -> (N, K) (paper eq. 2).

    Expanded into matrix products: sum_p (x - mu)^2 / v = x^2 @ (1/v)^T - 2 x @ (mu/v)^T
    + sum mu^2 / v, O(N K P) flops in BLAS instead of an (N, K, P) temporary.
    """
    return kernels.diag_gauss_mixture(
        _c(x), _c(density.means), _c(density.variances), _c(density.weights)
    )


def _mixture_terms(
    density: PoseDensity, x: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """component_log_likelihoods (N, K) and their log-sum-exp per particle, log p(x_i)
    (N,), in one compiled call (kernels.mixture_terms)."""
    return kernels.mixture_terms(
        _c(x), _c(density.means), _c(density.variances), _c(density.weights)
    )


def _c(a: NDArray) -> NDArray[np.float64]:
    """a as a writeable C-contiguous float64 array (the kernels' signatures); no copy when
    it is one already."""
    return kernels.arg(a, np.float64)


def component_log_likelihoods_numpy(
    density: PoseDensity, x: NDArray[np.float64]
) -> NDArray[np.float64]:
    """`component_log_likelihoods` as matrix products (numerics.diag_gauss_logpdf): the
    reference formulation of the kernel."""
    return diag_gauss_logpdf(x, density.means, density.variances, density.weights)


def optimal_proposal(
    prior_mean: NDArray[np.float64],
    noise_var: NDArray[np.float64],
    density: PoseDensity,
    rng: np.random.Generator,
    parents: NDArray[np.intp] | None = None,
    out: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Draw x_i from p(x | x_{t-1}^i, z_t) and return the predictive log-likelihoods.

    With a diagonal transition N(x; m_i, diag(q)) (q = noise_var (P,), prior means m_i
    (N, P)) and the observation mixture sum_k w_k N(x; mu_k, diag(V_k)) (paper eq. 2), the
    per-particle posterior is a mixture: component k with probability
    proportional to w_k N(mu_k; m_i, diag(q + V_k)), then x ~ N((m_i / q + mu_k / V_k) s_k,
    s_k) with s_k = 1 / (1 / q + 1 / V_k). The importance weight of such a draw is the
    predictive likelihood log p(z | x_{t-1}^i) = log sum_k w_k N(mu_k; m_i, q + V_k)
    (Doucet, Godsill & Andrieu 2000, "optimal" proposal). Returns x (N, P), log_pred (N,).

    parents: optional (N,) indices into the rows of prior_mean (then (U, P), the distinct
    prior means after resampling): particle i has prior mean prior_mean[parents[i]]; the
    predictive likelihoods are computed once per distinct row.

    One compiled loop (kernels.optimal_draws) after the same random draws as
    `optimal_proposal_numpy` (N uniforms, then N x P normals): the same states to rounding.
    out: an optional (N, P) float64 buffer the normals are drawn into (the same values).
    """
    u, e = _optimal_randoms(prior_mean, rng, parents, out)
    return kernels.optimal_draws(
        _c(prior_mean),
        _c(noise_var),
        _c(density.means),
        _c(density.variances),
        _c(density.weights),
        np.arange(u.shape[0], dtype=np.int64) if parents is None else parents.astype(np.int64),
        u,
        e,
    )


def _optimal_randoms(
    prior_mean: NDArray[np.float64],
    rng: np.random.Generator,
    parents: NDArray[np.intp] | None,
    out: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The optimal proposal's random draws: N uniforms, then N x P standard normals (into
    out when it has that shape: drawing into a kept buffer spares a 150 kB allocation)."""
    n = prior_mean.shape[0] if parents is None else parents.shape[0]
    shape = (n, prior_mean.shape[1])
    if out is None or out.shape != shape:
        out = np.empty(shape)
    return uniform_normal_draws(rng, n, out), out


_MASK64 = (1 << 64) - 1
_NONE = np.empty(0)


def uniform_normal_draws(
    rng: np.random.Generator, n_uniform: int, out: NDArray[np.float64]
) -> NDArray[np.float64]:
    """rng.random(n_uniform) (returned), then rng.standard_normal(out=out) (out: a
    C-contiguous float64 array): the same values and the same generator state after
    (`proposal_draws`)."""
    return proposal_draws(rng, n_uniform, out)[0]


def proposal_draws(
    rng: np.random.Generator,
    n_uniform: int,
    out: NDArray[np.float64],
    pop: int = 0,
    n_choice: int = 0,
    n_uniform2: int = 0,
    out2: NDArray[np.float64] = _NONE,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """These Generator calls in this order: u = rng.random(n_uniform),
    rng.standard_normal(out=out), where = rng.choice(pop, n_choice, replace=False) (when
    n_choice > 0), u2 = rng.random(n_uniform2), rng.standard_normal(out=out2) (out, out2:
    C-contiguous float64 arrays); returns (u, where, u2), the same values and the same
    generator state after as NumPy's calls.

    For NumPy's default bit generator (PCG64) one compiled call (kernels.pcg64_draws:
    NumPy's algorithms on the generator's state, ~4 ns per normal here against NumPy's
    ~13, no per-call overhead; the tracker's proposal draws 19,200 normals per frame),
    when `pcg64_draws_match` (once per process); else NumPy's own calls."""
    bg = rng.bit_generator
    if (
        type(bg) is not np.random.PCG64
        or not (out.flags.c_contiguous and out2.flags.c_contiguous)
        or not pcg64_draws_match()
    ):
        return _numpy_draws(rng, n_uniform, out, pop, n_choice, n_uniform2, out2)
    if _pcg64_struct_matches():  # the bit generator's own state, in place
        with bg.lock:
            return kernels.pcg64_draws_at(
                bg.ctypes.state_address,
                n_uniform,
                out.reshape(-1),
                pop,
                n_choice,
                n_uniform2,
                out2.reshape(-1),
                *_TABLES,
            )
    st = bg.state
    words = st["state"]
    x, inc = words["state"], words["inc"]
    w = np.array(
        [x >> 64, x & _MASK64, inc >> 64, inc & _MASK64, st["has_uint32"], st["uinteger"]],
        dtype=np.uint64,
    )
    draws = kernels.pcg64_draws(
        w, n_uniform, out.reshape(-1), pop, n_choice, n_uniform2, out2.reshape(-1), *_TABLES
    )
    words["state"] = (int(w[0]) << 64) | int(w[1])
    st["has_uint32"], st["uinteger"] = int(w[4]), int(w[5])
    bg.state = st
    return draws


_TABLES = (ziggurat.KI, ziggurat.WI, ziggurat.FI)


def _numpy_draws(
    rng: np.random.Generator,
    n_uniform: int,
    out: NDArray[np.float64],
    pop: int = 0,
    n_choice: int = 0,
    n_uniform2: int = 0,
    out2: NDArray[np.float64] = _NONE,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """`proposal_draws` by NumPy's Generator calls: the reference formulation."""
    u = rng.random(n_uniform)
    rng.standard_normal(out=out)
    where = rng.choice(pop, size=n_choice, replace=False) if n_choice else np.zeros(0, np.int64)
    u2 = rng.random(n_uniform2)
    rng.standard_normal(out=out2)
    return u, where, u2


@lru_cache(maxsize=1)
def pcg64_draws_match() -> bool:
    """kernels.pcg64_draws draws what this NumPy's Generator draws and leaves the same
    state: uniforms, 200,000 standard normals (~50 through the ziggurat's tail, ~1,400
    through its wedges), choices without replacement of several sizes (after a bounded
    draw's buffered 32-bit half, and without). Checked once per process, so that a NumPy
    whose algorithms or tables differ gets its own draws, not different tracks."""
    ref, mine = np.random.default_rng(20261218), np.random.default_rng(20261218)
    e_ref, e = np.empty(200_000), np.empty(200_000)
    cases = [(7, e_ref, e, 200, 10, 3), (0, _NONE, _NONE, 200, 11, 0), (5, _NONE, _NONE, 3, 3, 1)]
    cases += [(1, np.empty(96), np.empty(96), 10_000, 1, 9), (2, _NONE, _NONE, 1, 1, 0)]
    for n_u, o_ref, o, pop, k, n_u2 in cases:
        f_ref, f = np.empty((n_u2, 4)), np.empty((n_u2, 4))
        want = _numpy_draws(ref, n_u, o_ref, pop, k, n_u2, f_ref)
        bg = mine.bit_generator
        st = bg.state
        x, inc = st["state"]["state"], st["state"]["inc"]
        w = np.array(
            [x >> 64, x & _MASK64, inc >> 64, inc & _MASK64, st["has_uint32"], st["uinteger"]],
            dtype=np.uint64,
        )
        got = kernels.pcg64_draws(w, n_u, o, pop, k, n_u2, f.reshape(-1), *_TABLES)
        st["state"]["state"] = (int(w[0]) << 64) | int(w[1])
        st["has_uint32"], st["uinteger"] = int(w[4]), int(w[5])
        bg.state = st
        same = all(np.array_equal(a, b) for a, b in zip(want, got, strict=True))
        if not (same and np.array_equal(o, o_ref) and np.array_equal(f, f_ref)):
            return False
        if ref.bit_generator.state != bg.state:
            return False
    return True


@lru_cache(maxsize=1)
def _pcg64_struct_matches() -> bool:
    """kernels.pcg64_draws_at reads and writes PCG64's state struct as PCG64.state has it
    (the words' order, the 32-bit buffer's fields): checked once per process on draws
    that leave a buffered half and use one; else proposal_draws goes through PCG64.state."""
    ref, mine = np.random.default_rng(7), np.random.default_rng(7)
    # (choice(200, 10) takes 19 bounded 32-bit draws: it leaves a buffered half, which
    # the next case's first draw uses)
    for pop, k in [(200, 10), (200, 9), (50, 0)]:
        o_ref, o = np.empty((3, 5)), np.empty((3, 5))
        want = _numpy_draws(ref, 4, o_ref, pop, k, 2, _NONE)
        got = kernels.pcg64_draws_at(
            mine.bit_generator.ctypes.state_address, 4, o.reshape(-1), pop, k, 2, _NONE, *_TABLES
        )
        same = all(np.array_equal(a, b) for a, b in zip(want, got, strict=True))
        if not (
            same
            and np.array_equal(o, o_ref)
            and ref.bit_generator.state == mine.bit_generator.state
        ):
            return False
    return True


def optimal_proposal_numpy(
    prior_mean: NDArray[np.float64],
    noise_var: NDArray[np.float64],
    density: PoseDensity,
    rng: np.random.Generator,
    parents: NDArray[np.intp] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`optimal_proposal` by NumPy array operations: the reference formulation."""
    var_k = density.variances
    pred = diag_gauss_logpdf(prior_mean, density.means, noise_var[None, :] + var_k, density.weights)
    log_pred = logsumexp(pred, axis=1)
    resp = np.exp(pred - log_pred[:, None])
    if parents is not None:
        prior_mean, resp, log_pred = prior_mean[parents], resp[parents], log_pred[parents]
    cum = np.cumsum(resp, axis=1)
    u = rng.random(prior_mean.shape[0])
    k = np.minimum(np.sum(cum < u[:, None] * cum[:, -1:], axis=1), var_k.shape[0] - 1)
    # per-component pieces (K, P): x = (s_k / q) m + s_k mu_k / V_k + sqrt(s_k) e
    inv_q = 1.0 / noise_var
    s = 1.0 / (inv_q[None, :] + 1.0 / var_k)
    gain, offset, sd = s * inv_q[None, :], s * density.means / var_k, np.sqrt(s)
    x = gain[k]
    x *= prior_mean
    x += offset[k]
    e = rng.standard_normal(x.shape)
    e *= sd[k]
    x += e
    return x, log_pred


class _Draws:
    """Given random draws posing as a Generator (random(n) -> u, standard_normal(shape) ->
    e): the NumPy formulations of the fused kernels replayed on the kernels' inputs."""

    def __init__(self, u: NDArray[np.float64], e: NDArray[np.float64]) -> None:
        self.u, self.e = u, e

    def random(self, n: int) -> NDArray[np.float64]:
        return self.u[:n]

    def standard_normal(self, shape: tuple[int, int]) -> NDArray[np.float64]:
        return self.e.reshape(shape).copy()


def optimal_step_numpy(
    prior_mean: NDArray[np.float64],
    q: NDArray[np.float64],
    means: NDArray[np.float64],
    variances: NDArray[np.float64],
    weights: NDArray[np.float64],
    rows: NDArray[np.int64],
    u: NDArray[np.float64],
    e: NDArray[np.float64],
    where: NDArray[np.int64],
    fresh: NDArray[np.float64],
) -> tuple[NDArray[np.float64], ...]:
    """kernels.optimal_step by NumPy array operations (optimal_proposal_numpy on the same
    draws, the fresh rows, the component terms and their log-sum-exp): the reference."""
    dens = PoseDensity(weights, means, variances)
    x, lobs = optimal_proposal_numpy(prior_mean, q, dens, _Draws(u, e), rows)  # type: ignore[arg-type]
    x[where] = fresh
    comp = component_log_likelihoods_numpy(dens, x)
    lpdf = logsumexp(comp, axis=1)
    lobs[where] = lpdf[where]
    return x, comp, lpdf, lobs


def log_expected_density(density: PoseDensity) -> float:
    """log E_{x~p}[p(x)] = log integral p(x)^2 dx for the diagonal Gaussian mixture:
    sum_jk w_j w_k N(mu_j; mu_k, V_j + V_k). The typical mean likelihood of particles that
    are distributed like the density itself. One compiled loop
    (kernels.log_expected_density; `log_expected_density_numpy` with NumPy)."""
    return float(
        kernels.log_expected_density(_c(density.means), _c(density.variances), _c(density.weights))
    )


def log_expected_density_numpy(density: PoseDensity) -> float:
    """`log_expected_density` by NumPy array operations: the reference formulation."""
    v = density.variances[:, None, :] + density.variances[None, :, :]  # (K, K, P)
    d = density.means[:, None, :] - density.means[None, :, :]
    lg = -0.5 * np.sum(d * d / v + np.log(2 * np.pi * v), axis=2)
    lw = np.log(np.maximum(density.weights, 1e-300))
    return float(logsumexp((lg + lw[:, None] + lw[None, :]).ravel(), axis=0))


def count_mode_flips(poses: NDArray[np.float64], threshold: float) -> int:
    """Number of large jumps ||x_t - x_{t-1}|| > threshold between consecutive frames of
    poses (T, P); pairs involving a NaN row (tracker off) are not counted. Left/right and
    front/back swaps show up as such jumps in the pose vector."""
    return int(np.count_nonzero(mode_flip_frames(poses, threshold)))


def mode_flip_frames(poses: NDArray[np.float64], threshold: float) -> NDArray[np.bool_]:
    """(T,) boolean: frame t jumps by more than `threshold` from frame t-1 (see
    count_mode_flips)."""
    x = np.asarray(poses, dtype=np.float64)
    if x.ndim != 2:
        raise ShapeError(f"poses must have shape (T, P), got {x.shape}")
    out = np.zeros(x.shape[0], dtype=bool)
    if x.shape[0] > 1:
        jump = np.linalg.norm(x[1:] - x[:-1], axis=1)
        out[1:] = np.isfinite(jump) & (jump > threshold)
    return out


def _mean_log(log_values: NDArray[np.float64]) -> float:
    """log mean exp(log_values) (the NumPy formulation of kernels.mean_log)."""
    return float(logsumexp(log_values, axis=0) - np.log(len(log_values)))


def _normalise(logw: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weights from log weights, summing to 1 (the NumPy formulation of
    kernels.particle_weights)."""
    w = np.exp(logw - logw.max())
    return w / w.sum()


# ---------------------------------------------------------- leg order (split_legs)
def leg_order(space: PoseSpace, x: NDArray[np.float64]) -> NDArray[np.bool_]:
    """x (N, P) -> (N,) whether the skeleton's first foot (with a mirrored twin foot) is
    ahead of its mirror along the pelvis's forward axis on the ground plane: the body's
    own leg order, whatever the heading. All False for a skeleton without such feet."""
    feet = _foot_joints(space)
    if feet is None or x.shape[0] == 0:
        return np.zeros(x.shape[0], bool)
    fl, fr = feet
    j = space.joints_camera(x)
    h = space.heading(x)
    d = j[:, fl] - j[:, fr]
    return d[:, 0] * np.sin(h) + d[:, 2] * np.cos(h) > 0.0


def leg_order_mean(
    x: NDArray[np.float64],
    w: NDArray[np.float64],
    ahead: NDArray[np.bool_],
    order: bool | None = None,
) -> NDArray[np.float64]:
    """The weighted mean (P,) of the particles x (N, P) (weights w (N,)) whose leg order
    (ahead (N,), `leg_order`) is `order` (None: the heavier order): averaging a
    left-foot-ahead and a right-foot-ahead pose puts the feet together, so the other
    order's particles are left out."""
    if order is None:
        order = bool(w[ahead].sum() >= w[~ahead].sum())
    side = ahead if order else ~ahead
    return w[side] @ x[side] / w[side].sum()


@lru_cache(maxsize=8)
def _foot_joints(space: PoseSpace) -> tuple[int, int] | None:
    """Indices (in joint_names) of the first foot joint with a mirror, and of its mirror
    (None: no such joint)."""
    from .pose import mirror_name

    names = list(space.joint_names)
    for i, n in enumerate(names):
        m = mirror_name(n, names)
        if "foot" in n.lower() and m != n:
            return i, names.index(m)
    return None


# ------------------------------------------------------------ front/back evidence
def ground_position(
    silhouette: Silhouette | None, fov_deg: float, cut_width: float = 0.0
) -> NDArray[np.float64]:
    """The person's position on the ground plane in body heights, (2,) = (x, z) in camera
    axes, from the silhouette's bounding box: depth z = f / h (h the box height in pixels,
    f from the vertical field of view fov_deg), lateral x = (u - c_x) / h at the foot point
    u. A box cut by the left or the right image border only (a person walking in or out at
    the side) keeps the person's height, so z holds; its inner edge is the body's far
    edge, so u = that edge -+ cut_width / 2 * h (cut_width: the body's box width / height;
    0: such boxes are unusable). NaN when there is no silhouette, or its box touches the
    top or the bottom border or both sides (the height is not the person's)."""
    return _ground(_box(silhouette), fov_deg, cut_width)


#: a present silhouette's box as the ground and depth cues read it: (x, y, w, h, image
#: height, image width, cut at the left, cut at the right); None without a silhouette
_Box = tuple[float, float, float, float, float, float, bool, bool]


def _box(silhouette: Silhouette | None) -> _Box | None:
    """The silhouette's box, image size and side cuts, computed once per frame (the ground
    position and both bottom-cut depths read them)."""
    if silhouette is None or not silhouette.present:
        return None
    x, y, w, h = silhouette.bbox
    img_h, img_w = _image_size(silhouette)
    return x, y, w, h, img_h, img_w, x <= 1, x + w >= img_w - 2


def _ground(box: _Box | None, fov_deg: float, cut_width: float) -> NDArray[np.float64]:
    """ground_position of a box (`_box`)."""
    if box is None:
        return np.full(2, np.nan)
    x, y, w, h, img_h, img_w, left, right = box
    if h < 8 or y <= 1 or y + h >= img_h - 2 or (left and right):
        return np.full(2, np.nan)
    u = x + 0.5 * w
    if left or right:
        if cut_width <= 0:
            return np.full(2, np.nan)
        u = x + w - 0.5 * cut_width * h if left else x + 0.5 * cut_width * h
    f = 0.5 * img_h / _half_tan(fov_deg)
    return np.array([(u - 0.5 * img_w) / h, f / h])


@lru_cache(maxsize=16)
def _half_tan(fov_deg: float) -> float:
    """tan(fov / 2) of a field of view in degrees (asked per frame: cached)."""
    return float(np.tan(np.radians(fov_deg) / 2))


def bottom_cut_depth(
    silhouette: Silhouette | None, fov_deg: float, horizon: tuple[float, float] | None
) -> float:
    """The depth (body heights) of a person whose box is cut by the bottom image border
    only (feet out of the image: the box height is not the person's) from the head top's
    image row y and the camera's horizon = (horizon row y_h, camera height c in body
    heights; see _horizon): a point at a fixed height closes in on the horizon row as it
    recedes, the head top at y - y_h = f (1 - c) / z, so z = f |1 - c| / |y - y_h|
    (walking away the head top closes in on the horizon, walking towards it moves off it,
    whether the camera is below the head or above it). Only its trend is used
    (_depth_travel). NaN for any other box, without a horizon, and within 5% of the image
    height of the horizon row (no cue there)."""
    return _cut_depth(_box(silhouette), fov_deg, horizon)


def _cut_depth(box: _Box | None, fov_deg: float, horizon: tuple[float, float] | None) -> float:
    """bottom_cut_depth of a box (`_box`)."""
    if box is None or horizon is None:
        return float("nan")
    _, y, _, h, img_h, _, left, right = box
    d = abs(y - horizon[0])
    if h < 8 or y <= 1 or y + h < img_h - 2 or left or right or d < 0.05 * img_h:
        return float("nan")
    return abs(1.0 - horizon[1]) * 0.5 * img_h / _half_tan(fov_deg) / d


#: The body's box width / height (median 0.41 on the main direction suite, see cut_width):
#: the scale of bottom_cut_width_depth (its trend's speed in body heights per second).
BODY_ASPECT = 0.4


def bottom_cut_width_depth(silhouette: Silhouette | None, fov_deg: float) -> float:
    """The depth (body heights) of a person whose box is cut by the bottom image border
    only, from the box width w (pixels): z = BODY_ASPECT f / w, the width of a body at
    depth z being about BODY_ASPECT body heights. Unlike bottom_cut_depth it needs no
    horizon and no camera height (a width shrinks with depth whether the camera looks down
    or up), so a stream's first pass has a front/back cue before any whole box was seen;
    the arms' and legs' swing make it noisier. Only its trend is used (_depth_travel). NaN
    for any other box."""
    return _cut_width_depth(_box(silhouette), fov_deg)


def _cut_width_depth(box: _Box | None, fov_deg: float) -> float:
    """bottom_cut_width_depth of a box (`_box`)."""
    if box is None:
        return float("nan")
    _, y, w, h, img_h, _, left, right = box
    if h < 8 or w < 4 or y <= 1 or y + h < img_h - 2 or left or right:
        return float("nan")
    return BODY_ASPECT * 0.5 * img_h / _half_tan(fov_deg) / w


def _image_size(silhouette: Silhouette) -> tuple[float, float]:
    """(height, width) of the image the silhouette's box lives in (pixels; from the mask's
    shape, without building the mask)."""
    h, w = silhouette.shape
    return h / silhouette.scale, w / silhouette.scale


def _travel_fit(ground: NDArray[np.float64], fps: float, speed0: float) -> tuple[float, float]:
    """Least-squares ground velocity over a window ground (W, 2) (NaN rows skipped) ->
    (direction atan2(v_x, v_z) radians, confidence in [0, 1)): speed^2 / (speed^2 +
    speed0^2 + 4 se^2), speeds in body heights per second, se the velocity's standard error.
    One compiled loop (kernels.travel_fit; `_travel_fit_numpy` the NumPy formulation)."""
    theta, conf = kernels.travel_fit(_c(ground), float(fps), float(speed0))
    return float(theta), float(conf)


def _travel_fit_numpy(
    ground: NDArray[np.float64], fps: float, speed0: float
) -> tuple[float, float]:
    """`_travel_fit` by NumPy array operations: the reference formulation."""
    ok = np.all(np.isfinite(ground), axis=1)
    if ok.sum() < max(5, len(ground) // 2):
        return 0.0, 0.0
    t = np.flatnonzero(ok).astype(np.float64)
    g = ground[ok]
    tc = t - t.mean()
    sxx = float(tc @ tc)
    v = (tc @ (g - g.mean(axis=0))) / sxx  # (2,) per frame
    resid = g - g.mean(axis=0) - tc[:, None] * v
    se2 = float(np.sum(resid**2) / max(len(t) - 2, 1) / sxx) * fps**2
    speed2 = float(v @ v) * fps**2
    return float(np.arctan2(v[0], v[1])), speed2 / (speed2 + speed0**2 + 4.0 * se2)


#: the frame rate at which TrackerConfig.travel_window is given
TRAVEL_FPS = 30.0


def travel_frames(window: int, fps: float) -> int:
    """travel_window (frames at TRAVEL_FPS) as frames at fps: the same time span, odd (a
    window centred on its frame), at least 3."""
    if abs(fps - TRAVEL_FPS) < 1e-6:
        return window
    n = max(3, round(window * fps / TRAVEL_FPS))
    return n if n % 2 else n + 1


def travel_direction(
    ground: NDArray[np.float64], fps: float, cfg: TrackerConfig
) -> tuple[float, float]:
    """The latest travel direction from the recent ground positions (W, 2): (radians in the
    heading convention of PoseSpace.heading, confidence in [0, 1))."""
    if len(ground) < 3:
        return 0.0, 0.0
    return _travel_fit(ground, fps, cfg.travel_speed)


def travel_directions(
    ground: NDArray[np.float64], fps: float, cfg: TrackerConfig
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Offline: the travel direction and confidence of every frame of ground (T, 2) from a
    window of travel_window frames centred on it -> (T,), (T,)."""
    n, half = len(ground), cfg.travel_window // 2
    theta, conf = np.zeros(n), np.zeros(n)
    for t in range(n):
        if np.isfinite(ground[t, 0]):
            lo, hi = max(0, t - half), min(n, t + half + 1)
            theta[t], conf[t] = _travel_fit(ground[lo:hi], fps, cfg.travel_speed)
    return theta, conf


def turn_heading(x: NDArray[np.float64], delta: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pose vectors x (N, P) (or states (N, order, P)) with the root turned about the
    camera's vertical (y) axis by delta (N,) radians: the first 6 entries are the root's
    6-D rotation in the camera frame (two columns, each rotated by R_y(delta)), so
    PoseSpace.heading grows by exactly delta; the body's local rotations are unchanged."""
    out = np.array(x, dtype=np.float64, copy=True)
    d = np.asarray(delta, dtype=np.float64).reshape((-1,) + (1,) * (out.ndim - 2))
    c, s = np.cos(d), np.sin(d)
    for o in (0, 3):
        a, b = out[..., o].copy(), out[..., o + 2].copy()
        out[..., o] = c * a + s * b
        out[..., o + 2] = c * b - s * a
    return out


def body_up_axis(space: PoseSpace) -> NDArray[np.float64]:
    """The pelvis's up axis in the pelvis frame (3,), towards the head: forward x left
    (PoseSpace's forward axis is left x up, the left axis the one the pelvis mirror flips),
    so unit and orthogonal to the forward axis."""
    _, _, b = space._mirror()  # sets the forward axis; b[0] = E_pelvis^T
    e = b[0].T
    _, evecs = np.linalg.eigh(0.5 * (e + e.T))
    up = np.cross(space._forward_axis, evecs[:, 0])  # the sign of the left axis is free here
    return up / np.linalg.norm(up)


def turn_upright(
    states: NDArray[np.float64],
    theta: float,
    forward: NDArray[np.float64],
    up: NDArray[np.float64],
) -> NDArray[np.float64]:
    """states (J, order, P) with the root turned about the pelvis's own up axis (up, in
    the pelvis frame, of the first time slice; every slice by the same rotation) so that
    PoseSpace.heading becomes theta. A walker turns about the world's vertical, which its
    pelvis's up axis follows; turning about the camera's y axis instead (turn_heading)
    leans a body seen by a camera tilted tau by up to 2 tau sin(delta / 2) for a turn by
    delta (30 degrees for a half turn under 15 degrees). Closed form: the forward axis v
    about the unit axis u after an angle d is v_par + cos d v_perp + sin d (u x v_perp);
    its heading is theta where it is orthogonal to n = (cos theta, 0, -sin theta) and
    points along (sin theta, 0, cos theta): B cos d + C sin d = -A, two roots, the one
    facing theta kept (a forward axis too close to u to reach theta gets the nearest)."""
    from .pose import rotation_from_6d

    r = rotation_from_6d(states[:, 0, :6])  # (J, 3, 3)
    v, u = r @ forward, r @ up  # (J, 3) camera frame
    v_par = np.sum(v * u, axis=1, keepdims=True) * u
    v_perp = v - v_par
    w = np.cross(u, v_perp)
    n = np.array([math.cos(theta), 0.0, -math.sin(theta)])
    m = np.array([math.sin(theta), 0.0, math.cos(theta)])
    a, b, c = v_par @ n, v_perp @ n, w @ n
    phi = np.arctan2(c, b)
    alpha = np.arccos(np.clip(-a / np.maximum(np.hypot(b, c), 1e-12), -1.0, 1.0))
    d = np.stack([phi + alpha, phi - alpha])  # (2, J)
    facing = v_par @ m + np.cos(d) * (v_perp @ m) + np.sin(d) * (w @ m)
    d = d[np.argmax(facing, axis=0), np.arange(len(u))]
    # Rodrigues: rot = I + sin d K + (1 - cos d) K^2, K the cross-product matrix of u
    k = np.zeros((len(u), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
    rot = np.eye(3) + np.sin(d)[:, None, None] * k + (1 - np.cos(d))[:, None, None] * (k @ k)
    out = np.array(states, dtype=np.float64, copy=True)
    for o in (0, 3):
        out[:, :, o : o + 3] = np.einsum("jab,jkb->jka", rot, states[:, :, o : o + 3])
    return out


def heading_evidence(
    heading: NDArray[np.float64], theta: float, kappa: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """von Mises log-evidence (unnormalised) that a walker with these headings (N,) travels
    along theta: kappa cos(heading - theta), and the same for the twins (heading
    pi - heading): -kappa cos(heading + theta). Returns (N,), (N,)."""
    return kappa * np.cos(heading - theta), -kappa * np.cos(heading + theta)


def front_back_numpy(
    branch: NDArray[np.float64],
    heading: NDArray[np.float64],
    d_obs: NDArray[np.float64],
    theta: float,
    kappa: float,
    hazard: float,
    power: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """kernels.front_back by NumPy array operations (log z, belief; heading empty: no
    heading evidence): the reference formulation of the kernel."""
    if heading.shape[0] == branch.shape[0]:
        e, e_twin = heading_evidence(heading, theta, kappa)
    else:
        e = e_twin = np.zeros(branch.shape[0])
    l0 = np.logaddexp(np.log1p(-hazard) + branch, np.log(hazard)) - np.logaddexp(
        np.log(hazard) + branch, np.log1p(-hazard)
    )
    there = e_twin + power * d_obs
    log_z = np.logaddexp(-np.logaddexp(0.0, -l0) + e, -np.logaddexp(0.0, l0) + there)
    return log_z, l0 + e - there


@dataclass(frozen=True)
class TrackRecord:
    """One frame of history. states (M, order, P) float32, emission (M,) float32 (log p(z | x)),
    emission_twin (M,) float32 (log p(z | twin(x))), heading (M,) float32 (radians) and labels
    (M,) (each particle's most responsible density component) are None for frames whose
    particles fell out of the history window or were not tracked. ground: (2,) the person's
    ground-plane position (x, z) in body heights (NaN without a usable silhouette)."""

    tracked: bool
    new_segment: bool
    pose: NDArray[np.float64]
    states: NDArray[np.float32] | None
    emission: NDArray[np.float32] | None
    labels: NDArray[np.int16] | None = None
    emission_twin: NDArray[np.float32] | None = None
    heading: NDArray[np.float32] | None = None
    ground: NDArray[np.float64] = field(default_factory=lambda: np.full(2, np.nan))

    def without_particles(self) -> TrackRecord:
        return TrackRecord(
            self.tracked, self.new_segment, self.pose, None, None, ground=self.ground
        )


@dataclass
class _Proposal:
    """The particles of one frame before weighting: states (N, order, P); lobs (N,) the
    observation term of each weight; lpdf (N,) log p(z | x_t); comp (N, K) per-component
    log-likelihoods; log_corr (N,) importance corrections of fresh draws; fresh: drawn
    afresh from the density (a (re)start); branch (N,): each particle's front/back belief,
    log P(the pose is x) - log P(it is twin(x)) (0 for fresh draws; None without twins)."""

    states: NDArray[np.float64]
    lobs: NDArray[np.float64]
    lpdf: NDArray[np.float64]
    comp: NDArray[np.float64]
    log_corr: NDArray[np.float64]
    fresh: bool
    branch: NDArray[np.float64] | None = None
    heading: NDArray[np.float64] | None = None


class _Window:
    """The last n (2,) rows appended (a deque's maxlen window) as one C-contiguous (k, 2)
    view of a kept (2 n, 2) buffer: no array built from a deque per frame."""

    def __init__(self, n: int) -> None:
        self.n = self.maxlen = n  # (maxlen: as a deque names it)
        self.buf = np.empty((2 * n, 2))
        self.lo = self.hi = 0

    def append(self, row: NDArray[np.float64]) -> None:
        if self.hi == self.buf.shape[0]:  # full: the window's last n - 1 rows to the front
            keep = self.hi - self.lo - (self.hi - self.lo == self.n)
            self.buf[:keep] = self.buf[self.hi - keep : self.hi]
            self.lo, self.hi = 0, keep
        self.buf[self.hi] = row
        self.hi += 1
        if self.hi - self.lo > self.n:
            self.lo += 1

    def clear(self) -> None:
        self.lo = self.hi = 0

    def __len__(self) -> int:
        return self.hi - self.lo

    def rows(self) -> NDArray[np.float64]:
        """The window (k, 2), oldest first (a view: valid until the next append)."""
        return self.buf[self.lo : self.hi]


@dataclass
class _Forward:
    """The smoother's forward (max-product) pass over the current segment: its frames,
    back-pointers (one (C,) array per frame after the first), the scores delta (C,) of the
    latest frame's candidates cand (C, order, P)."""

    frames: deque[int] = field(default_factory=deque)
    back: deque[NDArray[np.int16]] = field(default_factory=deque)
    delta: NDArray[np.float64] | None = None
    cand: NDArray[np.float64] | None = None

    def reset(self) -> None:
        self.frames, self.back, self.delta, self.cand = deque(), deque(), None, None

    def copy(self) -> _Forward:
        return _Forward(deque(self.frames), deque(self.back), self.delta, self.cand)


class CondensationTracker:
    """Self-(re)initialising Condensation tracker (one verb: :meth:`update`).

    dynamics: a fitted :class:`Dynamics` over pose vectors of dimension P.
    cfg: :class:`TrackerConfig`. seed: overrides cfg.seed (same seed -> same output).
    space: the :class:`PoseSpace` of the pose vectors; with it the tracker resolves the
    depth-mirror ambiguity (twins in the observation, travel direction on the heading).
    """

    def __init__(
        self,
        dynamics: Dynamics,
        cfg: TrackerConfig | None = None,
        seed: int | None = None,
        space: PoseSpace | None = None,
    ) -> None:
        self.dynamics = dynamics
        self.cfg = cfg if cfg is not None else TrackerConfig()
        window = travel_frames(self.cfg.travel_window, dynamics.fps)
        if window != self.cfg.travel_window:  # the same time span at the stream's rate
            lag = self.cfg.fixed_lag and max(self.cfg.fixed_lag, window // 2)
            self.cfg = replace(self.cfg, travel_window=window, fixed_lag=lag)
        self.seed = self.cfg.seed if seed is None else int(seed)
        self.rng = np.random.default_rng(self.seed)
        if space is not None and space.dim != dynamics.dim:
            raise ShapeError(f"space must have P={dynamics.dim} like the dynamics, got {space.dim}")
        self.space = space
        self._up: NDArray[np.float64] | None = None  # body_up_axis(space), on first use
        # kept buffers: diag(Q) as the kernels take it (the dynamics' copy is read-only),
        # and the proposal's N x P normals
        self._noise_var = np.array(dynamics.noise_var, dtype=np.float64)
        self._normals = np.empty((self.cfg.n_particles, dynamics.dim))
        m = round(self.cfg.reinit_fraction * self.cfg.n_particles)
        self._fresh_normals = np.empty((m, dynamics.dim))  # _fresh's draws in _propose
        self._means = np.empty((2 * self.cfg.n_particles, dynamics.dim))
        self.reset()

    def reset(self) -> None:
        """Forget particles and history; keep the random stream."""
        # the distinct particles behind self.particles: (U, order, P) and (N,) indices with
        # particles = distinct[parents] (resampling duplicates; dynamics run once per row)
        self._distinct: NDArray[np.float64] | None = None
        self._parents: NDArray[np.intp] | None = None
        self._branch: NDArray[np.float64] | None = None  # (N,) front/back log-odds
        self.presence_posterior = 0.0
        self.tracking = False
        self.switches = 0  # on/off changes so far
        self._lost_count = 0
        self._off_count = 0
        self._leg_side: bool | None = None  # the causal output's leg order (leg_switch)
        self._records: list[TrackRecord] = []
        self._fwd = _Forward()  # the smoother's forward pass (fixed lag / smooth())
        self._next_fwd = 0  # first frame not yet in the forward pass
        self._final: dict[int, NDArray[np.float64]] = {}  # finished segments' MAP poses
        self._lagged: dict[int, NDArray[np.float64]] = {}  # fixed-lag outputs by frame
        self._last_lagged: tuple[int, NDArray[np.float64]] | None = None
        self._stored: deque[int] = deque()  # frame numbers whose records hold particles
        self._ground = _Window(self.cfg.travel_window)  # the last ground positions
        self._heights: deque[int] = deque(maxlen=3)  # the last box heights (pixels)
        #: depths of the last frames' bottom-cut boxes (NaN for others): _depth_travel;
        #: from the head row (bottom_cut_depth) and from the width (bottom_cut_width_depth)
        self._depth: deque[float] = deque(maxlen=self.cfg.travel_window)
        self._width_depth: deque[float] = deque(maxlen=self.cfg.travel_window)
        #: n, sum h, sum y_b, sum h^2, sum h y_b of the whole boxes (_horizon)
        self._horizon_sums = np.zeros(5)
        self._hz: tuple[tuple[float, float] | None] | None = None  # (_horizon's fit,) cached
        self._travel_seen = False  # a travel direction was known since the person came
        #: (frame, (theta, conf)) of the last frames' causal travel directions
        self._travel_log: deque[tuple[int, tuple[float, float]]] = deque(
            maxlen=self.cfg.travel_window // 2 + 2
        )
        self._steady: tuple[int, tuple[float, float]] | None = None  # (frame, _travel_steady)

    @property
    def resolves_twins(self) -> bool:
        """Twins in the observation and travel-direction evidence are in use."""
        return self.space is not None and self.cfg.twin_weight > 0

    # ----------------------------------------------------------------- update
    def update(
        self, estimate: PoseEstimate | None, silhouette: Silhouette | None = None
    ) -> TrackState:
        """Advance one frame with the model's estimate (None: no silhouette found) and the
        silhouette it came from (its bounding box places the person on the ground plane)."""
        self._check(estimate)
        # 1. the image trajectory: where the person stands on the ground plane
        ground = self._observe_ground(silhouette if estimate is not None else None)
        # 2. presence: on/off with hysteresis and a minimum off-duration
        starting = self._switch(estimate)
        if not self.tracking:
            return self._off(ground)
        if self._off_count:
            return self._coast(ground)  # presence low for a few frames: dynamics only
        # 3. the observation: the model's mixture and the twin of each component
        density = self._observation(estimate.density)
        # 4. proposal: fresh particles on (re)start, else dynamics x observation
        prop = self._fresh_proposal(density) if starting else self._propose(density)
        # 5. lost track: start afresh when the particles explain the silhouette poorly
        log_lik = self._lost_test(prop, estimate.density)
        if not prop.fresh and self._lost_count >= self.cfg.lost_frames:
            prop = self._fresh_proposal(density)
            log_lik = float(kernels.mean_log(prop.lobs))
        if prop.fresh:
            self._lost_count = 0
        # 6. front/back: travel direction on the heading; particles may swap to their twin
        log_front = self._front_back(prop)
        # 7. weights, modes and the pose
        # w ~ exp(likelihood_power * lobs + log_corr + log_front), normalised (one call)
        w = kernels.particle_weights(prop.lobs, prop.log_corr, log_front, self.cfg.likelihood_power)
        modes, mode_w, mode_comp = self._modes(prop.states[:, 0], w, prop.comp)
        ahead = self._leg_order(prop)
        pose = self._pose(prop, w, modes, mode_comp, density, ahead)
        # 8. history (for smooth()) and resampling
        self._append(self._record(prop, w, pose, ground, ahead))
        if self.cfg.resampler == "systematic":
            idx = self._systematic(w, w.shape[0])
        else:
            idx = resample(w, self.rng, self.cfg.resampler)
        self._set_particles(prop.states, idx, ordered=self.cfg.resampler == "systematic")
        self._branch = None if prop.branch is None else prop.branch[idx]
        return TrackState(True, prop.fresh, pose, modes, mode_w, log_lik)

    # ------------------------------------------------------------ update phases
    def _check(self, estimate: PoseEstimate | None) -> None:
        p_dim = self.dynamics.dim
        if estimate is not None and estimate.density.means.shape[1] != p_dim:
            got = estimate.density.means.shape[1]
            raise ShapeError(f"estimate density must have P={p_dim} like the dynamics, got {got}")

    def _observe_ground(self, silhouette: Silhouette | None) -> NDArray[np.float64]:
        """The person's ground-plane position from the silhouette, kept for the travel
        direction (see :func:`ground_position`); NaN when unusable, also when the box is
        more than height_drop lower than the highest of the last 3 frames' boxes (feet or
        legs lost by the mask: a false step towards or away from the camera), and for a
        box cut at the side that follows none or is more than height_drop higher than the
        lowest of the last 3 (a person coming in at the side shows a hand or a shoulder
        first: the height grows as the body comes in, a false step towards the camera)."""
        box = _box(silhouette)  # once: the ground position and both depth cues read it
        g = _ground(box, self.cfg.focal_fov_deg, self.cfg.cut_width)
        if box is None:
            self._heights.clear()
            self._travel_seen = False  # the next pass starts
            # ... and its travel direction is not fitted on where the last one walked
            self._ground.clear()
            self._depth.clear()
            self._width_depth.clear()
        else:
            h, last, drop = silhouette.bbox[3], self._heights, self.cfg.height_drop
            if last and h < (1 - drop) * max(last):
                g = np.full(2, np.nan)  # the mask lost the feet: not the person's height
            elif (box[6] or box[7]) and (not last or h > (1 + drop) * min(last)):
                g = np.full(2, np.nan)  # coming in at the side: not all of the height yet
            last.append(h)
        self._ground.append(g)
        if (self.cfg.depth_cue > 0 or self.cfg.width_cue > 0) and math.isfinite(g[0]):
            # a whole person standing on the ground: the horizon (the head-row cue needs
            # it; the width cue serves until it is known)
            h, y_b = float(silhouette.bbox[3]), float(silhouette.bbox[1] + silhouette.bbox[3])
            self._horizon_sums += (1.0, h, y_b, h * h, h * y_b)
            self._hz = None  # _horizon: refitted on its next use
        if self.cfg.depth_cue > 0:
            self._depth.append(_cut_depth(box, self.cfg.focal_fov_deg, self._horizon()))
        if self.cfg.width_cue > 0:
            self._width_depth.append(_cut_width_depth(box, self.cfg.focal_fov_deg))
        return g

    def _horizon(self) -> tuple[float, float] | None:
        """The camera's horizon row y_h and height c (body heights) from the whole boxes
        seen so far (each with feet row y_b = y_h + c h, h the box height: the least-squares
        line of y_b on h); None until 30 of them spread over 10% in height (a camera's tilt
        moves the horizon off the image centre: bottom_cut_depth's cue needs it)."""
        if self._hz is not None:  # fitted since the sums last changed
            return self._hz[0]
        n, sh, sy, shh, shy = self._horizon_sums
        hz = None
        if n >= 30:
            var = shh / n - (sh / n) ** 2
            if not var < (0.1 * sh / n) ** 2:  # (as a NaN passed before)
                c = (shy / n - sh * sy / n**2) / var
                hz = (sy / n - c * sh / n, c)
        self._hz = (hz,)
        return hz

    def _switch(self, estimate: PoseEstimate | None) -> bool:
        """On/off decision; True when the tracker switches on this frame.

        On when the HMM-filtered presence rises above presence_on; off at once without a
        silhouette (nothing to track: the person left), and after off_frames consecutive
        frames below presence_off (so that p(human) dipping on a few good masks neither
        stops nor restarts the track)."""
        post = self._presence_step(estimate.presence if estimate is not None else 0.0)
        if self.tracking:
            low = estimate is None or post < self.cfg.presence_off
            self._off_count = self._off_count + 1 if low else 0
            if estimate is None or self._off_count >= self.cfg.off_frames:
                self.tracking = False
                self.switches += 1
            return False
        if estimate is not None and post >= self.cfg.presence_on:
            self.tracking = True
            self.switches += 1
            self._off_count = 0
            return True
        return False

    def _presence_step(self, presence: float) -> float:
        """Two-state HMM forward step; returns the posterior probability of 'present'."""
        s = self.cfg.presence_switch
        b = self.presence_posterior
        prior = b * (1 - s) + (1 - b) * s
        p = min(max(float(presence), 1e-3), 1 - 1e-3)  # np.clip's value, without its cost
        post = prior * p / (prior * p + (1 - prior) * (1 - p))
        self.presence_posterior = post
        return post

    def _off(self, ground: NDArray[np.float64]) -> TrackState:
        p_dim = self.dynamics.dim
        self._distinct = self._parents = self._branch = None
        self._lost_count = 0
        nan = np.full(p_dim, np.nan)
        self._append(TrackRecord(False, False, nan, None, None, ground=ground))
        return TrackState(False, False, nan, np.zeros((0, p_dim)), np.zeros(0), float("nan"))

    def _coast(self, ground: NDArray[np.float64]) -> TrackState:
        """No silhouette while on: propagate with the dynamics, unweighted."""
        states = self.dynamics.predict(self.particles, self.rng)  # type: ignore[arg-type]
        pose = states[:, 0].mean(axis=0)
        self._append(TrackRecord(True, False, pose, None, None, ground=ground))
        self._set_particles(states, np.arange(states.shape[0]))
        return TrackState(True, False, pose, pose[None], np.ones(1), float("nan"))

    def _observation(self, density: PoseDensity) -> PoseDensity:
        """The model's mixture, and with a pose space also the twin of every component
        (weight twin_weight of its original's): both front/back branches stay explicit."""
        if not self.resolves_twins:
            return density
        b = self.cfg.twin_weight
        sp = self.space
        gather = sp._twin_gather()  # type: ignore[union-attr]
        if gather is not None:  # one compiled call (kernels.twin_mixture)
            vsrc, from_mean = sp._twin_variance_map()  # type: ignore[union-attr]
            return PoseDensity(
                *kernels.twin_mixture(
                    _c(density.weights),
                    _c(density.means),
                    _c(density.variances),
                    float(b),
                    *gather,
                    vsrc,
                    from_mean,
                )
            )
        return self._observation_numpy(density)

    def _observation_numpy(self, density: PoseDensity) -> PoseDensity:
        """`_observation` by NumPy array operations: the reference formulation."""
        if not self.resolves_twins:
            return density
        b = self.cfg.twin_weight
        sp = self.space
        return PoseDensity(
            np.concatenate([(1 - b) * density.weights, b * density.weights]),
            np.concatenate([density.means, sp.twin(density.means)]),  # type: ignore[union-attr]
            np.concatenate([density.variances, sp.twin_variances(density.variances)]),  # type: ignore[union-attr]
        )

    def _fresh_proposal(self, density: PoseDensity) -> _Proposal:
        n = self.cfg.n_particles
        states = self._fresh(density, n)
        comp, lpdf = _mixture_terms(density, states[:, 0])
        branch = np.zeros(n) if self.resolves_twins else None
        return _Proposal(states, lpdf, lpdf, comp, np.zeros(n), True, branch)

    def _fresh(self, density: PoseDensity, n: int) -> NDArray[np.float64]:
        """n states drawn from the density: PoseDensity.sample's random draws (the
        components as Generator.choice(K, p=...) picks them: n uniforms; then n x P
        normals) in one compiled loop (kernels.mixture_draws), the same values."""
        e = np.empty((n, density.means.shape[1]))
        u = uniform_normal_draws(self.rng, n, e)
        return self._fresh_states(density, u, e)

    def _fresh_states(
        self, density: PoseDensity, u: NDArray[np.float64], e: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """`_fresh`'s states from its draws: n uniforms u (the components) and n x P
        normals e (order 2: init_states' velocity draws follow)."""
        x = kernels.mixture_draws(
            _c(density.weights), _c(density.means), _c(density.variances), u, e
        )
        if self.dynamics.order == 1:  # init_states' view, without its copy (x is new)
            return x[:, None, :]
        return self.dynamics.init_states(x, self.rng)

    def _fresh_numpy(self, density: PoseDensity, n: int) -> NDArray[np.float64]:
        """`_fresh` with PoseDensity.sample: the reference formulation."""
        return self.dynamics.init_states(density.sample(n, self.rng), self.rng)

    def _propose(self, density: PoseDensity) -> _Proposal:
        """Propagate the particles (plain or optimal proposal) and replace a fraction
        reinit_fraction by fresh draws, importance weighted (see _fresh_correction)."""
        cfg, dyn, n = self.cfg, self.dynamics, self.cfg.n_particles
        parents = self._parents
        # (U, P), one row per distinct particle, into the kept buffer's first rows (the
        # heading jumps' means follow them there)
        u = self._distinct.shape[0]  # type: ignore[union-attr]
        prior_mean = dyn.mean_f32(self._distinct, out=self._means[:u])
        prev, means, rows, jump = self._heading_jumps(prior_mean)
        m = round(cfg.reinit_fraction * n)
        if cfg.proposal == "optimal":
            # the random draws in the reference order (optimal_proposal's uniforms and
            # normals, the replaced particles, their fresh draws), then one compiled call
            # (kernels.optimal_step): the draws, the fresh rows, p(z | x) and its components
            # (one call: the normals into kept buffers, Generator.choice, _fresh's draws)
            e = self._normals
            if e.shape != (rows.shape[0], means.shape[1]):
                e = np.empty((rows.shape[0], means.shape[1]))
            e_fresh = self._fresh_normals[:m]
            if e_fresh.shape != (m, means.shape[1]):
                e_fresh = np.empty((m, means.shape[1]))
            u, where, u_fresh = proposal_draws(self.rng, rows.shape[0], e, n, m, m, e_fresh)
            fresh = self._fresh_states(density, u_fresh, e_fresh)
            x, comp, lpdf, lobs = kernels.optimal_step(
                _c(means),
                self._noise_var,
                _c(density.means),
                _c(density.variances),
                _c(density.weights),
                kernels.arg(rows, np.int64),
                u,
                e,
                kernels.arg(where, np.int64),
                _c(fresh[:, 0]),
            )
            if dyn.order == 1:
                states = x[:, None, :]
            else:
                states = dyn.advance(self.particles if prev is None else prev, x)
                states[where] = fresh
        else:
            prev = self.particles if prev is None else prev
            states = dyn.step_from_mean(prev, means[rows], self.rng)
            where = self.rng.choice(n, size=m, replace=False) if m else np.zeros(0, np.intp)
            states[where] = self._fresh(density, m)
            comp, lpdf = _mixture_terms(density, states[:, 0])
            lobs = lpdf.copy()  # per-particle observation term: p(z | x_i)
        log_corr = np.zeros(n)
        if m:
            counts = np.bincount(parents)
            log_corr[where] = self._fresh_correction(
                prior_mean, states[where, 0], lpdf[where], counts
            )
        branch = None
        if self.resolves_twins:
            branch = np.zeros(n) if self._branch is None else self._branch.copy()
            branch[where] = 0.0
            branch[jump] = 0.0
        return _Proposal(states, lobs, lpdf, comp, log_corr, False, branch)

    def _heading_jumps(
        self, prior_mean: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64], NDArray[np.intp], NDArray[np.intp]]:
        """The dynamics' re-orientation jump: with probability heading_jump x the travel
        confidence per particle and frame, the previous pose is turned (about the pelvis's
        up axis by default, jump_turn; every time slice of the state) to face the travel
        direction before the AR step. The
        proposal draws the jumps with the prior's own probability, so the importance
        weights need no correction; the observation and the heading evidence then weigh
        the turned particles against the others. So a heading the observation keeps
        missing (sideways walks) is among the particles for the weights to find.
        Returns the previous states (N, order, P; None for self.particles, or at order 1
        where the new states do not hold them), the prior means (U + J, P), each particle's
        row in them (N,) and the turned particles (J,)."""
        # (the fresh draws' importance correction keeps the jump-free prior: the jump's
        # share of it is at most heading_jump)
        cfg, n, parents = self.cfg, self.cfg.n_particles, self._parents
        none = np.zeros(0, np.intp)
        if not self.resolves_twins or cfg.heading_jump == 0:
            return None, prior_mean, parents, none  # type: ignore[return-value]
        theta, conf = self._travel_steady()
        p = cfg.heading_jump * conf
        if p <= 0:
            return None, prior_mean, parents, none  # type: ignore[return-value]
        jump = np.flatnonzero(self.rng.random(n) < p)
        if not jump.size:
            return None, prior_mean, parents, none  # type: ignore[return-value]
        turned = self._turn(self._distinct[self._parents[jump]], theta)  # type: ignore[index]
        prev = None  # order 1: the new states do not hold the previous pose
        if self.dynamics.order > 1:
            prev = self.particles  # a gathered copy
            prev[jump] = turned  # type: ignore[index]
        u, j = prior_mean.shape[0], jump.size
        if prior_mean.base is self._means and u + j <= self._means.shape[0]:
            means = self._means[: u + j]  # prior_mean is its first u rows
            self.dynamics.mean_f32(turned, out=self._means[u : u + j])
        else:
            means = np.concatenate([prior_mean, self.dynamics.mean_f32(turned)])
        rows = parents.copy()  # type: ignore[union-attr]
        rows[jump] = prior_mean.shape[0] + np.arange(jump.size)
        return prev, means, rows, jump

    def _turn(self, states: NDArray[np.float64], theta: float) -> NDArray[np.float64]:
        """states (J, order, P) turned to face theta: about the pelvis's own up axis
        (jump_turn "upright": turn_upright) or the camera's y axis (turn_heading by theta
        minus their heading); one compiled call (kernels.turn_upright, turn_to_heading)
        when the space's forward axis is known."""
        sp = self.space
        if sp is not None and sp.dim >= 6:
            sp._mirror()  # sets the forward axis
            f = kernels.arg(sp._forward_axis, np.float64)
            if self.cfg.jump_turn == "upright":
                up = kernels.arg(self._up_axis(), np.float64)
                return kernels.turn_upright(_c(states), float(theta), f, up)
            return kernels.turn_to_heading(_c(states), float(theta), f)
        return turn_heading(states, theta - sp.heading(states[:, 0]))  # type: ignore[union-attr]

    def _turn_numpy(self, states: NDArray[np.float64], theta: float) -> NDArray[np.float64]:
        """`_turn` by turn_upright or by turn_heading and PoseSpace.heading: the reference
        formulation."""
        sp = self.space
        if self.cfg.jump_turn == "upright":
            return turn_upright(states, theta, sp._forward_axis, self._up_axis())  # type: ignore[union-attr]
        return turn_heading(states, theta - sp.heading(states[:, 0]))  # type: ignore[union-attr]

    def _up_axis(self) -> NDArray[np.float64]:
        """body_up_axis of the space, computed once."""
        if self._up is None:
            self._up = body_up_axis(self.space)  # type: ignore[arg-type]
        return self._up

    def _lost_test(self, prop: _Proposal, density: PoseDensity) -> float:
        """Mean particle likelihood (log); counts frames whose per-dimension log ratio to
        the density's own E_p[p] is below -lost_log_ratio. E_p[p] of the model's density
        (without the twins, 4x cheaper): the twinned mixture's lies within a factor 2 of it,
        log 2 / P per dimension against lost_log_ratio."""
        log_lik = float(kernels.mean_log(prop.lobs))
        if not prop.fresh:
            ratio = (log_lik - log_expected_density(density)) / self.dynamics.dim
            low = ratio < -self.cfg.lost_log_ratio
            self._lost_count = self._lost_count + 1 if low else 0
        return log_lik

    def _front_back(self, prop: _Proposal) -> NDArray[np.float64]:
        """Front/back as a Rao-Blackwellised binary variable per particle: each particle
        stands for the pair {x, twin(x)} (the same silhouette) with the belief
        l = log P(pose = x) - log P(pose = twin(x)), so both branches survive in every
        particle until the evidence arrives (particle counts would decide it at random and
        lose the other branch by resampling).

        Per frame: the belief leaks towards 1/2 with the per-frame branch hazard
        flip_probability, then adds the evidence: the travel direction on the heading
        (von Mises, heading_evidence) and the observation's own front/back asymmetry
        (log p(z | twin x) - log p(z | x), zero at twin_weight 0.5). The particle's weight
        gets the evidence marginalised over its branch. Particles whose belief turns
        negative are replaced by their twins (belief negated), so that the states always
        hold each particle's likelier branch. Returns the per-particle log weight factor.

        The headings, the belief update, the evidence and the swaps in one compiled loop
        (kernels.front_back_swap) for axis-aligned rigs; `_front_back_numpy` is the NumPy
        formulation (and the general path)."""
        n = prop.states.shape[0]
        if not self.resolves_twins or prop.branch is None:
            return np.zeros(n)
        sp, cfg = self.space, self.cfg
        gather = sp._twin_gather()  # type: ignore[union-attr]
        in_place = (  # the kernel swaps in place: the arrays must be its own layout
            kernels.arg(prop.states, np.float64) is prop.states
            and kernels.arg(prop.comp, np.float64) is prop.comp
            and kernels.arg(prop.lpdf, np.float64) is prop.lpdf
        )
        if gather is None or not in_place:
            return self._front_back_numpy(prop)
        theta, conf = self._front_back_travel()
        d_obs = self._twin_log_ratio(prop.comp)  # log p(z | twin x) - log p(z | x)
        with_h = conf > 0 and cfg.heading_kappa > 0
        sp._mirror()  # type: ignore[union-attr]  # sets the forward axis
        log_z, belief, h = kernels.front_back_swap(
            prop.states,
            prop.comp,
            prop.lpdf,
            _c(prop.branch),
            _c(d_obs),
            float(theta),
            float(conf * cfg.heading_kappa),
            cfg.flip_probability,
            float(cfg.likelihood_power),
            float(cfg.swap_margin),
            bool(with_h),
            kernels.arg(sp._forward_axis, np.float64),  # type: ignore[union-attr]
            *gather,
        )
        prop.branch, prop.heading = belief, (h if with_h else None)
        return log_z

    def _front_back_numpy(self, prop: _Proposal) -> NDArray[np.float64]:
        """`_front_back` by NumPy array operations and the per-step kernels: the reference
        formulation."""
        cfg = self.cfg
        theta, conf = self._front_back_travel()
        lp = cfg.likelihood_power
        d_obs = self._twin_log_ratio(prop.comp)  # log p(z | twin x) - log p(z | x)
        h = None
        if conf > 0 and cfg.heading_kappa > 0:
            h = self.space.heading(prop.states[:, 0])  # type: ignore[union-attr]
        # the belief update and the evidence in one compiled loop (kernels.front_back;
        # front_back_numpy is the NumPy formulation)
        log_z, belief = kernels.front_back(
            _c(prop.branch),
            np.zeros(0) if h is None else _c(h),
            _c(d_obs),
            float(theta),
            float(conf * cfg.heading_kappa),
            cfg.flip_probability,
            float(lp),
        )
        swap = belief < -cfg.swap_margin
        if swap.any():
            self._swap_to_twins(prop, swap, d_obs)
            belief[swap] = -belief[swap]
            if h is not None:
                h[swap] = np.pi - h[swap]  # the twin's heading
        prop.branch, prop.heading = belief, h
        return log_z

    def _twin_log_ratio(self, comp: NDArray[np.float64]) -> NDArray[np.float64]:
        """log p(z | twin(x)) - log p(z | x) per particle from the component terms comp
        (N, 2K) of the twinned observation: with A = sum of the model's components and B of
        their twins (without the twin_weight split), p(x) = (1 - b) A + b B and, the twin
        being an isometry, p(twin x) = (1 - b) B + b A."""
        b = self.cfg.twin_weight
        if b == 0.5:  # symmetric: the silhouette says nothing about front/back
            return np.zeros(comp.shape[0])
        k = comp.shape[1] // 2
        log_a = logsumexp(comp[:, :k], axis=1) - np.log1p(-b)
        log_b = logsumexp(comp[:, k:], axis=1) - np.log(b)
        here = np.logaddexp(np.log1p(-b) + log_a, np.log(b) + log_b)
        there = np.logaddexp(np.log1p(-b) + log_b, np.log(b) + log_a)
        return there - here

    def _swap_to_twins(
        self, prop: _Proposal, swap: NDArray[np.bool_], d_obs: NDArray[np.float64]
    ) -> None:
        """Replace the particles `swap` by their twins (every time slice of the state)."""
        st = prop.states[swap]
        prop.states[swap] = self.space.twin(st.reshape(-1, st.shape[2])).reshape(st.shape)  # type: ignore[union-attr]
        k = prop.comp.shape[1] // 2
        prop.comp[swap] = np.roll(prop.comp[swap], k, axis=1)  # component k <-> its twin
        prop.lpdf[swap] += d_obs[swap]

    def _pose(
        self,
        prop: _Proposal,
        w: NDArray[np.float64],
        modes: NDArray[np.float64],
        mode_comp: NDArray[np.intp],
        density: PoseDensity,
        ahead: NDArray[np.bool_] | None = None,
    ) -> NDArray[np.float64]:
        if self.cfg.pose_from == "mode":
            if ahead is None:
                return modes[0].copy()
            # the top mode's particles with its heavier leg order (see split_legs)
            sel = np.flatnonzero(np.argmax(prop.comp, axis=1) == mode_comp[0])
            ws, a = w[sel], ahead[sel]
            share = ws[a].sum() / ws.sum()  # of the order `ahead`
            prev = None if prop.fresh else self._leg_side
            if prev is None:
                side = bool(share >= 0.5)
            else:  # hysteresis: keep the last order unless the other holds > leg_switch
                side = bool(
                    share >= 1.0 - self.cfg.leg_switch if prev else share > self.cfg.leg_switch
                )
            self._leg_side = side
            return leg_order_mean(prop.states[sel, 0], ws, a, side)
        if self.cfg.pose_from == "observation":
            # The tracker as a selector among the observation's own hypotheses: the mean of
            # the density component that holds most of the particle mass (time decides which
            # solution; the current silhouette decides the pose).
            return density.means[mode_comp[0]].copy()
        return prop.states[int(np.argmax(w)), 0].copy()

    def _leg_order(self, prop: _Proposal) -> NDArray[np.bool_] | None:
        """Each particle's leg order (`leg_order`, (N,)) when split_legs applies (a pose
        space and a "mode" output), else None."""
        cfg = self.cfg
        if not (cfg.split_legs and self.space is not None):
            return None
        if cfg.pose_from != "mode" and (cfg.smooth_output != "mode" or cfg.history_frames == 0):
            return None
        return leg_order(self.space, prop.states[:, 0])

    def _record(
        self,
        prop: _Proposal,
        w: NDArray[np.float64],
        pose: NDArray[np.float64],
        ground: NDArray[np.float64],
        ahead: NDArray[np.bool_] | None = None,
    ) -> TrackRecord:
        """History: a systematic subset of the weighted particles (equally weighted
        posterior draws) with their emissions, twin emissions, headings and labels (with
        ahead, the particles' leg orders: labels 2 k + order, see split_legs)."""
        cfg = self.cfg
        if cfg.history_frames == 0:
            return TrackRecord(True, prop.fresh, pose, None, None, ground=ground)
        sub = self._systematic(w, cfg.history_particles)
        # the subset's float32 states and emissions and their labels in one compiled call
        st32, em32, labels = kernels.record_subset(
            _c(prop.states), _c(prop.lpdf), _c(prop.comp), sub
        )
        if ahead is not None and cfg.smooth_output == "mode":
            # a density component's stored particles per leg order (see split_legs)
            labels = (labels * 2 + ahead[sub]).astype(np.int16)
        twin_em = heading = None
        if self.resolves_twins:
            if cfg.twin_weight == 0.5:  # _twin_log_ratio is 0
                twin_em = em32.copy()
            else:
                twin_em = (prop.lpdf[sub] + self._twin_log_ratio(prop.comp[sub])).astype(np.float32)
            if prop.heading is not None:
                heading = prop.heading[sub].astype(np.float32)
            else:
                heading = self.space.heading(prop.states[sub, 0]).astype(np.float32)  # type: ignore[union-attr]
        return TrackRecord(True, prop.fresh, pose, st32, em32, labels, twin_em, heading, ground)

    def _systematic(self, w: NDArray[np.float64], n: int) -> NDArray[np.int64]:
        """systematic_resample(w, self.rng, n=n): the same offset draw and indices, in one
        compiled call (kernels.systematic); weights it refuses go to systematic_resample,
        which raises."""
        u0 = self.rng.random()
        idx = kernels.systematic(w, u0, n)
        if idx.shape[0] != n:
            return systematic_resample(w, u=u0, n=n)
        return idx

    def _systematic_numpy(self, w: NDArray[np.float64], n: int) -> NDArray[np.intp]:
        """`_systematic` by resampling.systematic_resample: the reference formulation."""
        return systematic_resample(w, self.rng, n=n)

    @property
    def particles(self) -> NDArray[np.float64] | None:
        """The particles (N, order, P) (a gathered copy of the distinct rows), None when off."""
        if self._distinct is None:
            return None
        return self._distinct[self._parents]

    def _set_particles(
        self, states: NDArray[np.float64], idx: NDArray[np.intp], ordered: bool = False
    ) -> None:
        """particles = states[idx] (N, order, P), kept as the distinct rows and their
        parents. ordered: idx is known to be sorted (systematic resampling)."""
        if ordered and idx.size > 1:
            self._distinct, self._parents = kernels.distinct_rows(_c(states), idx)
            return
        idx = np.asarray(idx)
        if idx.size > 1 and np.all(idx[1:] >= idx[:-1]):  # sorted (all but multinomial)
            new = np.empty(idx.shape, bool)
            new[0] = True
            np.not_equal(idx[1:], idx[:-1], out=new[1:])
            distinct, parents = idx[new], np.cumsum(new) - 1
        else:
            distinct, parents = np.unique(idx, return_inverse=True)
        self._distinct = states[distinct]
        self._parents = parents

    def _fresh_correction(
        self,
        prior_mean: NDArray[np.float64],
        x: NDArray[np.float64],
        log_q: NDArray[np.float64],
        counts: NDArray[np.intp] | None = None,
    ) -> NDArray[np.float64]:
        """Defensive-mixture importance correction for fresh particles x (m, P).

        Model prior: pi'(x) = (1 - eps) pi(x) + eps J(x): with probability eps =
        jump_probability the pose jumps to a draw from J, the broad data-independent pose
        prior of the training set (Dynamics.log_pose_prior). Proposal q(x) = (1 - f) pi(x)
        + f p(x | z) (f = reinit_fraction). Tracked particles get the constant
        (1 - eps) / (1 - f) (dropped); fresh ones get pi'(x) / q(x) relative to it, with
        pi(x) = mean_i N(x; prior_mean_i, Q) over the previous particles (prior_mean (N, P),
        or its U distinct rows with their multiplicities counts (U,)).
        Fresh draws land on the density's peaks, so without the J / p(x | z) factor they
        would beat tracked particles by ~exp(P / 2) whenever the observation jitters.
        log_q: (m,) log p(x | z).
        """
        eps, f = self.cfg.jump_probability, self.cfg.reinit_fraction
        dyn = self.dynamics
        n_prior = prior_mean.shape[0]
        # one compiled call (kernels.fresh_correction_all: the transition terms, the pose
        # prior and the correction)
        return kernels.fresh_correction_all(
            _c(prior_mean),
            _c(x),
            dyn._dinv,
            dyn._u,
            dyn._logdet,
            np.ones(n_prior) if counts is None else counts.astype(np.float64),
            *dyn._prior_args,
            _c(log_q),
            float(eps),
            float(f),
        )

    def _fresh_correction_numpy(
        self,
        prior_mean: NDArray[np.float64],
        x: NDArray[np.float64],
        log_q: NDArray[np.float64],
        counts: NDArray[np.intp] | None = None,
    ) -> NDArray[np.float64]:
        """`_fresh_correction` by NumPy array operations: the reference formulation."""
        eps, f = self.cfg.jump_probability, self.cfg.reinit_fraction
        lt = self.dynamics.log_transition_from_mean(prior_mean, x)  # (U, m)
        if counts is None:
            log_pi = logsumexp(lt, axis=0) - np.log(lt.shape[0])
        else:
            log_pi = logsumexp(lt + np.log(counts)[:, None], axis=0) - np.log(counts.sum())
        log_j = self.dynamics.log_pose_prior(x)
        num = np.logaddexp(np.log1p(-eps) + log_pi, np.log(eps) + log_j)
        den = np.logaddexp(np.log1p(-f) + log_pi, np.log(f) + log_q)
        return num - den - (np.log1p(-eps) - np.log1p(-f))

    def _modes(
        self, x: NDArray[np.float64], w: NDArray[np.float64], comp: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
        """Cluster particles x (N, P) with weights w (N,) by their most responsible density
        component (argmax of comp (N, K)); weighted mean per cluster; top n_modes by weight,
        renormalised. Returns modes (M, P), weights (M,), and each mode's component index (M,).
        One compiled loop (kernels.particle_modes; `_modes_numpy` the NumPy formulation)."""
        return kernels.particle_modes(_c(x), _c(w), _c(comp), self.cfg.n_modes)

    def _modes_numpy(
        self, x: NDArray[np.float64], w: NDArray[np.float64], comp: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
        """`_modes` by NumPy array operations: the reference formulation."""
        k = comp.shape[1]
        lab = np.argmax(comp, axis=1)
        mass = np.bincount(lab, weights=w, minlength=k)
        order = np.argsort(-mass, kind="stable")
        order = order[mass[order] > 0][: self.cfg.n_modes]
        # weighted sums of the particles of each kept cluster: one (M, N) @ (N, P) product
        pick = (lab[None, :] == order[:, None]) * w[None, :]
        mw = mass[order]
        return (pick @ x) / mw[:, None], mw / mw.sum(), order

    def _append(self, rec: TrackRecord) -> None:
        self._records.append(rec)
        if rec.states is not None:
            t = len(self._records) - 1
            self._stored.append(t)
            while len(self._stored) > self.cfg.history_frames:
                old = self._stored.popleft()
                self._records[old] = self._records[old].without_particles()
        self._advance_smoother()

    # ------------------------------------------------------------------ output
    @property
    def n_frames(self) -> int:
        return len(self._records)

    @property
    def history(self) -> list[TrackRecord]:
        """Per-frame TrackRecords (tracked, new_segment, pose (P,), states (M, order, P)
        float32, emission (M,), labels (M,), emission_twin (M,), heading (M,), ground (2,);
        the particle arrays None when off or when the frame's particles left the window).
        Particle subsets are kept for the last history_frames tracked frames only
        (M = history_particles): about M * order * P * 4 bytes per frame, 51 kB for
        64 x 2 x 100."""
        return list(self._records)

    def filtered(self) -> NDArray[np.float64]:
        """(T, P) per-frame poses as returned by update (NaN rows where off)."""
        if not self._records:
            return np.zeros((0, self.dynamics.dim))
        return np.stack([r.pose for r in self._records])

    def smooth(self) -> NDArray[np.float64]:
        """(T, P) smoothed trajectory over all frames so far: per tracked segment (split at
        re-initialisations and at frames without stored particles), Viterbi over the stored
        particle subsets and, with a pose space, their depth-mirror twins, with transition
        N(x_t; mean(x_{t-1}, x_{t-2}), (smooth_noise_scale^2) Q) and emission
        likelihood_power * log p(z_t | x_t) + the heading evidence of the travel direction
        (from a window centred on each frame). So the branch that is consistent over the
        whole segment wins, also where the evidence came later. NaN rows where the tracker
        was off. The forward (max-product) pass runs during the stream (see fixed_lag);
        smooth() finishes it for the last frames and backtracks, without changing the
        tracker's state. Frames whose back-pointers or particles left the history window
        keep their fixed-lag pose (their filtered pose without a fixed lag)."""
        out = self.filtered().copy()
        if not self._records:
            return out
        for t, pose in self._final.items():
            out[t] = pose
        for t, pose in self._lagged.items():
            if t not in self._final:
                out[t] = pose
        fwd = self._fwd.copy()
        for f in range(self._next_fwd, len(self._records)):
            self._forward_step(fwd, f, out)
        self._backtrack(fwd, out)
        return out

    def fixed_lag(self) -> tuple[int, NDArray[np.float64]] | None:
        """The fixed-lag smoother's output after the latest update: (frame number, pose (P,))
        for the frame `fixed_lag` frames back (the MAP path over the particles and twins
        given everything seen up to now; NaN pose where the tracker was off there), or
        None before the first such frame or with fixed_lag = 0."""
        return self._last_lagged

    def lagged(self) -> NDArray[np.float64]:
        """(T, P) the fixed-lag outputs of all frames so far, each as output `fixed_lag`
        frames after it; the last fixed_lag frames (not output yet) as smooth() has them,
        i.e. what a live stream outputs when it ends."""
        out = self.smooth()
        for t, pose in self._lagged.items():
            out[t] = pose
        return out

    # -------------------------------------------------------- the smoother's forward pass
    def _advance_smoother(self) -> None:
        """After each update: feed the frames whose centred travel window is complete into
        the forward pass, then output the fixed-lag pose."""
        if self.cfg.fixed_lag == 0:
            return
        half = self.cfg.travel_window // 2
        last = len(self._records) - 1
        while self._next_fwd <= last - half:
            self._forward_step(self._fwd, self._next_fwd, None)
            self._next_fwd += 1
        f = last - max(self.cfg.fixed_lag, half)
        if f < 0:
            return
        pose = self._records[f].pose.copy()
        fwd = self._fwd
        if fwd.frames and fwd.frames[0] <= f <= fwd.frames[-1]:
            pose = self._pose_on_path(fwd, f)
        elif f in self._final:
            pose = self._final[f].copy()
        self._lagged[f] = pose  # P floats per frame, like the filtered poses
        self._last_lagged = (f, pose)

    def _forward_step(self, fwd: _Forward, f: int, out: NDArray[np.float64] | None) -> None:
        """One max-product step: frame f's candidates join the current segment (a new
        segment starts at re-initialisations and after frames without particles; the
        finished one is backtracked into out, or into self._final when out is None)."""
        rec = self._records[f]
        usable = rec.tracked and rec.states is not None
        joins = usable and not rec.new_segment and bool(fwd.frames) and fwd.frames[-1] == f - 1
        if not joins and fwd.frames:
            self._backtrack(fwd, out)
            fwd.reset()
        if not usable:
            return
        theta, conf = self._travel_at(f)
        cand, em = self._candidates(rec, theta, conf)
        if fwd.frames:
            arg, fwd.delta = self._max_product(fwd.cand, cand, fwd.delta, em)  # type: ignore[arg-type]
            fwd.back.append(arg.astype(np.int16))
        else:
            fwd.delta = em
        fwd.frames.append(f)
        fwd.cand = cand
        limit = max(self.cfg.history_frames, 1)
        while len(fwd.frames) > limit:  # bounded: the oldest frames keep their lagged pose
            fwd.frames.popleft()
            fwd.back.popleft()

    def _travel_now(self) -> tuple[float, float]:
        """The latest frame's travel direction from the recent window (computed once per
        frame: the causal filter and, travel_window // 2 frames later, the smoother use it)."""
        t = len(self._records)  # the frame being updated (its record is not appended yet)
        if self._travel_log and self._travel_log[-1][0] == t:
            return self._travel_log[-1][1]
        tc = travel_direction(self._ground.rows(), self.dynamics.fps, self.cfg)
        self._travel_log.append((t, tc))
        return tc

    def _travel_steady(self) -> tuple[float, float]:
        """The causal filter's travel direction: the latest estimate (theta, conf), its
        confidence capped by how steady the direction has been, min(conf, mean of
        conf_j max(0, cos(theta_j - theta)) over the frames j of the last
        travel_window // 2 + 1 that have an estimate). The causal window lags a turn by
        half its length and swings on noisy ground positions (a high camera); a strong
        heading_kappa would then hold the old direction or chase the noise. The smoother
        keeps the plain estimate of its centred window (_travel_at). Computed once per
        frame (the jumps and the front/back step both ask)."""
        t = len(self._records)
        if self._steady is not None and self._steady[0] == t:
            return self._steady[1]
        theta, conf = self._travel_now()
        if conf > 0:
            conf = self._steady_conf(theta, conf)
        self._steady = (t, (theta, conf))
        return theta, conf

    def _front_back_travel(self) -> tuple[float, float]:
        """The travel direction the front/back step weighs: _travel_steady, or while that
        has known nothing since the person came into view (no ground positions: a pass that
        starts with the feet out of the image) the depth trend of the bottom-cut boxes
        (_depth_travel). Not after a travel direction was known: at the end of a pass
        towards the camera the particles' front/back beliefs already hold it, and the
        walker near the camera, leaving, is where the head-top cue is least reliable."""
        theta, conf = self._travel_steady()
        if conf > 0:
            self._travel_seen = True
        if conf > 0 or self._travel_seen:
            return theta, conf
        return self._depth_travel()

    def _depth_travel(self) -> tuple[float, float]:
        """Front/back from the depths of the last travel_window frames' bottom-cut boxes:
        their least-squares trend as a travel direction straight away from (0) or towards
        (pi) the camera, confidence (_travel_fit's) times depth_cue, or, while no horizon
        is fitted (a stream's first pass) or the camera is within head_row_min of the
        head's height, the trend of the depths from the box widths times width_cue. Only
        the sign of the depth rate matters to the twins (heading_evidence: the twin of
        heading h faces pi - h, so cos(h - 0) and cos(h - pi) flip sign with it)."""
        hz = self._horizon()
        if hz is None or abs(1.0 - hz[1]) < self.cfg.head_row_min:
            depths, weight = self._width_depth, self.cfg.width_cue
        else:
            depths, weight = self._depth, self.cfg.depth_cue
        if weight == 0 or len(depths) < 3:
            return 0.0, 0.0
        z = np.array(depths)
        ground = np.stack([np.zeros_like(z), z], axis=1)
        theta, conf = _travel_fit(ground, self.dynamics.fps, self.cfg.travel_speed)
        return (0.0 if abs(theta) < np.pi / 2 else np.pi), conf * weight

    def _steady_conf(self, theta: float, conf: float) -> float:
        """_travel_steady's cap on the latest confidence conf (> 0) at direction theta."""
        t, half = len(self._records), self.cfg.travel_window // 2
        agree = [
            c * max(0.0, math.cos(th - theta))
            for f, (th, c) in self._travel_log
            if f >= t - half and c > 0
        ]  # holds the latest frame's own estimate (conf > 0): never empty
        return min(conf, sum(agree) / len(agree))

    def _travel_at(self, f: int) -> tuple[float, float]:
        """Travel direction and confidence of frame f from the window centred on it: the
        causal estimate of frame f + travel_window // 2 when that window is the same one
        (an odd travel_window, not cut by the stream's end), else fitted here."""
        half = self.cfg.travel_window // 2
        lo, hi = max(0, f - half), min(len(self._records), f + half + 1)
        if not np.isfinite(self._records[f].ground[0]):
            return 0.0, 0.0
        if self.cfg.travel_window % 2 and hi == f + half + 1:
            for t, tc in self._travel_log:
                if t == f + half:
                    return tc
        ground = np.stack([r.ground for r in self._records[lo:hi]])
        return _travel_fit(ground, self.dynamics.fps, self.cfg.travel_speed)

    def _backtrack(self, fwd: _Forward, out: NDArray[np.float64] | None) -> None:
        """Write the MAP path of the segment in fwd into out (or into self._final)."""
        if not fwd.frames:
            return
        j = int(np.argmax(fwd.delta))
        frames = list(fwd.frames)
        for i in range(len(frames) - 1, -1, -1):
            pose = self._smoothed_pose(self._records[frames[i]], j)
            if pose is not None:
                if out is None:
                    self._final[frames[i]] = pose
                else:
                    out[frames[i]] = pose
            if i:
                j = int(fwd.back[i - 1][j])

    def _pose_on_path(self, fwd: _Forward, f: int) -> NDArray[np.float64]:
        """Frame f's pose on the MAP path ending at the forward pass's latest frame."""
        j = int(np.argmax(fwd.delta))
        i = len(fwd.frames) - 1
        while fwd.frames[i] > f:
            j = int(fwd.back[i - 1][j])
            i -= 1
        pose = self._smoothed_pose(self._records[f], j)
        return self._records[f].pose.copy() if pose is None else pose

    def _max_product(
        self,
        prev: NDArray[np.float64],
        cur: NDArray[np.float64],
        delta: NDArray[np.float64],
        em: NDArray[np.float64],
    ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """One max-product step from the previous candidates prev (C', order, P) with scores
        delta (C',) to the current ones cur (C, order, P) with emissions em (C,): the best
        predecessor of each (C,) and the new scores (C,). The transition of
        _smooth_transition (mirror-symmetric with twins) and the arg-max in one compiled
        call (kernels.max_product); `_max_product_numpy` is the NumPy formulation."""
        dyn = self.dynamics
        mirrored = not (
            not self.resolves_twins or prev.shape[0] % 2 or cur.shape[0] != prev.shape[0]
        )
        mu = dyn.mean_f32(prev[: prev.shape[0] // 2] if mirrored else prev)
        return kernels.max_product(
            mu,
            _c(cur[:, 0]),
            dyn._dinv,
            dyn._u,
            dyn._logdet,
            float(self.cfg.smooth_noise_scale),
            delta,
            em,
            mirrored,
        )

    def _max_product_numpy(
        self,
        prev: NDArray[np.float64],
        cur: NDArray[np.float64],
        delta: NDArray[np.float64],
        em: NDArray[np.float64],
    ) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """`_max_product` by NumPy array operations: the reference formulation."""
        score = delta[:, None] + self._smooth_transition(prev, cur, self.cfg.smooth_noise_scale)
        arg = np.argmax(score, axis=0)
        return arg, score[arg, np.arange(score.shape[1])] + em

    def _candidates(
        self, rec: TrackRecord, theta: float, conf: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """One frame's smoother candidates: states (C, order, P) and emissions (C,): the
        stored particles and, with a pose space, their twins (heading evidence added; one
        compiled call, kernels.smoother_candidates, for axis-aligned rigs)."""
        if self.resolves_twins and rec.heading is not None:
            gather = self.space._twin_gather()  # type: ignore[union-attr]
            if gather is not None:
                return kernels.smoother_candidates(
                    rec.states,  # type: ignore[arg-type]
                    rec.emission,  # type: ignore[arg-type]
                    rec.emission_twin,  # type: ignore[arg-type]
                    rec.heading,
                    *gather,
                    float(theta),
                    float(conf * self.cfg.heading_kappa),
                    float(self.cfg.likelihood_power),
                )
        return self._candidates_numpy(rec, theta, conf)

    def _candidates_numpy(
        self, rec: TrackRecord, theta: float, conf: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """`_candidates` by NumPy array operations: the reference formulation."""
        st = rec.states.astype(np.float64)  # type: ignore[union-attr]
        em = self.cfg.likelihood_power * rec.emission.astype(np.float64)  # type: ignore[union-attr]
        if not self.resolves_twins or rec.heading is None:
            return st, em
        tw = self.space.twin(st.reshape(-1, st.shape[2])).reshape(st.shape)  # type: ignore[union-attr]
        em_tw = self.cfg.likelihood_power * rec.emission_twin.astype(np.float64)  # type: ignore[union-attr]
        e, e_tw = heading_evidence(
            rec.heading.astype(np.float64), theta, conf * self.cfg.heading_kappa
        )
        return np.concatenate([st, tw]), np.concatenate([em + e, em_tw + e_tw])

    def _smooth_transition(
        self, prev: NDArray[np.float64], cur: NDArray[np.float64], scale: float
    ) -> NDArray[np.float64]:
        """log transition between candidate sets (C, order, P) -> (C, C). With twins
        (candidates = M stored particles, then their M twins) the matrix is built
        mirror-symmetric, [[T(a, b), T(a, twin b)], [T(a, twin b), T(a, b)]]: the learned
        dynamics are not exactly symmetric under the twin map (their mean pose is not), and
        that bias, summed over a segment, would otherwise outweigh the travel evidence."""
        dyn = self.dynamics
        if not self.resolves_twins or prev.shape[0] % 2 or cur.shape[0] != prev.shape[0]:
            return dyn.log_transition(prev, cur[:, 0], scale)
        m = prev.shape[0] // 2
        lt = dyn.log_transition(prev[:m], cur[:, 0], scale)  # (M, 2M): [same | cross]
        out = np.empty((2 * m, 2 * m))  # np.block's checks cost more than the copies
        out[:m] = lt
        out[m:, :m] = lt[:, m:]
        out[m:, m:] = lt[:, :m]
        return out

    def _smoothed_pose(self, rec: TrackRecord, j: int) -> NDArray[np.float64] | None:
        """Candidate j's pose (j >= M: the twin of stored particle j - M): itself
        ("particle"), or the mean of the stored particles in its density component ("mode";
        the twin of that mean for a twin). None when the frame's particles are gone. One
        compiled call (kernels.smoothed_pose) for axis-aligned rigs."""
        if rec.states is None:
            return None
        gather = self.space._twin_gather() if self.space is not None else None
        if gather is not None and rec.labels is not None:  # one compiled call
            return kernels.smoothed_pose(
                rec.states, rec.labels, int(j), self.cfg.smooth_output == "mode", *gather
            )
        return self._smoothed_pose_numpy(rec, j)

    def _smoothed_pose_numpy(self, rec: TrackRecord, j: int) -> NDArray[np.float64] | None:
        """`_smoothed_pose` by NumPy array operations: the reference formulation."""
        if rec.states is None:
            return None
        m = rec.states.shape[0]
        if self.cfg.smooth_output == "particle":
            x = rec.states[j % m, 0].astype(np.float64)
        else:
            same = rec.labels == rec.labels[j % m]  # type: ignore[index]
            x = rec.states[same, 0].astype(np.float64).mean(axis=0)
        return self.space.twin(x) if j >= m else x  # type: ignore[union-attr]


def stack_states(states: Sequence[TrackState], n_modes: int) -> dict[str, NDArray]:
    """Per-frame TrackStates -> arrays for writers: tracked (N,) bool, reinitialised (N,)
    bool, pose (N, P) (NaN when off), modes (N, n_modes, P) NaN-padded, mode_weights
    (N, n_modes) zero-padded, log_likelihood (N,) (NaN when off)."""
    if not states:
        raise ShapeError("states must hold at least one TrackState, got none")
    p = states[0].pose.shape[0]
    n = len(states)
    modes = np.full((n, n_modes, p), np.nan)
    mw = np.zeros((n, n_modes))
    for i, s in enumerate(states):
        m = min(len(s.mode_weights), n_modes)
        modes[i, :m] = s.modes[:m]
        mw[i, :m] = s.mode_weights[:m]
    return {
        "tracked": np.array([s.tracked for s in states], dtype=bool),
        "reinitialised": np.array([s.reinitialised for s in states], dtype=bool),
        "pose": np.stack([s.pose for s in states]),
        "modes": modes,
        "mode_weights": mw,
        "log_likelihood": np.array([s.log_likelihood for s in states], dtype=np.float64),
    }


def bench_step(
    dynamics: Dynamics | None = None,
    n_particles: int = 500,
    dim: int = 100,
    n_components: int = 10,
    n_steps: int = 200,
    seed: int = 0,
    cfg: TrackerConfig | None = None,
) -> float:
    """Milliseconds per tracker step (median over n_steps) for n_particles, pose dimension
    `dim` and a density with n_components components; a random stable AR(1) when no
    dynamics is given. cfg overrides TrackerConfig(n_particles=n_particles). Pin BLAS to
    one thread (OPENBLAS_NUM_THREADS=1) for a one-core figure."""
    rng = np.random.default_rng(seed)
    if dynamics is None:
        walk = np.cumsum(rng.normal(0, 0.02, (4000, dim)), axis=0)
        dynamics = Dynamics.fit([walk], order=1)
    dim = dynamics.dim
    cfg = TrackerConfig(n_particles=n_particles) if cfg is None else cfg
    tracker = CondensationTracker(dynamics, cfg, seed=seed)
    w = rng.random(n_components) + 0.1
    w = np.sort(w / w.sum())[::-1]
    estimates = []
    for _ in range(16):
        dens = PoseDensity(
            w, rng.normal(0, 0.3, (n_components, dim)), np.full((n_components, dim), 0.01)
        )
        estimates.append(PoseEstimate(dens, 0.95, np.zeros(3)))
    tracker.update(estimates[0])
    times = []
    for i in range(n_steps):
        t0 = time.perf_counter()
        tracker.update(estimates[i % len(estimates)])
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)
