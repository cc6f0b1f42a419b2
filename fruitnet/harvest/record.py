"""FruitRecord: what :class:`~fruitnet.harvest.pipeline.HarvestPipeline` reports for one fruit."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np

__all__ = ["NUMBERS", "FruitRecord"]


@dataclass
class FruitRecord:
    """Everything the pipeline knows about one fruit in one frame (mm in camera/base frames).

    ``*_avg`` fields are moving averages over the fruit's track (only when tracking).
    ``occlusion`` is the estimate named by ``occlusion_source`` (see
    :func:`~fruitnet.harvest.occlusion.occlusion_rate`): ``"mask"`` (``occlusion_mask``: the
    visible mask against the reference disc fitted on its contour and the image),
    ``"amodal_disc"`` (``occlusion_mask`` of a model predicting amodal masks too: the disc fitted
    on the outline its amodal mask confirms), ``"amodal"`` (``occlusion_amodal``,
    ``1 - visible/amodal``, with ``OcclusionParams.amodal_value="ratio"``), ``"colour"``
    (``occlusion_colour``, box-only models), ``"fused"`` or ``"calibrated"`` (a pipeline's
    :class:`~fruitnet.harvest.occlusion_calibrator.OcclusionCalibrator` on
    ``occlusion_features``, the fruit's features it reads: set for every fruit with a mask).
    ``notes`` collects the reasons of every step that could not produce its value. Every number
    of a valid record is finite (a value that cannot be is ``None``, with a note). ``valid`` is
    False when the detection itself is unusable (a box or confidence that is not finite, a
    confidence outside ``[0, 1]``): no step ran, ``decision`` is ``None`` and ``reason`` says
    why.
    ``direction_mm`` is set when the decision is ``"explore"`` and the pipeline has a direction
    model: its next camera moves ``[[x, y, z], ...]`` in mm, camera frame (first row: the next
    move), predicted from the fruit's target crop (:mod:`fruitnet.active.direction`).
    """

    box: list[float]
    class_id: int
    class_name: str
    confidence: float
    track_id: int | None = None
    center_px: list[float] | None = None
    diameter_px: float | None = None
    diameter_mm: float | None = None
    diameter_inlier_ratio: float | None = None
    occlusion: float | None = None
    occlusion_colour: float | None = None
    occlusion_mask: float | None = None
    occlusion_amodal: float | None = None
    occlusion_source: str = ""
    occlusion_features: dict[str, float] | None = None
    center_cam_mm: list[float] | None = None
    center_base_mm: list[float] | None = None
    center_cam_mm_avg: list[float] | None = None
    diameter_mm_avg: float | None = None
    calyx_box: list[float] | None = None
    pose_vector_px: list[float] | None = None
    pose_angle_deg: float | None = None
    pose_vector_cam_mm: list[float] | None = None
    grasp_px: list[list[float]] | None = None
    grasp_cam_mm: list[list[float]] | None = None
    grasp_base_mm: list[list[float]] | None = None
    ripeness: float | None = None
    ripe_red_rule: bool | None = None
    mean_rgb: list[float] | None = None
    decision: str | None = None
    decision_reason: str = ""
    direction_mm: list[list[float]] | None = None
    notes: list[str] = field(default_factory=list)
    valid: bool = True
    reason: str = ""

    def to_dict(self) -> dict:
        """JSON-serialisable mapping (plain floats, lists and strings; NaN/inf become None)."""
        return _plain(asdict(self))


# every number of a record, for the final finiteness sweep
NUMBERS = tuple(
    f.name
    for f in fields(FruitRecord)
    if f.name
    not in (
        "class_name",
        "occlusion_source",
        "occlusion_features",  # finite by construction (occlusion_features)
        "decision",
        "decision_reason",
        "notes",
        "valid",
        "reason",
    )
)


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
        return None if isinstance(value, float) and not np.isfinite(value) else value
    if isinstance(value, float):
        return round(value, 4) if np.isfinite(value) else None
    return value
