"""A small IoU tracker and the per-fruit N-frame moving average (Zhu et al., Biomimetics 2024).

Zhu et al. (YOLOv5-RACF, Sect. 2.4) average each apple's 3-D position over the last 10 frames.
To know which measurements belong to the same fruit across frames, :class:`IoUTracker` links boxes
frame to frame by intersection-over-union (optimal assignment with
``scipy.optimize.linear_sum_assignment``, or greedy), and :class:`MovingAverage` keeps the last
``window`` values per track id.
"""

from __future__ import annotations

import sys
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from fruitnet.harvest.inputs import is_finite, is_integer
from fruitnet.ops.boxes import box_iou

__all__ = ["IoUTracker", "MovingAverage", "Track"]


@dataclass
class Track:
    """One tracked fruit.

    Attributes:
        track_id: Stable integer id (never reused).
        box: Last matched ``xyxy`` box.
        hits: Frames in which the track was matched.
        missed: Consecutive frames without a match.
    """

    track_id: int
    box: np.ndarray
    hits: int = 1
    missed: int = 0


class IoUTracker:
    """Frame-to-frame IoU association.

    Args:
        iou_threshold: Smallest IoU accepted as the same fruit.
        max_missed: A track is dropped after this many consecutive frames without a match, so an
            id survives up to ``max_missed`` missed frames.
        method: ``"hungarian"`` (optimal, ``linear_sum_assignment``) or ``"greedy"``
            (highest IoU first).
    """

    def __init__(
        self, iou_threshold: float = 0.3, max_missed: int = 3, method: str = "hungarian"
    ) -> None:
        if method not in ("hungarian", "greedy"):
            raise ValueError(f"IoUTracker: method must be 'hungarian' or 'greedy', got {method!r}")
        if not (is_finite(iou_threshold) and 0 <= iou_threshold <= 1):
            raise ValueError(f"IoUTracker: iou_threshold must be in [0, 1], got {iou_threshold!r}")
        if not (is_integer(max_missed) and max_missed >= 0):
            raise ValueError(f"IoUTracker: max_missed must be an integer >= 0, got {max_missed!r}")
        self.iou_threshold = iou_threshold
        self.max_missed = max_missed
        self.method = method
        self.tracks: list[Track] = []
        self.expired: list[int] = []
        self._next_id = 0

    def update(self, boxes: np.ndarray) -> np.ndarray:
        """Associate this frame's boxes ``[N, 4]`` with the tracks.

        Returns:
            ``[N]`` int64 track ids, one per input box (new ids for unmatched boxes). Ids of
            tracks dropped in this call are left in :attr:`expired`.

        Raises:
            ValueError: when ``boxes`` is not ``[N, 4]`` or holds NaN or infinity (nothing is
                updated then).
        """
        boxes = np.asarray(boxes, np.float64)
        if boxes.size % 4:
            raise ValueError(f"IoUTracker.update: boxes must be [N, 4], got shape {boxes.shape}")
        boxes = boxes.reshape(-1, 4)
        bad = np.flatnonzero(~np.isfinite(boxes).all(1))
        if len(bad):
            raise ValueError(
                f"IoUTracker.update: boxes must be finite; row {bad[0]} is {boxes[bad[0]].tolist()}"
            )
        ids = np.full(len(boxes), -1, np.int64)
        matched_tracks = set()
        if self.tracks and len(boxes):
            previous = torch.from_numpy(np.stack([t.box for t in self.tracks]))
            iou = box_iou(previous, torch.from_numpy(boxes))
            # boxes too large for float64 areas give NaN/inf: no overlap rather than a match
            iou = iou.nan_to_num(0.0, posinf=0.0, neginf=0.0).numpy()
            for ti, bi in self._assign(iou):
                track = self.tracks[ti]
                track.box, track.hits, track.missed = boxes[bi], track.hits + 1, 0
                ids[bi] = track.track_id
                matched_tracks.add(ti)
        self.expired = []
        kept = []
        for ti, track in enumerate(self.tracks):
            if ti not in matched_tracks:
                track.missed += 1
            if track.missed > self.max_missed:
                self.expired.append(track.track_id)
            else:
                kept.append(track)
        self.tracks = kept
        for bi in np.flatnonzero(ids < 0):
            self.tracks.append(Track(self._next_id, boxes[bi]))
            ids[bi] = self._next_id
            self._next_id += 1
        return ids

    def _assign(self, iou: np.ndarray) -> list[tuple[int, int]]:
        if self.method == "hungarian":
            rows, cols = linear_sum_assignment(-iou)
            pairs = zip(rows.tolist(), cols.tolist())
            return [(r, c) for r, c in pairs if iou[r, c] >= self.iou_threshold]
        pairs, used_r, used_c = [], set(), set()
        order = np.argsort(-iou, axis=None, kind="stable")
        for r, c in zip(*np.unravel_index(order, iou.shape)):
            if iou[r, c] < self.iou_threshold:
                break
            if r not in used_r and c not in used_c:
                pairs.append((int(r), int(c)))
                used_r.add(r)
                used_c.add(c)
        return pairs

    def reset(self) -> None:
        """Forget all tracks (ids keep increasing)."""
        self.tracks = []
        self.expired = []


class MovingAverage:
    """Mean of the last ``window`` values per key (Zhu et al., Biomimetics 2024: 10 frames).

    NaN and infinite entries in a value are ignored component-wise, so a frame without depth does
    not poison the 3-D average; an average with a component that has no finite value in the
    window is ``None`` (nothing to act on), never NaN.
    """

    def __init__(self, window: int = 10) -> None:
        if not (is_integer(window) and 1 <= window <= sys.maxsize):
            raise ValueError(f"MovingAverage: window must be an integer >= 1, got {window!r}")
        self.window = int(window)
        self._buffers: dict[int, deque] = {}

    def update(self, key: int, value: np.ndarray) -> np.ndarray | None:
        """Add ``value`` for ``key`` and return the mean of its last ``window`` values.

        Raises:
            ValueError: when ``key`` is not an integer or ``value`` changes shape for a key.
        """
        key = _key(key)
        value = np.asarray(value, np.float64)
        buf = self._buffers.setdefault(key, deque(maxlen=self.window))
        if buf and buf[0].shape != value.shape:
            raise ValueError(
                f"MovingAverage: value shape {value.shape} differs from the shape {buf[0].shape} "
                f"of the earlier values of key {key}"
            )
        buf.append(value)
        return self.mean(key)

    def mean(self, key: int) -> np.ndarray | None:
        """The current average for ``key``; ``None`` when a component has no finite value."""
        stack = np.stack(self._buffers[_key(key)])
        finite = np.isfinite(stack)
        count = finite.sum(0)
        if not np.all(count > 0):
            return None
        with np.errstate(over="ignore", invalid="ignore"):
            mean = np.where(finite, stack, 0.0).sum(0) / count
            if not np.isfinite(mean).all():  # the sum overflowed: add pre-divided values
                mean = np.where(finite, stack / count, 0.0).sum(0)
        return mean

    def count(self, key: int) -> int:
        """Values currently held for ``key``."""
        return len(self._buffers.get(_key(key), ()))

    def drop(self, keys: list[int]) -> None:
        """Forget the buffers of ``keys`` (e.g. expired tracks)."""
        for key in keys:
            self._buffers.pop(_key(key), None)


def _key(key) -> int:
    if not is_integer(key):
        raise ValueError(f"MovingAverage: key must be an integer track id, got {key!r}")
    return int(key)
