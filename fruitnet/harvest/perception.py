"""Active-perception decision rule (Zhang et al., Sensors 2026, Sect. 2.1.1).

At a viewpoint the robot knows the detector confidence ``C`` and the occlusion rate ``ρ``. The
paper starts exploring (moving the camera to a better view) when ``C < 0.6`` or ``ρ > 0.4``, and
while exploring stops the arm as soon as ``C ≥ 0.8``. Outside exploration a view that passes both
tests is good enough to harvest from.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from fruitnet.harvest.inputs import check_fields, is_finite

__all__ = ["Action", "Decision", "PerceptionParams", "decide"]


class Action(str, Enum):
    """What to do with the current view of a fruit."""

    HARVEST = "harvest"
    EXPLORE = "explore"
    STOP = "stop"


@dataclass
class PerceptionParams:
    """Thresholds of :func:`decide` (the values of Zhang et al., Sensors 2026), each in
    ``[0, 1]`` (anything else, NaN included, is refused with a ``ValueError`` naming it).

    Attributes:
        explore_confidence: Explore when the confidence is below this.
        explore_occlusion: Explore when the occlusion rate is above this.
        stop_confidence: While exploring, stop when the confidence reaches this.
    """

    explore_confidence: float = 0.6
    explore_occlusion: float = 0.4
    stop_confidence: float = 0.8

    def __post_init__(self) -> None:
        check_fields(self, unit=("explore_confidence", "explore_occlusion", "stop_confidence"))


@dataclass
class Decision:
    """An action with the reason for it.

    Attributes:
        action: The :class:`Action`.
        reason: Human-readable justification with the numbers compared.
    """

    action: Action
    reason: str

    def to_dict(self) -> dict:
        """JSON-ready mapping."""
        return {"action": self.action.value, "reason": self.reason}


def decide(
    confidence: float,
    occlusion: float | None = None,
    exploring: bool = False,
    params: PerceptionParams | None = None,
) -> Decision:
    """Apply the rule of Zhang et al. (Sensors 2026) to one fruit.

    Args:
        confidence: Detector confidence in ``[0, 1]``.
        occlusion: Occlusion rate in ``[0, 1]``; ``None`` when unknown (only the confidence
            test applies, and the reason says so).
        exploring: True while the arm is already moving through an exploration cycle.
        params: Thresholds.

    Returns:
        ``EXPLORE`` or ``HARVEST`` outside exploration; ``STOP`` or ``EXPLORE`` during it.

    Raises:
        ValueError: when ``confidence`` or ``occlusion`` is not a finite number in ``[0, 1]``
            (a NaN would otherwise fail every comparison and be harvested).
    """
    p = params or PerceptionParams()
    for name, value in (("confidence", confidence), ("occlusion", occlusion)):
        if value is not None and not (is_finite(value) and 0 <= value <= 1):
            raise ValueError(f"decide: {name} must be a finite number in [0, 1], got {value!r}")
    if exploring:
        if confidence >= p.stop_confidence:
            return Decision(Action.STOP, f"confidence {confidence:.2f} >= {p.stop_confidence}")
        return Decision(Action.EXPLORE, f"confidence {confidence:.2f} < {p.stop_confidence}")
    causes = []
    if confidence < p.explore_confidence:
        causes.append(f"confidence {confidence:.2f} < {p.explore_confidence}")
    if occlusion is not None and occlusion > p.explore_occlusion:
        causes.append(f"occlusion {occlusion:.2f} > {p.explore_occlusion}")
    if causes:
        return Decision(Action.EXPLORE, " and ".join(causes))
    occ = (
        "unknown occlusion"
        if occlusion is None
        else f"occlusion {occlusion:.2f} <= {p.explore_occlusion}"
    )
    return Decision(Action.HARVEST, f"confidence {confidence:.2f} >= {p.explore_confidence}, {occ}")
