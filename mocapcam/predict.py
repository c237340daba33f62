"""`mocapcam predict`: top-K pose hypotheses for a folder of masks or a descriptors file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import InputError, ModelError, ShapeError
from .model import PoseModel, load_npz

MASK_SUFFIXES = (".png", ".bmp", ".pgm", ".tif", ".tiff")


def read_masks(folder: str | Path) -> tuple[list[str], list[NDArray[np.uint8]]]:
    """Binary masks (person = 255) from a folder, sorted by file name."""
    import cv2

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"mask folder not found: {folder}")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MASK_SUFFIXES)
    if not files:
        raise InputError(f"no PNG masks in {folder}")
    names, masks = [], []
    for p in files:
        m = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise InputError(f"not a readable image: {p}")
        names.append(p.name)
        masks.append(np.where(m > 127, 255, 0).astype(np.uint8))
    return names, masks


def predict(
    model: PoseModel,
    *,
    masks_dir: Path | None = None,
    descriptors: Path | None = None,
    top_k: int = 4,
) -> dict[str, NDArray[Any]]:
    """The PRED.npz arrays: names, hypotheses (N,K,P), probabilities (N,K), presence (N,),
    pose_names (P,), and for skeleton models joints (N,K,J,3) mm + joint_names (J,)."""
    if top_k < 1:
        raise InputError(f"--top-k must be >= 1, got {top_k}")
    if descriptors is not None:
        arrays = load_npz(descriptors, "descriptor file")
        if "descriptors" not in arrays:
            raise InputError(f"{descriptors}: missing array 'descriptors' (N, D)")
        raw = arrays["descriptors"]
        if raw.dtype.kind not in "biuf":  # strings, complex, objects: not histograms
            raise ShapeError(
                f"{descriptors}: 'descriptors' must be a numeric array, got dtype {raw.dtype}"
            )
        Z = model.check_descriptors(raw)
        names = (
            [str(s) for s in arrays["names"]]
            if "names" in arrays
            else [str(i) for i in range(len(Z))]
        )
        valid = np.ones(len(Z), bool)
    else:
        if model.descriptor is None:
            raise ModelError(
                "this model has no shape-context codebook (trained from descriptors): "
                "use --descriptors"
            )
        names, masks = read_masks(masks_dir)
        Z = np.zeros((len(masks), model.descriptor_dim))
        valid = np.zeros(len(masks), bool)
        for i, m in enumerate(masks):
            if np.count_nonzero(m) == 0:
                continue
            Z[i] = model.descriptor.transform_mask(m)
            valid[i] = True
    P = len(model.pose_names)
    H = np.full((len(Z), top_k, P), np.nan)
    W = np.zeros((len(Z), top_k))
    presence = np.zeros(len(Z))
    if valid.any():
        est = model.estimate_descriptors(Z[valid])
        h, w = model.hypotheses(est, top_k)
        H[valid], W[valid] = h, w
        presence[valid] = [e.presence for e in est]
    out: dict[str, NDArray[Any]] = {
        "names": np.array(names),
        "hypotheses": H,
        "probabilities": W,
        "presence": presence,
        "pose_names": np.array(model.pose_names),
    }
    sp = model.pose_space
    if sp is not None:
        J = np.full((len(Z), top_k, len(sp.joint_names), 3), np.nan)
        ok = np.all(np.isfinite(H), axis=2)
        if ok.any():
            J[ok] = sp.joints_camera(H[ok])
        out["joints"] = J
        out["joint_names"] = np.array(sp.joint_names)
    return out
