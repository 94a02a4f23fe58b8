"""The still's sculpture drawn straight from the swept samples instead of the display mesh
(issue 23, point 1: "drawn from the swept samples, or from whatever is fastest and gives the same
pixels"): its cost and how far its pixels are from the display mesh's.

The samples are the growing video's (``RenderConfig.video_tol`` apart, only the parts that moved,
:func:`mosculp.render.outputs._moved_samples` as the video draws them); they are drawn as the
display mesh is (the shadow maps first, a depth prepass, then shading) from the video's camera.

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
    from mosculp.render.gl import Mesh
    from mosculp.render.scene import Scene
    ap = argparse.ArgumentParser()
    ap.add_argument("workdir")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    sc = Scene(a.workdir, RenderConfig())
    t = time.perf_counter()
    display = sc.sculpture_buffers([sc.sculpture_mesh()])
    t_display = time.perf_counter() - t
    sp = O._SweptParts.of(sc)
    t = time.perf_counter()
    samples = list(O._moved_samples(sc, sp, {"x": 0.0}, "x"))
    t_samples = time.perf_counter() - t
    t = time.perf_counter()
    meshes = []
    for i in range(0, len(samples), 64):
        batch = samples[i:i + 64]
        V = np.concatenate([P for _, P, _, _ in batch])
        faces = np.concatenate([f + sp.n_closed * j for j, (_, _, f, _) in enumerate(batch)])
        m = Mesh(V, faces, np.tile(sp.part_v, len(batch)), None, normals=sp.normals(V, [mv for *_, mv in batch]))
        meshes.append((m, m.interleaved()))
    t_meshes = time.perf_counter() - t
    r = sc.renderer
    t = time.perf_counter()
    r.begin(sc.K, sc.wfc, sc.rig, sc.slots, base_colours=sc.base, specular=sc.style.specular, shadows=sc.style.shadows)
    for m, d in meshes:
        r.draw(m, shade=False, data=d)
    r.ctx.finish()
    t_shadow = time.perf_counter() - t
    t = time.perf_counter()
    r._depth_only(meshes)
    r.ctx.finish()
    t_depth = time.perf_counter() - t
    t = time.perf_counter()
    r.ctx.depth_func = "<="
    r.draw(sc.floor_quad(), cast_shadows=False)
    for m, d in meshes:
        r.draw(m, cast_shadows=False, data=d)
    r.ctx.depth_func = "<"
    drawn = r.read()
    t_shade = time.perf_counter() - t
    s0, s1 = np.isfinite(sc.split(display)[0]), np.isfinite(sc.split(drawn)[0])
    both = s0 & s1
    print(f"display mesh: {len(sc.df):,} triangles, one render {t_display:.2f} s")
    print(f"samples: {len(samples)} ({sum(len(m.faces) for m, _ in meshes):,} triangles): densified {t_samples:.2f} s, "
          f"meshes {t_meshes:.2f} s, shadow pass {t_shadow:.2f} s, depth pass {t_depth:.2f} s, shading {t_shade:.2f} s "
          f"(total {t_samples + t_meshes + t_shadow + t_depth + t_shade:.1f} s)")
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
