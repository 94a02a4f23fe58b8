"""PCK@0.1 of the BlazePose stage against COCO keypoint labels.

    python benchmarks/coco_pck.py [--images ../shared/data/images/coco]

For every labelled person, the detection whose box overlaps the label's most
(IoU >= 0.3) is scored; a person without one scores 0. A keypoint is correct
when it lies within 0.1 x the longer side of the labelled box.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from mosculp.testing.coco import COCO_IMAGES, coco_pck


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=Path, default=COCO_IMAGES)
    args = ap.parse_args()
    rows = coco_pck(args.images)
    print(f"{'image':<18} {'box (x0 y0 x1 y1)':<22} {'labelled':>8} {'correct':>7} {'PCK@0.1':>8} {'ROI from label':>14}")
    for r in rows:
        print(f"{r['image']:<18} {str(r['box']):<22} {r['labelled']:>8} {r['correct']:>7} {r['pck']:>8.2f} {r['pck_label_roi']:>14.2f}"
              + ("" if r["matched"] else "  (no detection)"))
    tot = sum(r["labelled"] for r in rows)
    print(f"all {len(rows)} people: PCK@0.1 = {sum(r['correct'] for r in rows) / tot:.3f} over {tot} keypoints "
          f"(detector + landmarks); landmarks from the labelled box: "
          f"{sum(r['pck_label_roi'] * r['labelled'] for r in rows) / tot:.3f}")


if __name__ == "__main__":
    main()
