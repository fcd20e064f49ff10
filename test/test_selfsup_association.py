"""Association score and greedy one-to-one matching, on hand-computed boxes (drive test in *_drive.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.records import ObjectBox
from objdepth_ros.selfsup.association import MIN_SCORE, associate, association_scores, greedy_match


def _box(track: int, center, size=(4.0, 1.5, 1.8), box2d=(0, 0, 10, 10)) -> ObjectBox:
    return ObjectBox("Car", track, np.asarray(center, float), np.asarray(size, float), 0.0, np.asarray(box2d, float))


def test_score_hand_computed():
    b = np.array([[0.0, 0.0, 10.0, 10.0]])
    c = np.array([[0.0, 0.0, 10.0]])
    s = np.array([[4.0, 1.5, 1.8]])
    assert association_scores(b, c, s, b, c, s)[0, 0] == pytest.approx(3.5)  # 1 + 1 + 0.5 * 3
    b2 = np.array([[5.0, 0.0, 15.0, 10.0]])  # IoU 50 / 150
    c2 = np.array([[3.0, 0.0, 14.0]])  # 5 m away
    s2 = np.array([[4.5, 1.5, 1.6]])
    expected = 1 / 3 + np.exp(-5) + 0.5 * (np.exp(-0.5) + 1 + np.exp(-0.2))
    assert association_scores(b, c, s, b2, c2, s2)[0, 0] == pytest.approx(expected, rel=1e-12)
    t = association_scores(*(torch.tensor(x) for x in (b, c, s, b2, c2, s2)))
    assert isinstance(t, torch.Tensor) and t.item() == pytest.approx(expected, rel=1e-12)


def test_greedy_one_to_one_and_min_score():
    scores = np.array([[3.0, 2.9], [2.95, 1.0]])
    np.testing.assert_array_equal(greedy_match(scores, 1.5), [0, -1])  # (0,0) first; (1,1) below the minimum
    np.testing.assert_array_equal(greedy_match(scores, 0.5), [0, 1])
    np.testing.assert_array_equal(greedy_match(np.array([[2.0, 2.0], [2.0, 2.0]])), [0, 1])  # ties: lower index
    np.testing.assert_array_equal(greedy_match(np.zeros((3, 0))), [-1, -1, -1])
    np.testing.assert_array_equal(greedy_match(torch.tensor([[1.0], [3.0]])), [-1, 0])


def test_associate_objects_picks_the_nearby_car_not_the_lookalike():
    target = [_box(1, [0, 0, 10]), _box(2, [3, 0, 20], box2d=(40, 0, 50, 8))]
    source = [_box(8, [3.2, 0, 21], box2d=(41, 0, 51, 8)), _box(9, [0, 0, 11], box2d=(1, 0, 11, 10)),
              _box(10, [-6, 0, 12], box2d=(80, 0, 90, 10))]
    np.testing.assert_array_equal(associate(target, source), [1, 0])
    # The car that left the view stays unmatched: its same-size lookalike scores only ~1.5 + exp(-d).
    np.testing.assert_array_equal(associate(target, source[2:]), [-1, -1])
    assert associate([], source).shape == (0,) and (associate(target, []) == -1).all()
    assert 1.5 < MIN_SCORE < 3.5


def test_the_papers_rule_gives_each_target_its_best_source_shared_and_unthresholded():
    from objdepth_ros.selfsup.association import best_match, match

    scores = np.array([[3.0, 1.0], [2.9, 0.5], [0.2, 0.1]])
    assert best_match(scores, min_score=0.0).tolist() == [0, 0, 0]  # two targets share source 0
    assert best_match(scores).tolist() == [0, 0, -1]  # the default threshold 1.75
    assert match(scores, "one_to_one").tolist() == [0, -1, -1]  # greedy: target 1 loses source 0
    assert match(scores, "one_to_one", 0.0).tolist() == [0, 1, -1]
    assert best_match(np.zeros((2, 0))).tolist() == [-1, -1]
    with pytest.raises(ValueError, match="association must be one of"):
        match(scores, "hungarian")
