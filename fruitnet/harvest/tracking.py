"""A small IoU tracker and the per-fruit N-frame moving average (Zhu et al., Biomimetics 2024).

Zhu et al. (YOLOv5-RACF, Sect. 2.4) average each apple's 3-D position over the last 10 frames.
To know which measurements belong to the same fruit across frames, :class:`IoUTracker` links boxes
frame to frame by intersection-over-union (optimal assignment with
``scipy.optimize.linear_sum_assignment``, or greedy), and :class:`MovingAverage` keeps the last
``window`` values per track id.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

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
        """
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        ids = np.full(len(boxes), -1, np.int64)
        matched_tracks = set()
        if self.tracks and len(boxes):
            previous = torch.from_numpy(np.stack([t.box for t in self.tracks]))
            iou = box_iou(previous, torch.from_numpy(boxes)).nan_to_num(0.0).numpy()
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

    NaN entries in a value are ignored component-wise, so a frame without depth does not poison
    the 3-D average.
    """

    def __init__(self, window: int = 10) -> None:
        if window < 1:
            raise ValueError(f"MovingAverage: window must be >= 1, got {window}")
        self.window = window
        self._buffers: dict[int, deque] = {}

    def update(self, key: int, value: np.ndarray) -> np.ndarray:
        """Add ``value`` for ``key`` and return the mean of its last ``window`` values."""
        buf = self._buffers.setdefault(int(key), deque(maxlen=self.window))
        buf.append(np.asarray(value, np.float64))
        return self.mean(key)

    def mean(self, key: int) -> np.ndarray:
        """The current average for ``key`` (NaN where no finite value was seen)."""
        stack = np.stack(self._buffers[int(key)])
        finite = np.isfinite(stack)
        count = finite.sum(0)
        total = np.where(finite, stack, 0.0).sum(0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, total / np.maximum(count, 1), np.nan)

    def count(self, key: int) -> int:
        """Values currently held for ``key``."""
        return len(self._buffers.get(int(key), ()))

    def drop(self, keys: list[int]) -> None:
        """Forget the buffers of ``keys`` (e.g. expired tracks)."""
        for key in keys:
            self._buffers.pop(int(key), None)
