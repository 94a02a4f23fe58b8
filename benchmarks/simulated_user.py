"""A simulated user's limb depth corrections (issue 22, point 4), on a work folder whose true
body is known (``mosculp demo``'s folder holds ``demo_truth.npz``; benchmarks/end_to_end.py's
clips hold theirs).

The user: where an arm or a leg is on the wrong side in depth, they flip it. Here that is read
from the truth, per limb chain and frame: the middle joint (elbow, knee) is on the other side
of the root joint (shoulder, hip) in depth from where the true body has it, the truth at least
``--min-depth`` away from the root. The wrong frames form stretches; the user flips the
longest ones first, at most ``--per-100`` corrections per 100 frames (``upper`` segment: the
elbow or knee and what hangs from it). Then ``mosculp fit --depth-corrections`` re-fits (the
track is reused), and the sculpture and the still are made again with the folder's own
settings. Printed, before and after: the wrong joint-frames, the still's front/behind
agreement with the known body (:func:`mosculp.render.evaluate.still_depth_order`), the share of
the keyframe people shown, and the keyframe heads shown (benchmarks/gallery.py's checks).

With ``--moves`` the user drags limbs in depth instead (the web app's depth slider,
:func:`moves_from_still`): they look at the still for the stretch of frames whose sculpture is
most visibly on the wrong side (:func:`wrong_stretch`) and drag the limbs that are off there.

    python benchmarks/simulated_user.py WORKDIR [--out DIR] [--per-100 3] [--min-depth 0.05] [--moves]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))


def joints(fit, body) -> np.ndarray:
    """(T, 23, 3) camera-frame COCO-23 keypoints (m) of a BodyFit, from its pose and shape."""
    with torch.no_grad():
        kp = body.forward(torch.as_tensor(fit.pose, dtype=body.dtype),
                          torch.as_tensor(fit.phenotype[None], dtype=body.dtype).expand(len(fit.pose), -1)).keypoints
    return kp.numpy().astype(np.float64) + fit.translation[:, None]


def wrong_frames(X: np.ndarray, G: np.ndarray, chain: str, min_depth: float) -> np.ndarray:
    """(T, 23, 3) fitted and true keypoints (m, the same camera) -> (T,) bool: the chain's middle
    joint is on the other side of its root in depth from the truth, which is ``min_depth`` m or
    more from the root."""
    from mosculp.body.limbdepth import chain_index
    r, m, _ = chain_index(chain)
    fit_rel, true_rel = X[:, m, 2] - X[:, r, 2], G[:, m, 2] - G[:, r, 2]
    return (np.abs(true_rel) >= min_depth) & (np.sign(fit_rel) != np.sign(true_rel))


def stretches(wrong: np.ndarray) -> list[tuple[int, int]]:
    """(T,) bool -> the runs of True as (first, last) indices, inclusive."""
    d = np.diff(np.r_[0, wrong.astype(np.int8), 0])
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1))


def corrections_from_truth(X, G, start: int, per_100: float, min_depth: float) -> list[dict]:
    """The user's corrections (``--depth-corrections`` JSON entries, video frames): the longest
    wrong stretches over all chains, at most ``per_100`` per 100 frames."""
    from mosculp.body.limbdepth import CHAINS
    found = []
    for c in CHAINS:
        for a, b in stretches(wrong_frames(X, G, c, min_depth)):
            found.append((b - a + 1, c, int(a), int(b)))
    found.sort(reverse=True)
    most = int(np.floor(per_100 * len(X) / 100))
    return [{"limb": c, "frames": [a + start, b + start], "segment": "upper"} for _, c, a, b in found[:most]]


def wrong_stretch(wd, truth, body, pad: int = 2) -> tuple[int, int, int] | None:
    """Where the still is most visibly wrong, as a user looking at it against the truth sees it:
    the pixels whose front/behind decision disagrees with the known body's, their sculpture
    samples' times (fit frames), and the run of frames around the most common time where each
    frame holds at least a tenth of its count, grown by ``pad`` -> (first, last, wrong pixels), or
    None when nothing is wrong."""
    from mosculp.render.evaluate import still_truth_layers, true_overlap
    L, gt, gt_s = still_truth_layers(wd, truth, body)
    both, true_front = true_overlap(gt, gt_s)
    front = L["sculpture_front"] & np.isfinite(L["sculpture_depth"].astype(np.float32))
    t = L["sample_time"][both & (front != true_front)]
    t = np.rint(t[np.isfinite(t)]).astype(int)
    if len(t) == 0:
        return None
    count = np.bincount(t)
    peak = int(np.argmax(count))
    enough = count >= 0.1 * count[peak]
    a = peak
    while a > 0 and enough[a - 1]:
        a -= 1
    b = peak
    while b + 1 < len(count) and enough[b + 1]:
        b += 1
    return max(a - pad, 0), b + pad, int(len(t))


def moves_from_still(wd, truth, body, X, G, start: int, per_100: float, min_error: float,
                     most_m: float = 0.30) -> list[dict]:
    """The user's depth moves (the web app's depth slider; ``move_m`` entries, video frames): over
    the stretch where the still is most visibly wrong (:func:`wrong_stretch`), the limbs whose
    elbow or knee and hand or foot are farthest in depth (relative to the shoulder or hip) from
    the truth, by ``min_error`` m or more, are each dragged (``upper``: the joint and what hangs
    from it) by their median error there, rounded to the cm and within the slider's ``most_m``;
    at most ``per_100`` per 100 frames."""
    from mosculp.body.limbdepth import CHAINS, chain_index
    st = wrong_stretch(wd, truth, body)
    if st is None:
        return []
    a, b, _ = st
    b = min(b, len(X) - 1)
    found = []
    for c in CHAINS:
        r, m, e = chain_index(c)
        err = ((G[a:b + 1, [m, e], 2] - G[a:b + 1, [r], 2]) - (X[a:b + 1, [m, e], 2] - X[a:b + 1, [r], 2])).mean(1)
        move = float(np.clip(np.round(np.median(err), 2), -most_m, most_m))
        if abs(move) >= min_error:
            found.append((abs(move), c, move))
    found.sort(reverse=True)
    most = int(np.floor(per_100 * len(X) / 100))
    return [{"limb": c, "frames": [a + start, b + start], "segment": "upper", "move_m": mv}
            for _, c, mv in found[:most]]


def still_figures(wd, truth, body) -> dict:
    """The still's front/behind agreement with the known body, people shown, heads shown."""
    from gallery import head_visibility, keyframe_visibility
    from mosculp.render.evaluate import still_depth_order
    L = dict(np.load(wd.still_layers))
    kf = wd.load_json(wd.render_json)["still"]["keyframes"]
    fit = wd.load_body()
    heads = head_visibility(L, fit.keypoints3d, kf)
    return {"front_behind": still_depth_order(wd, truth, body)["agreement"], "people_shown": keyframe_visibility(L),
            "heads_shown": int((heads > 0.5).sum()), "keyframes": len(kf)}


def main() -> int:
    from mosculp.body.fit import BodyFit
    from mosculp.body.limbdepth import CHAINS
    from mosculp.body.model import Body
    from mosculp.config import RenderConfig, SculptConfig
    from mosculp.stages import render as render_stage
    from mosculp.stages import sculpt as sculpt_stage
    from mosculp.workdir import WorkDir
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("workdir", type=Path, help="a rendered work folder with demo_truth.npz")
    ap.add_argument("--out", type=Path, default=None, help="where the corrected copy goes (default WORKDIR_corrected)")
    ap.add_argument("--per-100", type=float, default=3.0, help="most corrections per 100 frames")
    ap.add_argument("--min-depth", type=float, default=0.05, help="m: the truth's least depth from the root that counts")
    ap.add_argument("--moves", action="store_true", help="the user drags limbs in depth (the web app's depth slider) "
                    "instead of flipping them: over the stretch where the still is most visibly wrong, the limbs off by "
                    "--min-depth m or more, by their median error")
    a = ap.parse_args()
    src = WorkDir(a.workdir)
    if not (a.workdir / "demo_truth.npz").exists() or not src.render_json.exists():
        print(f"simulated_user: {a.workdir} needs demo_truth.npz and a rendered still", file=sys.stderr)
        return 2
    body = Body()
    truth = BodyFit.load(a.workdir / "demo_truth.npz")
    fit = src.load_body()
    T = min(fit.num_frames, truth.num_frames)
    X, G = joints(fit, body)[:T], joints(truth, body)[:T]
    corr = (moves_from_still(src, truth, body, X, G, fit.start, a.per_100, a.min_depth) if a.moves
            else corrections_from_truth(X, G, fit.start, a.per_100, a.min_depth))
    before_wrong = {c: int(wrong_frames(X, G, c, a.min_depth).sum()) for c in CHAINS}
    out = a.out or a.workdir.with_name(a.workdir.name + "_corrected")
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(a.workdir, out, ignore=shutil.ignore_patterns("sculpture", "render"))
    (out / "depth_corrections.json").write_text(json.dumps(corr, indent=1))
    subprocess.run([sys.executable, "-m", "mosculp.cli", "fit", str(out), "--depth-corrections",
                    str(out / "depth_corrections.json"), "-q"], check=True)
    wd = WorkDir(out)
    sc = json.loads(src.sculpture_json.read_text())["config"]
    sculpt_stage.run(wd, SculptConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in sc.items()}), body=body)
    rc = json.loads(src.render_json.read_text())["config"]
    rc = {k: tuple(v) if isinstance(v, list) else v for k, v in rc.items()}
    render_stage.run(wd, dataclasses.replace(RenderConfig(**rc), outputs=("still",)), body=body)
    X2 = joints(wd.load_body(), body)[:T]
    after_wrong = {c: int(wrong_frames(X2, G, c, a.min_depth).sum()) for c in CHAINS}
    b, f = still_figures(src, truth, body), still_figures(wd, truth, body)
    print(f"{a.workdir.name}: {T} frames, {len(corr)} corrections ({len(corr) * 100 / T:.1f} per 100 frames):")
    for c in corr:
        move = f", moved {c['move_m']:+.2f} m" if "move_m" in c else ""
        print(f"  {c['limb']} frames {c['frames'][0]}-{c['frames'][1]} ({c['segment']}{move})")
    print("wrong-side joint-frames per chain, before -> after: "
          + ", ".join(f"{c} {before_wrong[c]} -> {after_wrong[c]}" for c in CHAINS))
    print(f"{'':14}{'front/behind':>14}{'people shown':>14}{'heads shown':>13}")
    for name, r in (("before", b), ("corrected", f)):
        print(f"{name:14}{r['front_behind']:14.3f}{r['people_shown']:14.3f}{r['heads_shown']:>9d} of {r['keyframes']}")
    print(f"corrected folder: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
