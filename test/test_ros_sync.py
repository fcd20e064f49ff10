"""Image/CameraInfo pairing by stamp: exact, within slop, unpaired, out of order, bounded caches."""

from __future__ import annotations

import pytest

from objdepth_ros.ros.sync import StampPairer

MS = 1_000_000


def test_exact_stamps_pair_at_once_in_either_order():
    p = StampPairer(slop_ns=5 * MS)
    assert p.add_image(100 * MS, "img0") == []
    (pair,) = p.add_info(100 * MS, "info0")
    assert (pair.stamp_ns, pair.image, pair.info, pair.exact) == (100 * MS, "img0", "info0", True)
    (pair,) = p.add_info(200 * MS, "info1") + p.add_image(200 * MS, "img1")
    assert (pair.image, pair.info, pair.info_stamp_ns) == ("img1", "info1", 200 * MS)
    assert p.counters.paired_exact == 2 and p.counters.paired_slop == 0
    assert p.waiting_images == 0


def test_exact_match_is_preferred_over_a_nearer_looking_neighbour():
    p = StampPairer(slop_ns=5 * MS)
    p.add_info(98 * MS, "early")
    p.add_info(100 * MS, "exact")
    (pair,) = p.add_image(100 * MS, "img")
    assert pair.info == "exact" and pair.exact


def test_nearest_info_within_slop_pairs_and_beyond_slop_does_not():
    p = StampPairer(slop_ns=5 * MS)
    p.add_info(96 * MS, "a")  # 4 ms before
    p.add_info(103 * MS, "b")  # 3 ms after: nearest
    (pair,) = p.add_image(100 * MS, "img")
    assert (pair.info, pair.info_stamp_ns, pair.exact) == ("b", 103 * MS, False)
    assert p.add_image(300 * MS, "far") == []
    assert p.add_info(306 * MS, "too late") == []  # 6 ms > slop
    assert p.add_info(305 * MS, "at slop") != []  # exactly the slop still pairs
    assert p.counters.paired_slop == 2


def test_out_of_order_arrivals_pair_by_stamp_not_by_arrival():
    p = StampPairer(slop_ns=0)
    for s in (300, 100, 200):
        assert p.add_image(s * MS, f"img{s}") == []
    pairs = p.add_info(200 * MS, "i200") + p.add_info(100 * MS, "i100") + p.add_info(300 * MS, "i300")
    assert [(q.image, q.info) for q in pairs] == [("img200", "i200"), ("img100", "i100"), ("img300", "i300")]


def test_a_late_info_completes_the_images_up_to_its_stamp_and_later_ones_wait_for_theirs():
    p = StampPairer(slop_ns=5 * MS)
    p.add_image(99 * MS, "x")
    p.add_image(102 * MS, "y")
    p.add_image(110 * MS, "z")
    assert [q.image for q in p.add_info(100 * MS, "i100")] == ["x"]
    assert p.waiting_images == 2  # y could still get an info stamped 102..107
    pairs = p.add_info(110 * MS, "i110")
    assert [(q.image, q.info) for q in pairs] == [("y", "i100"), ("z", "i110")]


def test_an_image_waits_for_its_own_info_rather_than_the_previous_frames():
    p = StampPairer(slop_ns=5 * MS)  # frames 1 ms apart, closer than the slop
    p.add_info(1 * MS, "i1")
    assert p.add_image(2 * MS, "img2") == []
    (pair,) = p.add_info(2 * MS, "i2")
    assert (pair.image, pair.info, pair.exact) == ("img2", "i2", True)
    # CameraInfo stamped a little before each image (another driver): paired once the next one arrives
    p = StampPairer(slop_ns=5 * MS)
    p.add_info(98 * MS, "i98")
    assert p.add_image(100 * MS, "img100") == []
    (pair,) = p.add_info(198 * MS, "i198")
    assert (pair.image, pair.info, pair.exact) == ("img100", "i98", False)


def test_caches_are_bounded_and_evictions_counted():
    p = StampPairer(slop_ns=0, max_images=3, max_infos=2)
    for s in range(10):
        p.add_image(s * MS, s)
    assert p.waiting_images == 3
    assert p.counters.images_unpaired == 7
    # the newest images survive: 7, 8, 9
    assert [q.image for q in p.add_info(9 * MS, "i9") + p.add_info(7 * MS, "i7")] == [9, 7]
    for s in range(20, 25):
        p.add_info(s * MS, s)
    # i9, i7 were used; 20, 21, 22 were evicted unused once 23 and 24 arrived
    assert p.counters.infos_unused == 3
    assert p.add_image(20 * MS, "gone") == []
    assert p.add_image(24 * MS, "kept")[0].info == 24


def test_duplicate_image_stamp_replaces_and_counts():
    p = StampPairer()
    p.add_image(5, "first")
    p.add_image(5, "second")
    assert p.counters.duplicate_images == 1
    assert p.add_info(5, "info")[0].image == "second"


def test_reset_forgets_cached_messages():
    p = StampPairer()
    p.add_info(5, "info")
    p.reset()
    assert p.add_image(5, "img") == []


def test_bad_configuration_is_rejected_with_a_clear_message():
    with pytest.raises(ValueError, match="slop_ns"):
        StampPairer(slop_ns=-1)
    with pytest.raises(ValueError, match="max_images"):
        StampPairer(max_images=0)
