"""KITTI object benchmark: hand-computed AP cases, the mmdetection3d regression fixture, and a literal
per-frame, per-threshold transcription of the devkit loops as an oracle for the vectorised matching."""

from __future__ import annotations

import numpy as np
import pytest

from objdepth_ros.evaluation.detection import (
    LOOSE_OVERLAP,
    MAX_OCCLUSION,
    MAX_TRUNCATION,
    MIN_HEIGHT,
    N_SAMPLE_PTS,
    Boxes,
    error_breakdown,
    evaluate_detection,
    get_thresholds,
    match_2d,
    meets_difficulty,
    objects_meet_difficulty,
)
from objdepth_ros.geometry.iou import box_intersection_2d, iou_2d, iou_3d, iou_bev
from objdepth_ros.records import ObjectBox


def car(x, z, box2d, score=1.0, name="Car", ry=0.0, occ=0, trunc=0.0):
    return ObjectBox(name, 0, np.array([x, 1.0, z]), np.array([4.0, 1.5, 1.6]), ry, np.array(box2d, float),
                     score=score, truncation=trunc, occlusion=occ)


TALL = [100.0, 100.0, 200.0, 180.0]  # 80 px high: easy, moderate and hard


def frames(*objs):
    return [Boxes.from_objects(list(o)) for o in objs]


def test_one_correct_top_detection_is_1_of_11_under_r11_and_0_under_r40():
    gt = frames([car(0, 20, TALL)])
    dt = frames([car(0, 20, TALL, score=0.9)])
    r = evaluate_detection(gt, dt, classes=["Car"])
    for metric in ("bbox", "bev", "3d"):
        c = r.curves["Car"][metric]["moderate"]
        assert c.num_gt == 1
        np.testing.assert_allclose(c.ap11, 100 / 11)
        assert c.ap40 == 0.0


def test_r11_and_r40_on_a_hand_made_ranking():
    # two frames, two cars; detections ranked TP (0.9), FP (0.8), TP (0.7)
    gt = frames([car(0, 20, TALL)], [car(5, 30, TALL)])
    fp_box = [600.0, 100.0, 700.0, 180.0]
    dt = frames([car(0, 20, TALL, 0.9)], [car(-8, 40, fp_box, 0.8), car(5, 30, TALL, 0.7)])
    c = evaluate_detection(gt, dt, classes=["Car"]).curves["Car"]["bbox"]["moderate"]
    np.testing.assert_allclose(c.thresholds, [0.9, 0.7])
    np.testing.assert_allclose(c.precision[:3], [1.0, 2 / 3, 0.0])
    np.testing.assert_allclose(c.recall[:2], [0.5, 1.0])
    np.testing.assert_allclose(c.ap11, 100 / 11)  # only prec[0] sits on an R11 position
    np.testing.assert_allclose(c.ap40, 100 * (2 / 3) / 40)
    # orientation similarity: alpha equal -> 1 per TP
    np.testing.assert_allclose(c.aos[:2], [1.0, 2 / 3])


def test_aos_similarity_of_a_quarter_turn_is_one_half():
    gt = frames([car(0, 20, TALL, ry=0.0)])
    dt = frames([car(0, 20, TALL, 0.9, ry=np.pi / 2)])
    c = evaluate_detection(gt, dt, classes=["Car"]).curves["Car"]["bbox"]["moderate"]
    np.testing.assert_allclose(c.aos[0], 0.5)
    np.testing.assert_allclose(c.aos11, 50 / 11)


def test_van_dontcare_and_difficulty_are_ignored_as_the_devkit_does():
    small = [300.0, 100.0, 340.0, 130.0]  # 30 px high: ignored for easy, counted for moderate
    dc_region = [600.0, 90.0, 720.0, 200.0]
    fp_box = [610.0, 100.0, 700.0, 180.0]
    gt_objs = [car(0, 20, TALL), car(3, 50, small), car(-5, 15, [800.0, 100.0, 900.0, 190.0], name="Van"),
               ObjectBox("DontCare", -1, np.full(3, -1000.0), -np.ones(3), -10.0, np.array(dc_region))]
    dt_objs = [car(0, 20, TALL, 0.9), car(3, 50, small, 0.8), car(-5, 15, [800.0, 100.0, 900.0, 190.0], 0.7),
               car(-8, 40, fp_box, 0.95)]
    r = evaluate_detection(frames(gt_objs), frames(dt_objs), classes=["Car"])
    easy, moderate = r.curves["Car"]["bbox"]["easy"], r.curves["Car"]["bbox"]["moderate"]
    assert easy.num_gt == 1 and moderate.num_gt == 2  # the Van never counts
    # 2D: the Van detection is absorbed by the Van, the top-scoring one in the DontCare region is no FP
    np.testing.assert_allclose(moderate.thresholds, [0.9, 0.8])
    np.testing.assert_allclose(moderate.precision[:3], [1.0, 1.0, 0.0])
    # BEV and 3D: DontCare does not apply, so the 0.95 detection is a false positive at both thresholds
    for metric in ("bev", "3d"):
        np.testing.assert_allclose(r.curves["Car"][metric]["moderate"].precision[:3], [2 / 3, 2 / 3, 0.0])
    # easy: the 30 px car is ignored ground truth and its 30 px detection an ignored detection
    np.testing.assert_allclose(easy.thresholds, [0.9])
    assert easy.ap11 == pytest.approx(100 / 11)
    assert r.curves["Car"]["bev"]["easy"].ap11 == pytest.approx(50 / 11)


def test_mmdetection3d_regression_fixture():
    gt = Boxes.from_kitti(
        ["Pedestrian", "Cyclist", "Car", "Car", "Car", "DontCare", "DontCare"],
        bbox=[[674.9179, 165.48549, 693.23694, 193.42134], [676.21954, 165.70988, 691.63745, 193.83748],
              [389.4093, 182.48041, 421.49072, 202.13422], [232.0577, 186.16724, 301.94623, 217.4024],
              [758.6537, 172.98509, 816.32434, 212.76743], [532.37, 176.35, 542.68, 185.27],
              [559.62, 175.83, 575.4, 183.15]],
        truncated=[0.0, 0.0, 0.0, -1.0, -1.0, -1.0, -1.0], occluded=[0, 0, 3, -1, -1, -1, -1],
        alpha=[-1.57, 1.85, -1.65, -10.0, -10.0, -10.0, -10.0],
        dimensions=[[12.34, 2.85, 2.63], [3.69, 1.67, 1.87], [2.02, 1.86, 0.6]] + [[-1.0] * 3] * 4,
        location=[[0.47, 1.49, 69.44], [-16.53, 2.39, 58.49], [4.59, 1.32, 45.84]] + [[-1000.0] * 3] * 4,
        rotation_y=[-1.56, 1.57, -1.55, -10.0, -10.0, -10.0, -10.0])
    dt = Boxes.from_kitti(
        ["Pedestrian", "Cyclist", "Car", "Car", "Car"],
        bbox=gt.bbox[:5],
        alpha=[1.0744612, 1.2775835, 1.82563, 2.1145396, -1.7676563],
        dimensions=[[1.4441837, 1.7450154, 0.53160036], [1.6501029, 1.7540325, 0.5162356],
                    [3.9313498, 1.4899347, 1.5655756], [4.0111866, 1.5350999, 1.585221],
                    [3.7337692, 1.5117968, 1.5515774]],
        location=[[4.6671643, 1.285098, 45.836895], [4.658241, 1.3088846, 45.85148],
                  [-16.598526, 2.298814, 58.618088], [-18.629122, 2.2990575, 39.305355],
                  [7.0964046, 1.5178275, 29.32426]],
        rotation_y=[1.174933, 1.3778262, 1.550529, 1.6742425, -1.5330327],
        score=[0.18151495, 0.57920843, 0.27795696, 0.23100418, 0.21541929])
    classes = ["Pedestrian", "Cyclist", "Car"]
    loose = {c: {"bbox": v, "bev": v2, "3d": v2} for c, v, v2 in
             (("Pedestrian", 0.5, 0.25), ("Cyclist", 0.5, 0.25), ("Car", 0.7, 0.5))}
    precision_sum = orientation_sum = 0.0
    overall_11, overall_40 = [], []
    for overlaps in (None, loose):
        r = evaluate_detection([gt], [dt], classes, min_overlaps=overlaps)
        expected_aos11 = {"Pedestrian": 0.55020816, "Cyclist": 8.36633862, "Car": 8.63476893}
        for cls in classes:
            bbox = r.curves[cls]["bbox"]
            assert bbox["easy"].num_gt == 0 and bbox["easy"].ap11 is None  # the ports print 0 here
            for d in ("moderate", "hard"):
                np.testing.assert_allclose(bbox[d].ap11, 9.09090909)
                np.testing.assert_allclose(bbox[d].ap40, 2.5 if cls == "Car" else 0.0, atol=1e-12)
                np.testing.assert_allclose(bbox[d].aos11, expected_aos11[cls], rtol=1e-7)
                np.testing.assert_allclose(bbox[d].aos40, 1.58140643 if cls == "Car" else 0.0, rtol=1e-7,
                                           atol=1e-12)
                for metric in ("bev", "3d"):
                    assert r.curves[cls][metric][d].ap11 == 0.0 and r.curves[cls][metric][d].ap40 == 0.0
            for c in bbox.values():
                precision_sum += c.precision.sum()
                orientation_sum += c.aos.sum()
        if overlaps is None:
            overall_11 = [r.curves[c]["bbox"]["moderate"].ap11 for c in classes]
            overall_40 = [r.curves[c]["bbox"]["moderate"].ap40 for c in classes]
    # test_eval_class sums and test_kitti_eval's Overall_2D moderate values
    np.testing.assert_allclose(precision_sum, 16)
    np.testing.assert_allclose(orientation_sum, 10.252829201850309)
    np.testing.assert_allclose(np.mean(overall_11), 9.090909090909092)
    np.testing.assert_allclose(np.mean(overall_40), 0.8333333333333334)


def test_get_thresholds_matches_the_devkit_recall_sampling():
    # fewer TPs than recall steps: every score is kept
    np.testing.assert_allclose(get_thresholds(np.array([0.2, 0.9, 0.5]), 3), [0.9, 0.5, 0.2])
    # 400 ground truths, 400 TPs: recall (i + 1) / 400 reaches each step of 1/40 at i = 0, 9, 19, ...
    scores = np.linspace(1, 0, 400, endpoint=False)
    t = get_thresholds(scores, 400)
    assert len(t) == N_SAMPLE_PTS
    np.testing.assert_allclose(t[:3], scores[[0, 9, 19]])


# ------------------------------------------------------------------ a literal transcription as the oracle


def _oracle(gt: list[Boxes], dt: list[Boxes], cls: str, metric: str, k: int, min_ov: float):
    c = cls.lower()
    neighbour = {"car": "van", "pedestrian": "person_sitting"}.get(c)

    def clean(g, d):
        ign_g, ign_d, n = [], [], 0
        for i in range(len(g)):
            name = g.name[i].lower()
            valid = 1 if name == c else (0 if name == neighbour else -1)
            h = g.bbox[i, 3] - g.bbox[i, 1]
            ignore = g.occluded[i] > MAX_OCCLUSION[k] or g.truncated[i] > MAX_TRUNCATION[k] or h <= MIN_HEIGHT[k]
            if valid == 1 and not ignore:
                ign_g.append(0)
                n += 1
            elif valid == 0 or (ignore and valid == 1):
                ign_g.append(1)
            else:
                ign_g.append(-1)
        for j in range(len(d)):
            h = abs(d.bbox[j, 3] - d.bbox[j, 1])
            ign_d.append(1 if h < MIN_HEIGHT[k] else (0 if d.name[j].lower() == c else -1))
        dc = g.bbox[[s.lower() == "dontcare" for s in g.name]]
        return ign_g, ign_d, n, dc

    def overlap(g, d):
        if metric == "bbox":
            return iou_2d(d.bbox, g.bbox)
        if metric == "bev":
            return iou_bev(d.bev(), g.bev())
        return iou_3d(d.box3d(), g.box3d())

    def stats(g, d, ov, ign_g, ign_d, dc, compute_fp, thresh):
        assigned = [False] * len(d)
        low = [compute_fp and d.score[j] < thresh for j in range(len(d))]
        tp = fp = fn = 0
        sim, scores = 0.0, []
        for i in range(len(g)):
            if ign_g[i] == -1:
                continue
            det, valid, max_ov, assigned_ignored = -1, -1e7, 0.0, False
            for j in range(len(d)):
                if ign_d[j] == -1 or assigned[j] or low[j]:
                    continue
                o = ov[j, i]
                if not compute_fp and o > min_ov and d.score[j] > valid:
                    det, valid = j, d.score[j]
                elif compute_fp and o > min_ov and (o > max_ov or assigned_ignored) and ign_d[j] == 0:
                    max_ov, det, valid, assigned_ignored = o, j, 1, False
                elif compute_fp and o > min_ov and valid == -1e7 and ign_d[j] == 1:
                    det, valid, assigned_ignored = j, 1, True
            if valid == -1e7 and ign_g[i] == 0:
                fn += 1
            elif valid != -1e7 and (ign_g[i] == 1 or ign_d[det] == 1):
                assigned[det] = True
            elif valid != -1e7:
                tp += 1
                scores.append(d.score[det])
                sim += (1 + np.cos(g.alpha[i] - d.alpha[det])) / 2
                assigned[det] = True
        if compute_fp:
            fp = sum(1 for j in range(len(d)) if not (assigned[j] or ign_d[j] != 0 or low[j]))
            if metric == "bbox" and len(dc) and len(d):
                area = (d.bbox[:, 2] - d.bbox[:, 0]) * (d.bbox[:, 3] - d.bbox[:, 1])
                cover = box_intersection_2d(d.bbox, dc) / area[:, None]
                for i in range(len(dc)):
                    for j in range(len(d)):
                        if assigned[j] or ign_d[j] != 0 or low[j]:
                            continue
                        if cover[j, i] > min_ov:
                            assigned[j] = True
                            fp -= 1
        return tp, fp, fn, sim, scores

    cleaned = [clean(g, d) for g, d in zip(gt, dt)]
    ovs = [overlap(g, d) for g, d in zip(gt, dt)]
    n_gt = sum(x[2] for x in cleaned)
    scores = []
    for g, d, ov, (ig, idt, _, dc) in zip(gt, dt, ovs, cleaned):
        scores += stats(g, d, ov, ig, idt, dc, False, 0.0)[4]
    thresholds = get_thresholds(np.array(scores), n_gt)
    pr = np.zeros((len(thresholds), 4))
    for g, d, ov, (ig, idt, _, dc) in zip(gt, dt, ovs, cleaned):
        for t, th in enumerate(thresholds):
            tp, fp, fn, sim, _ = stats(g, d, ov, ig, idt, dc, True, th)
            pr[t] += [tp, fp, fn, sim]
    prec, aos = np.zeros(N_SAMPLE_PTS), np.zeros(N_SAMPLE_PTS)
    for i in range(len(thresholds)):
        den = pr[i, 0] + pr[i, 1]
        prec[i] = pr[i, 0] / den if den else 0.0
        aos[i] = pr[i, 3] / den if den else 0.0
    for i in range(len(thresholds)):
        prec[i] = prec[i:].max()
        aos[i] = aos[i:].max()
    return n_gt, prec, aos


def _random_frame(rng: np.random.Generator) -> tuple[Boxes, Boxes]:
    names = ["Car", "Car", "Car", "Van", "Pedestrian", "Cyclist", "DontCare"]
    n = rng.integers(0, 7)
    g_names = list(rng.choice(names, n))
    centre = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(0.5, 1.5, n), rng.uniform(8, 20, n)])
    size = np.column_stack([rng.uniform(1, 4.5, n), rng.uniform(1.4, 1.8, n), rng.uniform(0.6, 1.8, n)])
    ry = rng.uniform(-np.pi, np.pi, n)
    top = rng.uniform(100, 150, n)
    box = np.column_stack([rng.uniform(0, 400, n), top, np.zeros(n), top + rng.uniform(15, 80, n)])
    box[:, 2] = box[:, 0] + rng.uniform(20, 120, n)
    gt = Boxes(np.array(g_names, dtype=object), box, rng.choice([0.0, 0.2, 0.4, 0.6], n),
               rng.integers(0, 4, n).astype(float), ry - np.arctan2(centre[:, 0], centre[:, 2]), size, centre, ry,
               np.zeros(n))
    # detections: jittered copies of some ground truth plus random ones, random classes now and then
    pick = rng.random(n) < 0.7
    m_copy, m_rand = int(pick.sum()), rng.integers(0, 4)
    m = m_copy + m_rand
    d_names = [g if rng.random() > 0.15 else "Car" for g in np.array(g_names, dtype=object)[pick]]
    d_names += list(rng.choice(["Car", "Pedestrian", "Cyclist"], m_rand))
    d_names = ["Car" if s == "DontCare" else s for s in d_names]
    rand_centre = np.column_stack([rng.uniform(-4, 4, m_rand), np.ones(m_rand), rng.uniform(8, 20, m_rand)])
    d_centre = np.concatenate([centre[pick] + rng.normal(0, 0.4, (m_copy, 3)), rand_centre])
    d_size = np.concatenate([size[pick] * rng.uniform(0.8, 1.2, (m_copy, 3)), np.tile([3.9, 1.5, 1.6], (m_rand, 1))])
    d_ry = np.concatenate([ry[pick] + rng.normal(0, 0.3, m_copy), rng.uniform(-np.pi, np.pi, m_rand)])
    d_box = np.concatenate([box[pick] + rng.normal(0, 6, (m_copy, 4)),
                            np.column_stack([rng.uniform(0, 400, m_rand), rng.uniform(100, 150, m_rand),
                                             np.zeros(m_rand), np.zeros(m_rand)])])
    d_box[m_copy:, 2] = d_box[m_copy:, 0] + rng.uniform(20, 100, m_rand)
    d_box[m_copy:, 3] = d_box[m_copy:, 1] + rng.uniform(15, 80, m_rand)
    score = np.round(rng.uniform(0, 1, m), 2)  # coarse scores: ties happen
    dt = Boxes(np.array(d_names, dtype=object), d_box, np.zeros(m), np.zeros(m),
               d_ry - np.arctan2(d_centre[:, 0], d_centre[:, 2]), d_size, d_centre, d_ry, score)
    return gt, dt


def test_vectorised_matching_equals_the_devkit_loops_on_random_scenes():
    rng = np.random.default_rng(7)
    scenes = [_random_frame(rng) for _ in range(60)]
    gt, dt = [s[0] for s in scenes], [s[1] for s in scenes]
    classes = ["Car", "Pedestrian", "Cyclist"]
    min_ov = {"Car": 0.5, "Pedestrian": 0.3, "Cyclist": 0.3}  # loose enough for many 3D matches
    r = evaluate_detection(gt, dt, classes, min_overlaps=min_ov)
    checked = 0
    for cls in classes:
        for metric in ("bbox", "bev", "3d"):
            for k, diff in enumerate(("easy", "moderate", "hard")):
                n_gt, prec, aos = _oracle(gt, dt, cls, metric, k, min_ov[cls])
                c = r.curves[cls][metric][diff]
                assert c.num_gt == n_gt
                np.testing.assert_allclose(c.precision, prec, atol=1e-12, err_msg=f"{cls} {metric} {diff}")
                if metric == "bbox":
                    np.testing.assert_allclose(c.aos, aos, atol=1e-12, err_msg=f"{cls} aos {diff}")
                checked += int(prec.any())
    assert checked >= 15  # the scenes produce real curves, not just zeros


def test_mismatched_frame_counts_and_unknown_class_raise():
    with pytest.raises(ValueError, match="2 ground-truth frames but 1"):
        evaluate_detection(frames([], []), frames([]))
    with pytest.raises(ValueError, match="no minimum overlap for class 'Truck'"):
        evaluate_detection(frames([]), frames([]), classes=["Truck"])


def test_difficulties_are_the_devkits_thresholds_in_one_place():
    # moderate: height > 25 px (25 itself is ignored, the devkit's `<=`), occlusion <= 1, truncation <= 0.3
    h = [25.0, 25.01, 30.0, 30.0, 30.0, 30.0]
    occ = [0, 0, 1, 2, 0, 0]
    trunc = [0.0, 0.0, 0.0, 0.0, 0.3, 0.31]
    assert meets_difficulty(h, occ, trunc, "moderate").tolist() == [False, True, True, False, True, False]
    # hard admits occlusion 2 and truncation 0.5, not occlusion 3 (unknown) or truncation 0.51
    assert meets_difficulty([30.0] * 4, [2, 3, 0, 0], [0.0, 0.0, 0.5, 0.51], "hard").tolist() == [
        True, False, True, False]
    assert meets_difficulty([40.0, 40.5], [0, 0], [0.15, 0.15], "easy").tolist() == [False, True]
    with pytest.raises(ValueError, match="unknown KITTI difficulty 'medium'"):
        meets_difficulty([30.0], [0], [0.0], "medium")
    # on a 192-px image the 25-px minimum at KITTI's 375 px is 25 * 192 / 375 = 12.8 px
    objs = [car(0, 20, [0, 0, 10, 12.8]), car(0, 20, [0, 0, 10, 12.9]), car(0, 20, [0, 0, 10, 30], occ=3)]
    assert objects_meet_difficulty(objs, "hard", 192).tolist() == [False, True, False]
    assert objects_meet_difficulty(objs, "hard", 375).tolist() == [False, False, False]


def test_min_height_scale_counts_small_boxes_of_small_images():
    low = [100.0, 100.0, 200.0, 120.0]  # 20 px high: no difficulty at KITTI's size, moderate at 192 px
    gt, dt = frames([car(0, 20, low)]), frames([car(0, 20, low, 0.9)])
    assert evaluate_detection(gt, dt, classes=["Car"]).curves["Car"]["bbox"]["moderate"].num_gt == 0
    r = evaluate_detection(gt, dt, classes=["Car"], min_height_scale=192 / 375)
    assert r.curves["Car"]["bbox"]["moderate"].num_gt == 1 and r.curves["Car"]["bbox"]["easy"].num_gt == 0
    assert r.to_json()["min_height_scale"] == 192 / 375


def test_loose_overlaps_accept_a_box_shifted_by_a_fifth_of_its_length():
    # 0.8 m along the 4 m length: BEV and 3D IoU (4 - 0.8) / (4 + 0.8) = 0.667, under 0.7 and over 0.5
    gt = frames(*[[car(0, 20 + i, TALL)] for i in range(4)])
    dt = frames(*[[car(0.8, 20 + i, TALL, score=0.9 - 0.1 * i)] for i in range(4)])
    exact = frames(*[[car(0, 20 + i, TALL, score=0.9 - 0.1 * i)] for i in range(4)])
    strict = evaluate_detection(gt, dt, classes=["Car"])
    loose = evaluate_detection(gt, dt, classes=["Car"], metrics=("bev", "3d"), min_overlaps=LOOSE_OVERLAP)
    reference = evaluate_detection(gt, exact, classes=["Car"])
    assert loose.min_overlaps["Car"] == {"bbox": 0.7, "bev": 0.5, "3d": 0.5}
    for metric in ("bev", "3d"):
        assert strict.ap("Car", metric, "moderate") == 0.0
        # 4 thresholds, precision 1 at positions 0-3: R40 counts positions 1-3 of 40, R11 position 0 of 11
        assert loose.ap("Car", metric, "moderate") == reference.ap("Car", metric, "moderate") == 7.5
        assert loose.ap("Car", metric, "moderate", r40=False) == pytest.approx(100 / 11)


def _box(x, z, box2d, size=(4.0, 1.5, 1.6), ry=0.0, score=1.0, name="Car"):
    return ObjectBox(name, 0, np.array([x, 1.0, z]), np.array(size), ry, np.array(box2d, float), score=score)


def test_match_2d_is_greedy_by_score_one_to_one():
    gt = Boxes.from_objects([_box(0, 10, [0, 0, 100, 100]), _box(0, 10, [300, 0, 400, 100])])
    dt = Boxes.from_objects([_box(0, 10, [0, 0, 100, 90], score=0.5), _box(0, 10, [0, 0, 100, 100], score=0.9),
                             _box(0, 10, [300, 0, 340, 100], score=0.8)])  # IoU 0.4 with gt 1: no match
    assert match_2d(gt, dt) == [(0, 1)]


def test_error_breakdown_of_matched_boxes_by_distance():
    a, b, far = [0, 0, 100, 100], [300, 0, 400, 80], [600, 0, 640, 20]
    gt = frames([_box(0, 8, a)], [_box(2, 25, b), _box(-5, 45, far), _box(1, 30, a, name="Van")])
    dt = frames(
        [_box(0.3, 8.4, a, size=(4.2, 1.5, 1.6), ry=0.1, score=0.9)],
        [_box(2, 24, b, size=(4.0, 1.4, 1.9), ry=np.pi - 0.1, score=0.8),
         _box(-5, 45, [560, 0, 600, 20], score=0.7)],  # beside the far car: no 2D overlap
    )
    r = error_breakdown(gt, dt, classes=["Car"])
    assert r["match_iou_2d"] == 0.5
    car_r = r["classes"]["Car"]
    bins = {(x["min"], x["max"]): x for x in car_r["by_distance"]}
    near, mid, far_bin = bins[(0.0, 10.0)], bins[(20.0, 30.0)], bins[(40.0, 60.0)]
    assert (near["gt"], near["matched"], mid["gt"], mid["matched"], far_bin["gt"], far_bin["matched"]) == (
        1, 1, 1, 1, 1, 0)
    assert bins[(10.0, 20.0)]["gt"] == 0 and bins[(10.0, 20.0)]["depth_error_m"] is None
    # near: 0.4 m too far (5 %), centre 0.5 m off in the top view (0.3, 0.4), 0.1 rad, 0.2 m too long
    assert near["depth_error_m"] == pytest.approx(0.4) and near["depth_error_rel"] == pytest.approx(0.05)
    assert near["depth_bias_m"] == pytest.approx(0.4) and near["center_error_bev_m"] == pytest.approx(0.5)
    assert near["orientation_error_deg"] == pytest.approx(np.degrees(0.1)) and near["orientation_flipped"] == 0.0
    assert near["size_error_m"] == pytest.approx({"l": 0.2, "h": 0.0, "w": 0.0})
    # mid: 1 m too near (4 %), heading reversed but for 0.1 rad, 0.1 m too low and 0.3 m too wide
    assert mid["depth_bias_m"] == pytest.approx(-1.0) and mid["depth_error_rel"] == pytest.approx(0.04)
    assert mid["orientation_error_deg"] == pytest.approx(180 - np.degrees(0.1)) and mid["orientation_flipped"] == 1
    assert mid["size_error_m"] == pytest.approx({"l": 0.0, "h": 0.1, "w": 0.3})
    assert far_bin["depth_error_m"] is None and far_bin["orientation_flipped"] is None
    every = car_r["all"]  # the Van is another class: not counted
    assert (every["gt"], every["matched"]) == (3, 2)
    assert every["depth_error_m"] == pytest.approx(0.7) and every["depth_bias_m"] == pytest.approx(-0.3)
    assert every["orientation_error_deg"] == pytest.approx(90.0) and every["orientation_flipped"] == 0.5
