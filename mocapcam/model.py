"""The pose model as one file: descriptor codebook + KPCA + mixture of regressors (+ the pose
space with its skeleton and the tracker dynamics when trained from mocap).

Stored as `.npz` with a JSON `metadata` entry (format version, package version, config,
training-data summary), loaded with `allow_pickle=False`. A file of another format version,
or one missing arrays, is a ModelError naming what was wrong.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import __version__
from .containers import PoseEstimate, Silhouette
from .errors import InputError, ModelError, ShapeError

FORMAT = "mocapcam-model"
FORMAT_VERSION = 1
BUNDLED_MODEL = Path(__file__).resolve().parent / "data" / "default_model.npz"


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
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise InputError(f"{what} {path} is not a readable .npz ({e})") from None


@dataclass
class PoseModel:
    """Descriptor -> p(pose | descriptor) with presence, optionally tied to a skeleton.

    descriptor: ShapeContextDescriptor or None (model trained from precomputed descriptors).
    kpca: KernelPCA. mixture: MixtureOfRegressors. pose_space: PoseSpace or None (then
    pose_names label the output dimensions). dynamics: Dynamics or None.
    """

    kpca: Any
    mixture: Any
    pose_names: tuple[str, ...]
    descriptor: Any = None
    pose_space: Any = None
    dynamics: Any = None
    metadata: dict[str, Any] = field(default_factory=dict)

    # ---------------------------------------------------------------- inference
    @property
    def regressor(self) -> str:
        """ "refined" (refine.RefinedMixture, takes descriptors) or "mixture" (the paper's, phi)."""
        return self.metadata.get("regressor", "mixture")

    @property
    def descriptor_dim(self) -> int:
        return int(self.kpca.n_features_)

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

    def estimate_descriptors(self, Z: NDArray[Any], top_k: int | None = None) -> list[PoseEstimate]:
        """PoseEstimate for each row of Z (M, D)."""
        Z = self.check_descriptors(Z)
        Phi = self.kpca.transform(Z)
        if self.regressor == "refined":
            dens = self.mixture.predict_density(Z, top_k=top_k)
            pres = self.mixture.presence(Z)
        else:
            dens = self.mixture.predict_density(Phi, top_k=top_k)
            pres = self.mixture.presence(Phi, residual=self.kpca.reconstruction_error(Z))
        return [PoseEstimate(d, float(p), phi) for d, p, phi in zip(dens, pres, Phi)]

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
        arrays: dict[str, NDArray[Any]] = {}
        arrays.update(self.kpca.to_arrays("kpca."))
        arrays.update(
            self.mixture.to_arrays("refine." if self.regressor == "refined" else "mixture.")
        )
        if self.descriptor is not None:
            arrays.update(self.descriptor.to_arrays("descriptor."))
        if self.dynamics is not None:
            arrays.update(self.dynamics.to_arrays("dynamics."))
        meta = dict(self.metadata)
        meta.update(
            regressor=self.regressor,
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
        from .descriptor import ShapeContextDescriptor
        from .dynamics import Dynamics
        from .kpca import KernelPCA
        from .mixture import MixtureOfRegressors
        from .pose import PoseSpace

        path = Path(path) if path is not None else BUNDLED_MODEL
        arrays = load_npz(path, "model file")
        if "metadata" not in arrays:
            raise ModelError(f"{path} is not a mocapcam model (no metadata entry)")
        try:
            meta = json.loads(str(arrays["metadata"]))
        except json.JSONDecodeError:
            raise ModelError(f"{path}: model metadata is not valid JSON") from None
        if meta.get("format") != FORMAT:
            raise ModelError(f"{path} is not a mocapcam model (format {meta.get('format')!r})")
        if meta.get("format_version") != FORMAT_VERSION:
            raise ModelError(
                f"{path}: model format version {meta.get('format_version')} is not supported "
                f"(this mocapcam reads version {FORMAT_VERSION}); retrain it with `mocapcam train`"
            )
        try:
            kpca = KernelPCA.from_arrays(arrays, "kpca.")
            if meta.get("regressor", "mixture") == "refined":
                from .refine import RefinedMixture

                mixture = RefinedMixture.from_arrays(arrays, "refine.")
            else:
                mixture = MixtureOfRegressors.from_arrays(arrays, "mixture.")
            descriptor = (
                ShapeContextDescriptor.from_arrays(arrays, "descriptor.")
                if meta["has_descriptor"]
                else None
            )
            dynamics = Dynamics.from_arrays(arrays, "dynamics.") if meta["has_dynamics"] else None
        except KeyError as e:
            raise ModelError(f"{path}: model file is missing array {e}") from None
        space = PoseSpace.from_json(meta["pose_space"]) if meta.get("pose_space") else None
        return cls(
            kpca=kpca,
            mixture=mixture,
            pose_names=tuple(meta["pose_names"]),
            descriptor=descriptor,
            pose_space=space,
            dynamics=dynamics,
            metadata=meta,
        )
