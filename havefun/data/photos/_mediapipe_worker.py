"""MediaPipe worker: runs inside the MediaPipe environment (:mod:`havefun.data.photos.mediapipe_env`).

A standalone script (it imports nothing from havefun, whose dependencies are not installed there):

    <mediapipe-venv>/bin/python -I _mediapipe_worker.py request.json

``request.json``: ``{"kind": "body" | "hand", "images": [{"path": "in.png", "out": "out.npz"}, ...],
"options": {...}}``. Each input is an upright 8-bit RGB PNG. For each image the worker writes
``out`` (NPZ) and, at the end, ``request.json``'s ``"result"`` file (JSON: per image ``ok`` or the
error text), so that one bad image never stops the others.

NPZ contents, all coordinates normalised to [0, 1] of the input's width / height (MediaPipe's own
convention; ``z`` as MediaPipe reports it):

* body: ``pose_landmarks [33, 4]`` (x, y, z, visibility) or absent when no person was found,
  ``pose_world [33, 4]`` (metres, hip-centred, MediaPipe's axes), ``pose_mask [H, W]`` float32 (the
  pose model's person segmentation), ``selfie_mask [H, W]`` float32 (selfie segmentation, general
  model), ``detections [D, 5]`` (score, xmin, ymin, width, height) of the BlazePose person detector
  (all people, before the landmark model keeps one), ``faces [F, 5]`` the same for the full-range face
  detector.
* hand: ``hand_landmarks [N, 21, 3]`` (x, y, z), ``hand_world [N, 21, 3]``, ``handedness [N]`` (1 =
  MediaPipe's label "Right", 0 = "Left"; MediaPipe assumes a mirrored selfie image, so for an
  ordinary photo "Left" is a right hand), ``hand_scores [N]``, ``selfie_mask [H, W]``.
"""

import json
import os
import sys
import traceback


def _detector_graph():
    """A graph of the BlazePose person detector alone, to count the people in an image."""
    from google.protobuf import text_format
    from mediapipe.framework import calculator_pb2

    return text_format.Parse(
        'input_stream: "image"\n'
        'output_stream: "detections"\n'
        'node { calculator: "PoseDetectionCpu" input_stream: "IMAGE:image" output_stream: "DETECTIONS:detections" }\n',
        calculator_pb2.CalculatorGraphConfig(),
    )


def _boxes(dets):
    import numpy as np

    rows = []
    for d in dets or []:
        b = d.location_data.relative_bounding_box
        rows.append([float(d.score[0]) if d.score else 0.0, b.xmin, b.ymin, b.width, b.height])
    return np.asarray(rows, dtype=np.float32).reshape(-1, 5)


def main(request_path: str) -> int:
    os.environ.setdefault("GLOG_minloglevel", "2")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    import cv2
    import mediapipe as mp
    import numpy as np
    from mediapipe.python.solution_base import SolutionBase

    with open(request_path) as f:
        req = json.load(f)
    kind = req["kind"]
    opt = req.get("options", {})
    det_conf = float(opt.get("min_detection_confidence", 0.5))
    sols = mp.solutions
    selfie = sols.selfie_segmentation.SelfieSegmentation(model_selection=0)
    if kind == "body":
        pose = sols.pose.Pose(static_image_mode=True, model_complexity=1, enable_segmentation=True,
                              min_detection_confidence=det_conf)
        detector = SolutionBase(graph_config=_detector_graph(), outputs=["detections"])
        faces = sols.face_detection.FaceDetection(model_selection=1, min_detection_confidence=det_conf)
    elif kind == "hand":
        hands = sols.hands.Hands(static_image_mode=True, max_num_hands=int(opt.get("max_hands", 4)), model_complexity=1,
                                 min_detection_confidence=det_conf)
    else:
        raise SystemExit(f"_mediapipe_worker: kind must be 'body' or 'hand', got {kind!r}")

    results = []
    for item in req["images"]:
        try:
            bgr = cv2.imread(item["path"], cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"cannot decode {item['path']}")
            rgb = np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            out = {"selfie_mask": selfie.process(rgb).segmentation_mask.astype(np.float32)}
            if kind == "body":
                r = pose.process(rgb)
                if r.pose_landmarks is not None:
                    out["pose_landmarks"] = np.array([[p.x, p.y, p.z, p.visibility] for p in r.pose_landmarks.landmark], np.float32)
                    out["pose_world"] = np.array([[p.x, p.y, p.z, p.visibility] for p in r.pose_world_landmarks.landmark], np.float32)
                if r.segmentation_mask is not None:
                    out["pose_mask"] = r.segmentation_mask.astype(np.float32)
                out["detections"] = _boxes(detector.process({"image": rgb}).detections)
                out["faces"] = _boxes(faces.process(rgb).detections)
            else:
                r = hands.process(rgb)
                lms = r.multi_hand_landmarks or []
                out["hand_landmarks"] = np.array([[[p.x, p.y, p.z] for p in h.landmark] for h in lms], np.float32).reshape(-1, 21, 3)
                wl = r.multi_hand_world_landmarks or []
                out["hand_world"] = np.array([[[p.x, p.y, p.z] for p in h.landmark] for h in wl], np.float32).reshape(-1, 21, 3)
                hd = r.multi_handedness or []
                out["handedness"] = np.array([1.0 if h.classification[0].label == "Right" else 0.0 for h in hd], np.float32)
                out["hand_scores"] = np.array([h.classification[0].score for h in hd], np.float32)
            np.savez(item["out"], **out)
            results.append({"path": item["path"], "ok": True})
        except Exception as e:  # one bad image must not stop the others
            results.append({"path": item["path"], "ok": False, "error": f"{type(e).__name__}: {e}",
                            "traceback": traceback.format_exc(limit=3)})
    with open(req["result"], "w") as f:
        json.dump({"mediapipe": mp.__version__, "images": results}, f)
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python -I _mediapipe_worker.py request.json")
    raise SystemExit(main(sys.argv[1]))
