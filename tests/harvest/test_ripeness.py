"""Colour and class ripeness."""

import numpy as np
import pytest

from fruitnet.harvest.ripeness import class_ripeness, colour_ripeness

from .scenes import make_scene


def test_red_fruit_is_ripe_and_green_is_not():
    red = make_scene(colour=(210, 35, 30))
    r = colour_ripeness(red.image, red.box)
    assert r.valid and r.ripe_red_rule and r.hue_score > 0.9 and r.score == r.hue_score
    green = make_scene(colour=(90, 190, 40))
    g = colour_ripeness(green.image, green.box)
    assert not g.ripe_red_rule and g.hue_score < 0.2
    orange = make_scene(colour=(230, 120, 30))
    o = colour_ripeness(orange.image, orange.box)
    assert g.hue_score < o.hue_score < r.hue_score


def test_mask_restricts_the_pixels():
    s = make_scene(colour=(210, 35, 30), occluder_frac=0.45)
    masked = colour_ripeness(s.image, s.box, s.visible)
    assert masked.mean_rgb[0] > 120 and masked.mean_rgb[1] < 40  # no leaf pixels
    mixed = colour_ripeness(s.image, s.box)
    assert mixed.mean_rgb[1] > masked.mean_rgb[1]


@pytest.mark.parametrize(
    ("name", "score"),
    [
        ("tomato_ripe", 1.0),
        ("tomato_unripe", 0.0),
        ("Ripe", 1.0),
        ("green_apple", 0.0),
        ("apple", None),
        (None, None),
    ],
)
def test_class_ripeness(name, score):
    assert class_ripeness(name) == score


def test_class_score_wins_and_bad_input():
    s = make_scene(colour=(90, 190, 40))
    r = colour_ripeness(s.image, s.box, class_name="tomato_ripe")
    assert r.score == 1.0 and r.hue_score < 0.2
    bad = colour_ripeness(s.image, [500, 500, 520, 520], class_name="tomato_unripe")
    assert not bad.valid and "outside" in bad.reason and bad.score == 0.0
    tiny = colour_ripeness(s.image, [10, 10, 12, 12])
    assert not tiny.valid and "too few" in tiny.reason and tiny.score is None
    grey = colour_ripeness(np.full_like(s.image, 128), s.box)
    assert grey.valid and grey.hue_score is None and "saturated" in grey.reason
