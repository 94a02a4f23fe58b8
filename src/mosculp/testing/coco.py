"""PCK of the BlazePose stage against COCO keypoint labels (``../shared/data/images/coco``).

For every labelled person, the detection whose box overlaps the label's most
(IoU >= 0.3) is scored; a person without one scores 0. A keypoint is correct
when it lies within ``alpha`` x the longer side of the labelled box.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mosculp.testing.data import SHARED_DATA

#: The labelled photos and their ``test_coco.json``.
COCO_IMAGES = SHARED_DATA / "images" / "coco"


def _iou(a, b):
    """Intersection over union of two boxes ``(x0, y0, x1, y1)`` px."""
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0, x1 - x0) * max(0, y1 - y0)
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter + 1e-9)


def coco_pck(folder: Path, alpha: float = 0.1) -> list[dict]:
    """Per labelled person: image, box, number of labelled keypoints, correct ones, PCK."""
    from mosculp.keypoints.blazepose import BlazePose, PersonROI
    from mosculp.keypoints.skeleton import COCO17_FROM_BLAZEPOSE
    from mosculp.keypoints.tracker import detect_image
    from mosculp.video import read_image

    labels = json.loads((folder / "test_coco.json").read_text())
    files = {im["id"]: im["file_name"] for im in labels["images"]}
    model = BlazePose()
    images = {i: read_image(folder / f) for i, f in files.items()}
    found = {i: detect_image(images[i], model) for i in files}
    rows = []
    for ann in labels["annotations"]:
        kp = np.array(ann["keypoints"], float).reshape(17, 3)
        vis = kp[:, 2] > 0
        if not vis.any():
            continue
        x, y, w, h = ann["bbox"]
        box = (x, y, x + w, y + h)
        best, best_iou = None, 0.3
        for res in found[ann["image_id"]]:
            lm = res["landmarks"][:33, :2]
            det_box = (lm[:, 0].min(), lm[:, 1].min(), lm[:, 0].max(), lm[:, 1].max())
            iou = _iou(box, det_box)
            if iou > best_iou:
                best, best_iou = res, iou
        def n_correct(res):
            if res is None:
                return 0
            # COCO labels use pixel-index coordinates (centre of pixel i is i); ours are continuous.
            pred = res["landmarks"][list(COCO17_FROM_BLAZEPOSE), :2] - 0.5
            d = np.linalg.norm(pred - kp[:, :2], axis=1)
            return int((d[vis] <= alpha * max(w, h)).sum())

        # The landmark model alone: its ROI from the labelled box (upright, MediaPipe's 1.25 margin).
        img = images[ann["image_id"]]
        roi = PersonROI(x + w / 2, y + h / 2, 1.25 * max(w, h), 0.0)
        oracle = model.landmarks(img, roi)
        oracle = model.landmarks(img, model.roi_from_landmarks(oracle["landmarks"]))
        correct = n_correct(best)
        rows.append(dict(image=files[ann["image_id"]], box=[round(v) for v in box], labelled=int(vis.sum()),
                         correct=correct, pck=correct / vis.sum(), matched=best is not None,
                         pck_label_roi=n_correct(oracle) / vis.sum()))
    return rows
