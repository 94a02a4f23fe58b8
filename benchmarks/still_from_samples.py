"""The still's sculpture drawn straight from the swept samples instead of the display mesh
(issue 23, point 1: "drawn from the swept samples, or from whatever is fastest and gives the same
pixels"): its cost and how far its pixels are from the display mesh's.

The samples are the growing video's (``RenderConfig.video_tol`` apart, only the parts that moved,
:func:`mosculp.render.outputs._moved_samples` as the video draws them); they are drawn as the
display mesh is (``Scene.sculpture_buffers``: the shadow maps first, a depth prepass, then shading).

    python benchmarks/still_from_samples.py WORKDIR [--out cmp.png]

WORKDIR: a work folder where ``mosculp run`` has made the sculpture. Prints the seconds of each
pass against the display mesh's one render, the pixels each covers and the colour difference on
the pixels both cover; ``--out``: the two sculpture layers side by side (display | samples).
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> int:
    from mosculp.config import RenderConfig
    from mosculp.render import outputs as O
    from mosculp.render.scene import Scene
    ap = argparse.ArgumentParser()
    ap.add_argument("workdir")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    sc = Scene(a.workdir, RenderConfig())
    t = time.perf_counter()
    display = sc.sculpture_buffers([sc.sculpture_mesh()])
    t_display = time.perf_counter() - t
    times: dict = {}
    t = time.perf_counter()
    meshes = list(O.sample_meshes(sc, times))
    t_meshes = time.perf_counter() - t
    t = time.perf_counter()
    drawn = sc.sculpture_buffers(meshes)          # shadow maps, a depth prepass, shading, as the display's
    t_draw = time.perf_counter() - t
    s0, s1 = np.isfinite(sc.split(display)[0]), np.isfinite(sc.split(drawn)[0])
    both = s0 & s1
    print(f"display mesh: {len(sc.df):,} triangles, one render {t_display:.2f} s")
    print(f"samples: {sum(len(m.faces) for m in meshes):,} triangles in {len(meshes)} meshes: densified and "
          f"meshed {t_meshes:.2f} s (densifying {times['video_densify_s']:.2f} s of it), drawn {t_draw:.2f} s "
          f"(total {t_meshes + t_draw:.1f} s)")
    print(f"pixels: display {s0.sum():,}, samples {s1.sum():,}, in one only {(s0 ^ s1).sum():,}; colour on the pixels "
          f"both cover {np.abs(display.rgb - drawn.rgb)[both].mean() * 255:.2f}/255 mean, over the whole frame "
          f"{np.abs(display.rgb * display.alpha[..., None] - drawn.rgb * drawn.alpha[..., None]).mean() * 255:.2f}/255")
    if a.out:
        from mosculp.render.outputs import write_png
        from pathlib import Path
        write_png(Path(a.out), np.concatenate([display.rgb, drawn.rgb], 1))
    sc.renderer.release()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
