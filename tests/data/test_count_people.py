"""The people count of a body photo (havefun.data.photos.count_people) on synthetic detections: a face
inside the person's box, or a small one far from the body, is not a second person."""

import numpy as np

from havefun.data.photos import count_people

W, H = 600, 800


def _person(x0=0.35, x1=0.65, y0=0.12, y1=0.95, ear=0.08):
    """33 pose landmarks of one standing person (normalised; x 210-390 px, y 96-760 px), all visible;
    ears (7, 8) ``ear`` apart (0.08: 48 px, the person's box is padded by that)."""
    lm = np.zeros((33, 4), np.float32)
    rng = np.random.default_rng(0)
    lm[:, 0] = rng.uniform(x0, x1, 33)
    lm[:, 1] = rng.uniform(y0 + 0.05, y1, 33)
    lm[0] = (0.5 * (x0 + x1), y0, 0, 1)  # nose at the top of the landmarks
    lm[7, :2] = (0.5 * (x0 + x1) + ear / 2, y0)
    lm[8, :2] = (0.5 * (x0 + x1) - ear / 2, y0)
    lm[:, 3] = 1.0
    return lm


def _face(cx, cy, w, score=0.9):
    """A face row: score, xmin, ymin, width, height (normalised; square in pixels)."""
    h = w * W / H
    return [score, cx - w / 2, cy - h / 2, w, h]


NONE = np.zeros((0, 5), np.float32)
ONE_DET = np.array([[0.9, 0.3, 0.1, 0.4, 0.8]], np.float32)


def test_own_face_and_faces_inside_the_box_are_one_person():
    lm = _person()
    own = _face(0.5, 0.10, 0.08)  # the head, a bit above the landmarks (inside the padded box)
    twice = _face(0.505, 0.105, 0.07)  # a second detection of the same face
    shirt = _face(0.5, 0.45, 0.07)  # a face printed on the shirt
    faces = np.array([own, twice, shirt], np.float32)
    assert count_people(lm, ONE_DET, faces, W, H) == (1, 1, 0)
    assert count_people(lm, NONE, faces, W, H) == (1, 0, 0)


def test_a_second_person_of_similar_size_counts():
    lm = _person()
    faces = np.array([_face(0.5, 0.10, 0.08), _face(0.9, 0.15, 0.07)], np.float32)
    assert count_people(lm, ONE_DET, faces, W, H) == (2, 1, 1)


def test_a_small_face_far_from_the_body_does_not_count_but_a_small_one_close_by_does():
    lm = _person()
    own = _face(0.5, 0.10, 0.08)
    poster = _face(0.95, 0.5, 0.02)  # a quarter of the person's face width, far to the right
    assert count_people(lm, ONE_DET, np.array([own, poster], np.float32), W, H) == (1, 1, 0)
    child = _face(0.76, 0.55, 0.03)  # small, but right next to the body (18 px outside the box)
    assert count_people(lm, ONE_DET, np.array([own, child], np.float32), W, H) == (2, 1, 1)


def test_without_the_own_face_the_ears_give_the_scale():
    lm = _person()  # e.g. seen from the back: no own face; ears 48 px apart
    far_small = _face(0.95, 0.8, 0.02)  # 12 px wide, far away: not a person
    far_big = _face(0.95, 0.3, 0.07)  # 42 px wide: a person
    assert count_people(lm, NONE, np.array([far_small], np.float32), W, H) == (1, 0, 0)
    assert count_people(lm, NONE, np.array([far_small, far_big], np.float32), W, H) == (2, 0, 1)
    lm[[7, 8], 3] = 0.0  # ears hidden too: the scale is 12 % of the landmarks' height (80 px)
    assert count_people(lm, NONE, np.array([far_small, far_big], np.float32), W, H) == (2, 0, 1)


def test_low_scores_and_the_person_detector():
    lm = _person()
    faces = np.array([_face(0.5, 0.10, 0.08), _face(0.9, 0.15, 0.07, score=0.2)], np.float32)
    assert count_people(lm, ONE_DET, faces, W, H, conf=0.5) == (1, 1, 0)  # the weak face is ignored
    two_dets = np.array([[0.9, 0.3, 0.1, 0.4, 0.8], [0.8, 0.7, 0.1, 0.2, 0.8]], np.float32)
    assert count_people(lm, two_dets, NONE, W, H)[0] == 2  # the person detector's count still counts
    assert count_people(lm, NONE, NONE, W, H) == (1, 0, 0)
