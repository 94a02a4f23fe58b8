"""Speed of the 3D fit (issue 3): 300 frames, both stages, on this machine's CPU,
against a straightforward per-frame baseline timed in the same run.

Input: the tracked keypoints of ../shared/data/clips/dance_studio.mp4 (300
frames, 1920x1080; tracked first into a temporary folder unless --workdir holds
a keypoints.npz).

- ours: `fit_body` (stage 1 batched over all frames with the pre-contracted
  keypoints, then stage 2 over all frames jointly).
- baseline: every frame fitted on its own (batch of 1, or 2 when the flip
  heuristic tries both directions), skinning all 13,718 vertices with Anny's
  forward and regressing the keypoints from them at every step, as SMPLify
  does, with the same loss, solver and stage-1 iterations. It is timed on
  --baseline-frames frames spread over the clip and scaled to 300 frames.

- small video (issue 21): the first --small-frames frames of the same track scaled to
  356x200 (a small person in a small video), fitted with ``flip_px`` in px at the 1469 px
  reference diagonal (now) and in raw px (before: every frame "ambiguous", fitted twice in
  stage 1), same run: bodies fitted in stage 1, evaluations, seconds and the ratio.

    python benchmarks/fit_speed.py [--workdir DIR] [--baseline-frames 12] [--small-frames 94]
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
import torch

from mosculp.body.fit import FitConfig, fit_body
from mosculp.body.model import Body, PoseOut, quiet_stdout
from mosculp.keypoints.temporal import Track
from mosculp.testing.data import clip_workdir


class FullMeshBody(Body):
    """The same body, but keypoints from the full skinned mesh (Anny's forward + regressor)."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        import anny
        self.kr = anny.KeypointsRegressor.coco(self.m)

    def forward(self, pose, phenotype):
        with quiet_stdout():
            out = self.m(pose_parameters=self.deltas(pose), phenotype_kwargs=phenotype)
        return PoseOut(self.kr(out), out["bone_poses"][..., :3, 3])          # stage 1 needs no transforms


def subset(trk: Track, t: int) -> Track:
    s = slice(t, t + 1)
    return Track(trk.keypoints[s], trk.confidence[s], trk.present[s], trk.interpolated[s], trk.swapped[s],
                 trk.sigma_px, trk.image_size, trk.fps, trk.start + t)


def small_video(trk: Track, frames: int, width: int = 356, height: int = 200) -> Track:
    """The first ``frames`` frames of a track as if filmed at ``width`` x ``height`` (px scaled)."""
    k = width / trk.image_size[0]
    s = slice(0, frames)
    return Track(trk.keypoints[s] * k, trk.confidence[s], trk.present[s], trk.interpolated[s], trk.swapped[s],
                 trk.sigma_px, (width, height), trk.fps, trk.start)


def small_video_line(trk: Track, frames: int, body: Body) -> None:
    """Issue 21's small-video fit, now and with the old raw-px flip threshold, timed in this run."""
    small = small_video(trk, frames)
    old_px = FitConfig().flip_px * 1469.0 / math.hypot(*small.image_size)     # the old rule, in today's units
    res = {}
    for name, cfg in (("now", FitConfig()), ("raw px (before)", FitConfig(flip_px=old_px))):
        t = time.perf_counter()
        f = fit_body(small, cfg, body=body)
        s1 = f.stats["stage1"]
        res[name] = time.perf_counter() - t
        print(f"small video {small.image_size[0]}x{small.image_size[1]}, {frames} frames, flip threshold {name}: "
              f"{res[name]:.1f} s (stage 1 {s1['seconds']:.1f} s, {s1['bodies']} bodies, {s1['ambiguous_frames']} "
              f"ambiguous, {s1['turned_around']} turned around)")
    print(f"small video ratio before / now: {res['raw px (before)'] / res['now']:.2f}x")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--baseline-frames", type=int, default=12)
    ap.add_argument("--small-frames", type=int, default=94, help="frames of the 356x200 fit (0: skip)")
    args = ap.parse_args()
    wd = clip_workdir(args.workdir, "keypoints.npz", ("track",), prefix="fit_speed_")
    if wd is None:
        return 0
    trk = Track.load(wd / "keypoints.npz")
    print(f"input: {wd}/keypoints.npz, {trk.num_frames} frames {trk.image_size[0]}x{trk.image_size[1]}; "
          f"torch threads {torch.get_num_threads()}")
    cfg = FitConfig()
    body = Body()
    fit_body(subset(trk, 0), FitConfig(stage1_iters=2, stage2=False), body=body)     # warm-up
    t = time.perf_counter()
    fit = fit_body(trk, cfg, body=body)
    ours = time.perf_counter() - t
    s1, s2 = fit.stats["stage1"], fit.stats["stage2"]
    print(f"ours: {ours:.1f} s for {trk.num_frames} frames ({trk.num_frames / ours:.1f} frames/s): "
          f"stage 1 {s1['seconds']:.1f} s ({s1['iterations']} iterations, {s1['evaluations']} evaluations of "
          f"{trk.num_frames + s1['ambiguous_frames']} bodies), stage 2 {s2['seconds']:.1f} s "
          f"({s2['iterations']} iterations, final loss {s2['final_loss']:.0f} from {s2['initial_loss']:.0f})")

    if args.small_frames:
        small_video_line(trk, min(args.small_frames, trk.num_frames), body)

    full = FullMeshBody()
    frames = np.linspace(0, trk.num_frames - 1, args.baseline_frames).round().astype(int)
    bcfg = FitConfig(stage2=False)
    t = time.perf_counter()
    for f in frames:
        fit_body(subset(trk, int(f)), bcfg, body=full)
    per = (time.perf_counter() - t) / len(frames)
    base = per * trk.num_frames
    print(f"baseline (per frame, full-mesh skinning every step, stage 1 only): {per:.2f} s/frame over "
          f"{len(frames)} frames -> {base:.0f} s for {trk.num_frames} frames")
    print(f"ratio baseline / ours: {base / ours:.1f}x (target >= 10x); ours {ours:.1f} s (target < 60 s): "
          f"{'PASS' if base / ours >= 10 and ours < 60 else 'FAIL'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
