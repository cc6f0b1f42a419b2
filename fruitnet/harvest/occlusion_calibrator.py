"""A learned occlusion calibrator: the mask estimates, the fruit's geometry and the detector's
confidence → the occlusion rate, fitted on a scene set with ground truth.

Every mask estimate of :mod:`fruitnet.harvest.occlusion` fails on the same few fruits: a short
visible arc (a fruit mostly hidden, or cut by the image frame) does not fix the reference disc,
and a predicted amodal mask is a guess there too. Which estimate to trust, and how far, shows in
other numbers of the fruit: how much of its disc lies in the frame, how its box compares with
the disc, how much of the disc its masks cover, how sure the detector was (heavily hidden fruit
scores lower). A gradient-boosted regression over those (:data:`FEATURES`) learns that from
scenes where the truth is known — fruitnet's generator renders any number
(``fruitnet synth --segments``): ``HarvestPipeline`` reports each fruit's features
(``FruitRecord.occlusion_features``), :func:`fit_occlusion_calibrator` fits them against the
generator's occlusion rates, and ``HarvestPipeline(occlusion_calibrator=...)`` then reports the
calibrated value (``occlusion_source="calibrated"``).

A calibrator belongs to the model whose predictions it was fitted on (confidence and mask
quality differ between models) and to its image scale (radii are in pixels). Fitting needs
scikit-learn (``pip install "fruitnet[calibrate]"``); the fitted trees are stored as plain
arrays in JSON (no pickle) and evaluated with numpy, all trees at once.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fruitnet.harvest.occlusion import OcclusionResult

__all__ = [
    "AMODAL_FEATURES",
    "FEATURES",
    "OcclusionCalibrator",
    "fit_occlusion_calibrator",
    "occlusion_features",
]

#: Features of a fruit with a visible mask: its mask estimate against the reference disc, the
#: diameter fit's contour coverage, the share of the disc inside the image, the box sides on
#: the image border, the box's longer side over the disc's diameter, the visible pixels over
#: the disc's in-frame pixels, the disc's radius (px) and the detector's confidence.
FEATURES = ("disc", "inlier", "inside", "touch", "side_r", "visible_disc", "radius", "confidence")
#: With an amodal mask too: the amodal ratio and the amodal pixels over the disc's in-frame pixels.
AMODAL_FEATURES = FEATURES + ("ratio", "amodal_disc")
FORMAT = "fruitnet-occlusion-calibrator/1"


def occlusion_features(
    occ: OcclusionResult,
    box: Sequence[float],
    image_shape: tuple[int, int],
    confidence: float,
    inlier_ratio: float,
    visible: np.ndarray,
    amodal: np.ndarray | None = None,
) -> dict[str, float] | None:
    """The calibrator's features of one fruit (:data:`FEATURES`, :data:`AMODAL_FEATURES` with
    ``amodal``), or ``None`` when ``occ`` has no mask estimate or reference disc.

    Args:
        occ: The fruit's :func:`~fruitnet.harvest.occlusion.occlusion_rate` result.
        box: Its ``x1, y1, x2, y2`` box in image pixels.
        image_shape: ``(h, w)`` of the image.
        confidence: The detector's score.
        inlier_ratio: The diameter fit's ``inlier_ratio`` (0 when it has none).
        visible: ``[h, w]`` bool visible mask.
        amodal: ``[h, w]`` bool amodal mask, if the model predicts one.
    """
    if occ.mask is None or occ.circle is None:
        return None
    h, w = image_shape[:2]
    cx, cy, r = occ.circle
    x1, y1 = max(math.floor(cx - r), 0), max(math.floor(cy - r), 0)
    x2, y2 = min(math.ceil(cx + r) + 1, w), min(math.ceil(cy + r) + 1, h)
    yy, xx = np.ogrid[y1:y2, x1:x2]
    disc = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    in_frame = max(int(disc.sum()), 1)
    b = [float(v) for v in box]
    feats = {
        "disc": float(occ.mask),
        "inlier": float(inlier_ratio),
        "inside": min(in_frame / (math.pi * r * r), 1.0),
        "touch": float((b[0] <= 1) + (b[1] <= 1) + (b[2] >= w - 1) + (b[3] >= h - 1)),
        "side_r": max(b[2] - b[0], b[3] - b[1]) / (2 * r),
        "visible_disc": int(np.count_nonzero(visible)) / in_frame,
        "radius": float(r),
        "confidence": float(confidence),
    }
    if amodal is not None:
        if occ.amodal is None:
            return None
        feats["ratio"] = float(occ.amodal)
        feats["amodal_disc"] = int(np.count_nonzero(amodal)) / in_frame
    return feats if all(math.isfinite(v) for v in feats.values()) else None


@dataclass
class OcclusionCalibrator:
    """A fitted tree ensemble: ``clip(base + rate · Σ_t leaf_t(x), 0, 1)``.

    Attributes:
        features: Feature names, in column order (:data:`FEATURES` or :data:`AMODAL_FEATURES`).
        base: The ensemble's starting value (the training mean).
        rate: Learning rate (shrinkage) each tree's leaf values are scaled by.
        feature: ``[T, N]`` split feature of each node (-1 at leaves).
        threshold: ``[T, N]`` split thresholds (go left when ``x <= threshold``).
        left: ``[T, N]`` left child (a leaf points to itself).
        right: ``[T, N]`` right child (a leaf points to itself).
        value: ``[T, N]`` leaf values.
        depth: Longest root-to-leaf path.
        meta: What it was fitted on (free-form, JSON-ready).
    """

    features: tuple[str, ...]
    base: float
    rate: float
    feature: np.ndarray
    threshold: np.ndarray
    left: np.ndarray
    right: np.ndarray
    value: np.ndarray
    depth: int
    meta: dict

    @property
    def amodal(self) -> bool:
        """Whether it needs an amodal mask's features."""
        return "ratio" in self.features

    def predict(self, x: np.ndarray | Mapping | Sequence[Mapping]) -> np.ndarray:
        """Calibrated occlusion rates ``[n]`` of feature rows ``[n, F]`` (columns in
        :attr:`features` order) or of feature dicts (:func:`occlusion_features`)."""
        x = self._matrix(x)
        n, trees = len(x), np.arange(self.feature.shape[0])[None, :]
        node = np.zeros((n, self.feature.shape[0]), np.int64)
        rows = np.arange(n)[:, None]
        for _ in range(self.depth):  # every tree one level down at once; leaves stay put
            f = self.feature[trees, node]
            go_left = x[rows, np.maximum(f, 0)] <= self.threshold[trees, node]
            node = np.where(go_left, self.left[trees, node], self.right[trees, node])
        out = self.base + self.rate * self.value[trees, node].sum(1)
        return np.clip(out, 0.0, 1.0)

    def _matrix(self, x) -> np.ndarray:
        if isinstance(x, Mapping):
            x = [x]
        if len(x) and isinstance(x[0], Mapping):
            missing = sorted(set(self.features) - set(x[0]))
            if missing:
                raise ValueError(f"OcclusionCalibrator: features {missing} are missing")
            x = [[row[k] for k in self.features] for row in x]
        return _as_float32(np.asarray(x, np.float64).reshape(-1, len(self.features)),
                           "OcclusionCalibrator")  # fmt: skip

    def to_dict(self) -> dict:
        """JSON-ready mapping (:meth:`from_dict` reads it back)."""
        return {
            "format": FORMAT,
            "features": list(self.features),
            "base": self.base,
            "rate": self.rate,
            "depth": self.depth,
            "trees": {k: getattr(self, k).tolist() for k in _ARRAYS},
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> OcclusionCalibrator:
        """Inverse of :meth:`to_dict`; ``ValueError`` naming what is wrong."""
        if not isinstance(d, Mapping) or d.get("format") != FORMAT:
            raise ValueError(f"not an occlusion calibrator (expected format {FORMAT!r})")
        features = tuple(d.get("features", ()))
        if features not in (FEATURES, AMODAL_FEATURES):
            raise ValueError(f"occlusion calibrator: unknown feature set {list(features)}")
        try:
            arrays = {k: np.asarray(d["trees"][k], np.int64 if k in _INT else np.float64)
                      for k in _ARRAYS}  # fmt: skip
            depth, base, rate = int(d["depth"]), float(d["base"]), float(d["rate"])
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"occlusion calibrator: malformed trees ({err})") from None
        shape = arrays["feature"].shape
        n = shape[1] if len(shape) == 2 else 0
        bad = (
            len(shape) != 2
            or any(a.shape != shape for a in arrays.values())
            or not all(np.isfinite(arrays[k]).all() for k in ("threshold", "value"))
            or arrays["feature"].max(initial=-1) >= len(features)
            or any(((arrays[k] < 0) | (arrays[k] >= n)).any() for k in ("left", "right"))
            or not (0 < depth <= 64 and math.isfinite(base) and math.isfinite(rate))
        )
        if bad:
            raise ValueError("occlusion calibrator: inconsistent tree arrays")
        return cls(features, base, rate, depth=depth, meta=dict(d.get("meta", {})), **arrays)

    def save(self, path: str | os.PathLike) -> Path:
        """Write JSON atomically (a temporary file, then renamed)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict()))
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> OcclusionCalibrator:
        """Read a calibrator :meth:`save` wrote; ``ValueError`` naming the file otherwise."""
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError, ValueError) as err:
            raise ValueError(f"{path}: {err}") from None


def _as_float32(x: np.ndarray, who: str) -> np.ndarray:
    """Features as the trees see them: scikit-learn's trees split float32 values, so rows are
    rounded to float32 (held in float64); NaN, inf and values beyond float32 are refused."""
    if not (np.isfinite(x).all() and (np.abs(x) < np.finfo(np.float32).max).all()):
        raise ValueError(f"{who}: features must be finite numbers within float32 range")
    return x.astype(np.float32).astype(np.float64)


_ARRAYS = ("feature", "threshold", "left", "right", "value")
_INT = ("feature", "left", "right")


def fit_occlusion_calibrator(
    samples: Sequence[tuple[Mapping[str, float], float]],
    amodal: bool | None = None,
    n_estimators: int = 200,
    max_depth: int = 3,
    learning_rate: float = 0.05,
    subsample: float = 0.8,
    seed: int = 0,
    meta: dict | None = None,
) -> OcclusionCalibrator:
    """Fit a calibrator (scikit-learn's squared-error gradient boosting) on
    ``(features, true_rate)`` pairs.

    Args:
        samples: Per fruit the :func:`occlusion_features` dict and the true occlusion rate.
        amodal: Use :data:`AMODAL_FEATURES` (default: when every sample has them).
        n_estimators, max_depth, learning_rate, subsample, seed: The boosting's settings.
        meta: Stored with it (e.g. the model and the scenes it was fitted on).

    Raises:
        ValueError: fewer than 50 samples, a true rate outside ``[0, 1]`` or not finite, or a
            sample without the features asked for.
        ImportError: without scikit-learn.
    """
    from sklearn.ensemble import GradientBoostingRegressor

    if len(samples) < 50:
        raise ValueError(f"fit_occlusion_calibrator: need at least 50 samples, got {len(samples)}")
    if amodal is None:
        amodal = all("ratio" in f for f, _ in samples)
    names = AMODAL_FEATURES if amodal else FEATURES
    for i, (f, t) in enumerate(samples):
        missing = [k for k in names if k not in f]
        if missing:
            raise ValueError(f"fit_occlusion_calibrator: sample {i} lacks features {missing}")
        if not (isinstance(t, (int, float)) and 0.0 <= t <= 1.0):
            raise ValueError(
                f"fit_occlusion_calibrator: sample {i} has true rate {t!r}, not in [0, 1]"
            )
    x = _as_float32(np.array([[f[k] for k in names] for f, _ in samples], np.float64),
                    "fit_occlusion_calibrator")  # fmt: skip
    y = np.array([t for _, t in samples], np.float64)
    gbm = GradientBoostingRegressor(n_estimators=n_estimators, max_depth=max_depth,
                                    learning_rate=learning_rate, subsample=subsample,
                                    random_state=seed).fit(x, y)  # fmt: skip
    trees = [est[0].tree_ for est in gbm.estimators_]
    n = max(t.node_count for t in trees)
    shape = (len(trees), n)
    arrays = {"feature": np.full(shape, -1, np.int64), "threshold": np.zeros(shape),
              "value": np.zeros(shape)}  # fmt: skip
    arrays["left"] = np.tile(np.arange(n), (len(trees), 1))  # unused nodes: leaves
    arrays["right"] = arrays["left"].copy()
    for i, t in enumerate(trees):
        k = t.node_count
        leaf = t.children_left == -1
        arrays["feature"][i, :k] = np.where(leaf, -1, t.feature)
        arrays["threshold"][i, :k] = t.threshold
        arrays["value"][i, :k] = t.value[:, 0, 0]
        arrays["left"][i, :k] = np.where(leaf, np.arange(k), t.children_left)
        arrays["right"][i, :k] = np.where(leaf, np.arange(k), t.children_right)
    base = float(np.ravel(gbm.init_.predict(x[:1]))[0])
    info = {"samples": len(samples), "n_estimators": n_estimators, "max_depth": max_depth}
    depth = max(t.max_depth for t in trees)
    return OcclusionCalibrator(names, base, float(learning_rate), depth=max(depth, 1),
                               meta={**info, **(meta or {})}, **arrays)  # fmt: skip
