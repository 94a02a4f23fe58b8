"""Checks of the compositing against a known body (the demo clip, clips rendered from mocap)."""
from __future__ import annotations

import numpy as np

from ..workdir import as_workdir


def _share(ok: np.ndarray, where: np.ndarray) -> float:
    """Share of ``where`` pixels that are ``ok`` (nan when there are none)."""
    return float(ok[where].mean()) if where.any() else float("nan")


def truth_person_depth(truth, body, ts, K: np.ndarray, width: int, height: int, renderer=None) -> np.ndarray:
    """The known body's depth (H, W) m, nearest over fit frames ``ts`` (inf off the body).
    ``truth`` is a BodyFit of the true motion; depth is along the optical axis, so the world
    frames of truth and fit need not agree."""
    from ..sculpture.parts import PartSet
    from ..sculpture.sweep import world_vertices
    from .gl import LightRig, Mesh, Renderer
    from .materials import MATERIALS
    whole = PartSet.from_body(body).part("all")
    ts = np.asarray(ts, int)
    V = whole.close(world_vertices(truth, body, truth.pose[ts], truth.translation[ts], whole.vertices))
    r = renderer or Renderer(width, height)
    out = np.full((height, width), np.inf, np.float32)
    rig = LightRig.around(V.reshape(-1, 3).mean(0), 1.0, truth.world_from_camera, ("top",))
    for v in V:
        r.begin(K, truth.world_from_camera, rig, [MATERIALS["plain"]], shadows=False)
        r.draw(Mesh(v, whole.faces, np.zeros(len(v))), cast_shadows=False)
        out = np.minimum(out, r.read().depth)
    if renderer is None:
        r.release()
    return out


def truth_sculpture_depth(truth, body, parts: list[str], span, K: np.ndarray, width: int, height: int,
                          tol: float = 0.02) -> np.ndarray:
    """Depth (H, W) of the sculpture the known motion sweeps (the same parts and span): the
    nearest surface over its densified closed part meshes, accumulated in one depth buffer."""
    from ..sculpture.parts import PartSet
    from ..sculpture.sweep import densify
    from .gl import LightRig, Mesh, Renderer
    from .materials import MATERIALS
    sel = PartSet.from_body(body).part(list(parts))
    sw = densify(truth, body, sel.vertices, span[0], span[1], tol)
    lookup = np.full(int(sel.vertices.max()) + 1, -1)
    lookup[sw.index] = np.arange(len(sw.index))
    P = sel.close(sw.vertices[:, lookup[sel.vertices]])
    r = Renderer(width, height)
    rig = LightRig.around(P.reshape(-1, 3).mean(0), 1.0, truth.world_from_camera, ("top",))
    r.begin(K, truth.world_from_camera, rig, [MATERIALS["plain"]], shadows=False)
    for p in P:
        r.draw(Mesh(p, sel.faces, np.zeros(len(p))), cast_shadows=False)
    d = r.read().depth
    r.release()
    return d


def still_truth_layers(workdir, truth, body) -> tuple:
    """A rendered work folder's still layers (``render/still_layers.npz``) and the known body's
    depths (H, W) m for the same keyframes and the same sculpted parts and span: (layers, true
    person depth, true sculpture depth)."""
    wd = as_workdir(workdir)
    L = np.load(wd.still_layers)
    st = wd.load_json(wd.render_json)
    H, W = L["sculpture_depth"].shape
    sj = wd.load_json(wd.sculpture_json)
    gt = truth_person_depth(truth, body, st["still"]["keyframes"], L["K"], W, H)
    gt_s = truth_sculpture_depth(truth, body, sj["parts"], sj["frames"], L["K"], W, H)
    return L, gt, gt_s


def true_overlap(gt: np.ndarray, gt_s: np.ndarray, margin: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Where the true person and true sculpture (H, W) m both are, apart from ties within
    ``margin`` m, and where the sculpture is truly nearer: two (H, W) bool."""
    with np.errstate(invalid="ignore"):
        both = np.isfinite(gt_s) & np.isfinite(gt) & (np.abs(gt_s - gt) > margin)
    return both, gt_s < gt


def still_depth_order(workdir, truth, body, margin: float = 0.03) -> dict:
    """Front/behind decisions of ``render/still.png`` against the known body: over the pixels where
    both the sculpture and the true person are, the share where "sculpture shown" equals
    "sculpture nearer than the true person"; and how well the still's pixels follow the decision
    (sculpture colour where it is shown, the person's where it is not)."""
    import cv2
    wd = as_workdir(workdir)
    L, gt, gt_s = still_truth_layers(wd, truth, body)
    s_depth = L["sculpture_depth"].astype(np.float32)
    front = L["sculpture_front"] & np.isfinite(s_depth)
    both, true_front = true_overlap(gt, gt_s, margin)          # where the true layers overlap, apart from ties
    still = cv2.cvtColor(cv2.imread(str(wd.output("still"))), cv2.COLOR_BGR2RGB).astype(int)
    ours = np.isfinite(s_depth) & np.isfinite(L["person_depth"].astype(np.float32))
    shown_s = ours & front
    shown_p = ours & ~front
    mp = np.isfinite(L["person_depth"].astype(np.float32)) & np.isfinite(gt)
    near = lambda a, b: np.abs(a - b).max(-1) <= 3       # noqa: E731  (8-bit rounding and PNG)
    pd = L["person_depth"].astype(np.float32)
    own = L["own_moment"].astype(bool) if "own_moment" in L.files else np.zeros_like(ours)
    with np.errstate(invalid="ignore"):                  # our own layers: nearer by more than the margin
        s_nearer = ours & (s_depth < pd - margin) & ~own  # (a person's own moment shows the person)
        p_nearer = ours & (pd < s_depth - margin)
    # where the errors come from: each of our layers swapped for the true one, our overlap only,
    # and the layers' signed depth errors (m; > 0: ours too far)
    with np.errstate(invalid="ignore"):
        ours_both = both & ours
        ms, mpp = both & np.isfinite(s_depth), both & np.isfinite(pd)
        diag = {"agreement_where_ours_overlap": _share(front == true_front, ours_both),
                "ours_overlap_share": _share(ours, both),
                "agreement_with_true_person": _share((s_depth < gt) == true_front, both),
                "agreement_with_true_sculpture": _share((gt_s < pd) == true_front, both),
                "sculpture_depth_bias_m": float(np.median(s_depth[ms] - gt_s[ms])) if ms.any() else float("nan"),
                "person_depth_bias_m": float(np.median(pd[mpp] - gt[mpp])) if mpp.any() else float("nan")}
    return {**diag, "pixels": int(both.sum()), "agreement": float((front[both] == true_front[both]).mean()) if both.any() else 1.0,
            "sculpture_front_true": int((both & true_front).sum()), "person_front_true": int((both & ~true_front).sum()),
            "still_shows_sculpture": _share(near(still, L["sculpture_rgb"].astype(int)), shown_s),
            "still_shows_person": _share(near(still, L["person_rgb"].astype(int)), shown_p),
            "sculpture_nearer_shows_sculpture": _share(near(still, L["sculpture_rgb"].astype(int)), s_nearer),
            "person_nearer_shows_person": _share(near(still, L["person_rgb"].astype(int)), p_nearer),
            "sculpture_nearer_pixels": int(s_nearer.sum()), "person_nearer_pixels": int(p_nearer.sum()),
            "person_depth_error_m": float(np.median(np.abs(pd[mp] - gt[mp]))) if mp.any() else float("nan")}
