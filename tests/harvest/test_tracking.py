"""IoU tracker and per-track moving average on synthetic tracks."""

import numpy as np

from fruitnet.harvest.tracking import IoUTracker, MovingAverage


def test_ids_stable_through_missed_frame_and_expire():
    tracker = IoUTracker(max_missed=2)
    a, b = np.array([0, 0, 20, 20.0]), np.array([50, 50, 80, 80.0])
    ids0 = tracker.update([a, b])
    ids1 = tracker.update([b + 2, a + 1])  # order swapped, both moved a little
    assert list(ids1) == [ids0[1], ids0[0]]
    ids2 = tracker.update([b + 4])  # a missed for one frame
    assert list(ids2) == [ids0[1]]
    ids3 = tracker.update([a + 2, b + 5])  # a comes back with its old id
    assert list(ids3) == [ids0[0], ids0[1]]
    for _ in range(3):
        tracker.update([b + 5])
    assert tracker.expired == [ids0[0]] or ids0[0] not in [t.track_id for t in tracker.tracks]
    new = tracker.update([a + 2, b + 5])
    assert new[0] not in ids0 and new[1] == ids0[1]


def test_hungarian_beats_greedy_on_ambiguous_overlap():
    prev = [[0, 0, 10, 10], [5, 0, 15, 10]]
    cur = [[3, 0, 13, 10], [9, 0, 19, 10]]
    # greedy takes the best single pair (track 1 ↔ box 0, IoU 0.67), leaving track 0 with box 1
    # at IoU 0.05 < 0.1, so box 1 starts a new track; the optimal assignment pairs 0↔0 (0.54)
    # and 1↔1 (0.43) for the larger total
    hung, greedy = IoUTracker(0.1, method="hungarian"), IoUTracker(0.1, method="greedy")
    for tr in (hung, greedy):
        tr.update(prev)
    assert list(hung.update(cur)) == [0, 1]
    assert list(greedy.update(cur)) == [1, 2]


def test_moving_average_equals_mean_of_last_n():
    rng = np.random.default_rng(0)
    avg = MovingAverage(window=10)
    values = rng.normal(0, 1, (25, 3))
    for i, v in enumerate(values):
        out = avg.update(7, v)
        np.testing.assert_allclose(out, values[max(0, i - 9) : i + 1].mean(0), atol=1e-12)
    assert avg.count(7) == 10
    avg.update(8, [np.nan, 1.0, 2.0])
    np.testing.assert_allclose(avg.update(8, [3.0, 3.0, 4.0]), [3.0, 2.0, 3.0])
    avg.drop([7])
    assert avg.count(7) == 0
