"""The pose model as one file: descriptor codebook + a pose regressor (+ the pose space with
its skeleton and the tracker dynamics when trained from mocap).

A regressor is anything that follows the `PoseRegressor` protocol: it maps a batch of
descriptors to p(pose | descriptor) as mixtures of Gaussians with a presence probability,
and stores itself as plain arrays. `REGRESSORS` names them for `[train] regressor`:
"refined" (refine.RefinedMixture, the default) and "mixture" (mixture.PaperMixture, the
paper's KPCA + mixture of regressors). A new regressor is a module with a class following
the protocol, one entry here and its config section (config.SECTIONS).

Stored as `.npz` with a JSON `metadata` entry (format version, package version, config,
training-data summary), loaded with `allow_pickle=False`. Loading checks the format and its
version, the metadata, every array (present, finite) and that the parts agree (descriptor
length, pose length); each failure is a one-line ModelError naming what was wrong.
"""

from __future__ import annotations

import importlib
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from . import __version__
from .containers import DensityBatch, PoseEstimate, Silhouette
from .errors import InputError, MocapcamError, ModelError, ShapeError

FORMAT = "mocapcam-model"
#: 2: one regressor under "regressor." (1: "refine."/"mixture." plus a KPCA always).
FORMAT_VERSION = 2
BUNDLED_MODEL = Path(__file__).resolve().parent / "data" / "default_model.npz"

#: [train] regressor -> (module, class) of a PoseRegressor.
REGRESSORS: dict[str, tuple[str, str]] = {
    "refined": ("mocapcam.refine", "RefinedMixture"),
    "mixture": ("mocapcam.mixture", "PaperMixture"),
}


@runtime_checkable
class PoseRegressor(Protocol):
    """Descriptors -> p(pose | descriptor) with presence: the model's one exchangeable part.

    name: its REGRESSORS key (stored in the model metadata).
    from_config(cfg): an unfitted instance from the whole Config.
    fit(Z (N, D), X (N, P), *, groups, error_fn, Z_negative): hints a regressor may use:
      groups (N,) the clip of each row (held-out-clip calibration), error_fn(H, X) -> (M,)
      the error deciding which mode is right, Z_negative (M, D) descriptors of non-humans.
    estimate(Z (M, D)) -> DensityBatch: weights (M, K), means (M, K, P), variances (K, P),
      presence (M,).
    n_modes (K), n_features (D), pose_dim (P); to_arrays(prefix) / from_arrays(arrays, prefix).
    Optional: estimate_one(z (D,) float64) -> PoseEstimate | None, the value of
      estimate(z[None]).estimates()[0] by a faster route (None: take the general one).
    """

    name: ClassVar[str]

    @classmethod
    def from_config(cls, cfg: Any) -> PoseRegressor: ...

    def fit(
        self,
        Z: NDArray[np.float64],
        X: NDArray[np.float64],
        *,
        groups: NDArray[Any] | None = None,
        error_fn: Any = None,
        Z_negative: NDArray[np.float64] | None = None,
    ) -> PoseRegressor: ...

    def estimate(self, Z: NDArray[np.float64]) -> DensityBatch: ...

    @property
    def n_modes(self) -> int: ...

    @property
    def n_features(self) -> int: ...

    @property
    def pose_dim(self) -> int: ...

    def to_arrays(self, prefix: str) -> dict[str, NDArray[Any]]: ...

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, NDArray[Any]], prefix: str) -> PoseRegressor: ...


def regressor_class(name: str) -> type:
    """The PoseRegressor class registered as `name` (ModelError for an unknown one)."""
    if name not in REGRESSORS:
        raise ModelError(f"unknown regressor {name!r} (known: {', '.join(REGRESSORS)})")
    module, cls = REGRESSORS[name]
    return getattr(importlib.import_module(module), cls)


def make_regressor(name: str, cfg: Any) -> PoseRegressor:
    """An unfitted regressor `name` configured from the whole Config (seeds included)."""
    return regressor_class(name).from_config(cfg)


def atomic_savez(path: str | Path, arrays: Mapping[str, NDArray[Any]]) -> None:
    """np.savez_compressed to a temporary file beside `path`, then rename (no half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp.npz", dir=path.parent)
    os.close(fd)
    try:
        np.savez_compressed(tmp, **arrays)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a model is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_npz(path: str | Path, what: str = "file") -> dict[str, NDArray[Any]]:
    """Read an .npz without pickle into a dict; clear InputError when missing or corrupt."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError) as e:
        raise InputError(f"{what} {path} is not a readable .npz ({e})") from None


@dataclass
class PoseModel:
    """Descriptor -> p(pose | descriptor) with presence, optionally tied to a skeleton.

    regressor: a fitted PoseRegressor. pose_names: (P,) labels of the pose dimensions.
    descriptor: ShapeContextDescriptor or None (model trained from precomputed descriptors).
    pose_space: PoseSpace or None. dynamics: Dynamics or None.
    """

    regressor: PoseRegressor
    pose_names: tuple[str, ...]
    descriptor: Any = None
    pose_space: Any = None
    dynamics: Any = None
    metadata: dict[str, Any] = field(default_factory=dict)

    # ---------------------------------------------------------------- inference
    @property
    def descriptor_dim(self) -> int:
        return int(self.regressor.n_features)

    def check_descriptors(self, Z: NDArray[Any]) -> NDArray[np.float64]:
        Z = np.asarray(Z, dtype=np.float64)
        if Z.ndim == 1:
            Z = Z[None]
        if Z.ndim != 2 or Z.shape[1] != self.descriptor_dim:
            raise ShapeError(
                f"descriptors must be an array of shape (_, {self.descriptor_dim}), got {Z.shape}"
            )
        if not np.all(np.isfinite(Z)) or np.any(Z < 0):
            raise ShapeError("descriptors must be finite non-negative histograms")
        return Z

    def estimate_batch(self, Z: NDArray[Any]) -> DensityBatch:
        """The regressor's answer for each row of Z (M, D), as arrays."""
        return self.regressor.estimate(self.check_descriptors(Z))

    def estimate_descriptors(self, Z: NDArray[Any], top_k: int | None = None) -> list[PoseEstimate]:
        """PoseEstimate for each row of Z (M, D), modes sorted by probability.

        One float64 row (a frame's descriptor) goes to the regressor's `estimate_one` when it
        has one (the same values from one compiled call, issue 11.1); it answers None for a
        row the checks below must judge, which then takes the general path."""
        one = getattr(self.regressor, "estimate_one", None)
        if (
            one is not None
            and top_k is None
            and type(Z) is np.ndarray
            and Z.dtype == np.float64
            and Z.shape == (1, self.descriptor_dim)
        ):
            est = one(Z[0])
            if est is not None:
                return [est]
        return self.estimate_batch(Z).estimates(top_k)

    def estimate(self, silhouette: Silhouette, top_k: int | None = None) -> PoseEstimate | None:
        """The estimate for one silhouette, or None when no person-sized blob was found."""
        if not silhouette.present or self.descriptor is None:
            return None
        z = self.descriptor.transform_contour(silhouette.contour)
        return self.estimate_descriptors(z[None], top_k=top_k)[0]

    def hypotheses(
        self, estimates: list[PoseEstimate], k: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(N, k, P) means and (N, k) probabilities, padded with NaN / 0 past the model's modes."""
        P = len(self.pose_names)
        H = np.full((len(estimates), k, P), np.nan)
        W = np.zeros((len(estimates), k))
        for i, e in enumerate(estimates):
            m = min(k, len(e.density.weights))
            H[i, :m] = e.density.means[:m]
            W[i, :m] = e.density.weights[:m]
        return H, W

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | Path) -> None:
        arrays: dict[str, NDArray[Any]] = dict(self.regressor.to_arrays("regressor."))
        if self.descriptor is not None:
            arrays.update(self.descriptor.to_arrays("descriptor."))
        if self.dynamics is not None:
            arrays.update(self.dynamics.to_arrays("dynamics."))
        meta = dict(self.metadata)
        meta.update(
            regressor=self.regressor.name,
            format=FORMAT,
            format_version=FORMAT_VERSION,
            package_version=__version__,
            pose_names=list(self.pose_names),
            has_descriptor=self.descriptor is not None,
            has_dynamics=self.dynamics is not None,
            pose_space=self.pose_space.to_json() if self.pose_space is not None else None,
        )
        arrays["metadata"] = np.array(json.dumps(meta))
        atomic_savez(path, arrays)

    @classmethod
    def load(cls, path: str | Path | None = None) -> PoseModel:
        """Load a model file (default: the bundled model)."""
        path = Path(path) if path is not None else BUNDLED_MODEL
        arrays = load_npz(path, "model file")
        meta = _read_metadata(arrays, path)
        try:
            model = cls._from_arrays(arrays, meta)
        except KeyError as e:
            raise ModelError(f"{path}: model file is missing array {e}") from None
        except ModelError as e:
            raise ModelError(f"{path}: {e}") from None
        except (MocapcamError, TypeError, ValueError) as e:
            raise ModelError(f"{path}: model file is inconsistent ({e})") from None
        _check_parts_agree(model, path)
        return model

    @classmethod
    def _from_arrays(cls, arrays: Mapping[str, NDArray[Any]], meta: dict[str, Any]) -> PoseModel:
        from .descriptor import ShapeContextDescriptor
        from .dynamics import Dynamics
        from .pose import PoseSpace

        for key, a in arrays.items():  # the regressor checks its own arrays (read_state)
            numeric = np.issubdtype(a.dtype, np.number)
            if (
                key.startswith(("descriptor.", "dynamics."))
                and numeric
                and not np.isfinite(a).all()
            ):
                raise ModelError(f"array '{key}' holds NaN or inf values")
        regressor = regressor_class(meta["regressor"]).from_arrays(arrays, "regressor.")
        descriptor = (
            ShapeContextDescriptor.from_arrays(arrays, "descriptor.")
            if meta["has_descriptor"]
            else None
        )
        dynamics = Dynamics.from_arrays(arrays, "dynamics.") if meta["has_dynamics"] else None
        space = PoseSpace.from_json(meta["pose_space"]) if meta.get("pose_space") else None
        return cls(
            regressor=regressor,
            pose_names=tuple(str(n) for n in meta["pose_names"]),
            descriptor=descriptor,
            pose_space=space,
            dynamics=dynamics,
            metadata=meta,
        )


def _read_metadata(arrays: Mapping[str, NDArray[Any]], path: Path) -> dict[str, Any]:
    """The metadata JSON object, after the format, version and required keys are checked."""
    if "metadata" not in arrays:
        raise ModelError(f"{path} is not a mocapcam model (no metadata entry)")
    try:
        meta = json.loads(str(arrays["metadata"]))
    except json.JSONDecodeError:
        raise ModelError(f"{path}: model metadata is not valid JSON") from None
    if not isinstance(meta, dict):
        raise ModelError(f"{path}: model metadata must be a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise ModelError(f"{path} is not a mocapcam model (format {meta.get('format')!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ModelError(
            f"{path}: wrong model version: format version {meta.get('format_version')!r} is not "
            f"supported (this mocapcam reads version {FORMAT_VERSION}); retrain it with "
            "`mocapcam train`"
        )
    for key, kind in (
        ("regressor", str),
        ("pose_names", list),
        ("has_descriptor", bool),
        ("has_dynamics", bool),
    ):
        if not isinstance(meta.get(key), kind):
            raise ModelError(
                f"{path}: model metadata '{key}' must be a {kind.__name__}, got "
                f"{meta.get(key)!r:.60}"
            )
    if meta["regressor"] not in REGRESSORS:
        raise ModelError(
            f"{path}: unknown regressor {meta['regressor']!r} (known: {', '.join(REGRESSORS)})"
        )
    return meta


def _check_parts_agree(model: PoseModel, path: Path) -> None:
    """The descriptor, regressor, pose names, pose space and dynamics describe the same
    descriptor length and pose vector."""
    reg = model.regressor
    P = reg.pose_dim
    checks = [("pose_names", len(model.pose_names), P)]
    if model.descriptor is not None:
        checks.append(("descriptor codebook size", model.descriptor.dim, reg.n_features))
    if model.pose_space is not None:
        checks.append(("pose space dimension", model.pose_space.dim, P))
    if model.dynamics is not None:
        checks.append(("dynamics dimension", model.dynamics.dim, P))
    for what, got, want in checks:
        if got != want:
            raise ModelError(
                f"{path}: {what} is {got}, the regressor has {want} (parts of different models?)"
            )
