"""Vectorised building blocks of greedy detection-to-label matching.

Both matchers, COCO's (:mod:`fruitnet.evaluation.coco_eval`) and Ultralytics'
(:mod:`fruitnet.evaluation.metrics`), first pair every detection with the labels of its group
(image, or image × class), then lay the candidates out as one padded row per detection in rank
order, so each rank step is one array operation over all images.
"""

from __future__ import annotations

import numpy as np


def key_pairs(key_d: np.ndarray, key_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All (detection, label) index pairs sharing a group key, labels in their input order."""
    g_order = np.argsort(key_g, kind="stable")
    lo = np.searchsorted(key_g[g_order], key_d)
    cnt = np.searchsorted(key_g[g_order], key_d, "right") - lo
    pair_d = np.repeat(np.arange(len(key_d)), cnt)
    pair_g = g_order[np.repeat(lo - np.cumsum(cnt) + cnt, cnt) + np.arange(len(pair_d))]
    return pair_d, pair_g


def candidate_rows(
    pair_d: np.ndarray, pair_g: np.ndarray, iou: np.ndarray, rank: np.ndarray, fill: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One padded row of candidate labels per detection, rows sorted by ``rank`` (stable).

    Args:
        pair_d, pair_g, iou: Non-empty candidate pairs (labels of one detection in label order).
        rank: Rank of each detection (the order the greedy matcher visits them).
        fill: Label index written into the padding.

    Returns:
        ``rows`` (detection of each row), ``n_cand`` (its candidates), ``cand_g`` and
        ``cand_iou`` (``[rows, max candidates]``, padding ``fill`` / -1) and the ``pad`` mask.
    """
    rows, first, n_cand = np.unique(pair_d, return_index=True, return_counts=True)
    by_rank = np.argsort(rank[rows], kind="stable")
    rows, first, n_cand = rows[by_rank], first[by_rank], n_cand[by_rank]
    col = np.arange(int(n_cand.max()))
    pad = col >= n_cand[:, None]
    src = np.minimum(first[:, None] + col, len(pair_d) - 1)
    return rows, n_cand, np.where(pad, fill, pair_g[src]), np.where(pad, -1.0, iou[src]), pad
