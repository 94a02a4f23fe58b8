"""Where the still's keyframe people go (issue 21): near their even places in time, at the
frames where the person is least buried in the sculpture.

The sculpture is the union of the body over time, so at every frame it is at least as near
the camera as the person; where another moment's body passed in front (a dancer's arm, a
dribbler leaning into the ball), a keyframe person there is covered, rightly, by depth. Which
frames those are depends on the motion, and a few frames away the same person may stand clear.
So each of the K keyframes may move from its even place (:func:`~mosculp.render.plate.keyframe_times`)
by up to :data:`REACH` of the spacing between them, to the frame whose body shows most in front
of the sculpture (:func:`frame_scores`): the keyframes stay spread over the clip, in order,
and a user sees the person instead of a shell.

A frame's score is the share of its body's pixels the still's time-aware rule would show
against the bodies of every other moment (:func:`shown_shares`), on small depth and part maps
(:data:`SCORE_SIDE` px) from the still's camera: per part, the frames around it in which that
part stays within its tolerance (:func:`~mosculp.render.composite.own_spans`; a part moved by up
to its half-width is still the person's own surface, :func:`~mosculp.render.composite.own_tolerance`)
are its own moment; the nearest body of the other frames where the part seen is outside that
span is the sculpture they swept, and the person shows where it is no more than that part's
tolerance in front of them (:func:`~mosculp.render.composite.tied`).
The scores are kept in ``render/keyframe_scores.npz`` with the key of the inputs they came from.
"""
from __future__ import annotations

import json

import numpy as np

from .plate import keyframe_times

SCORE_SIDE = 320          # px, the longer side of the depth maps the scores come from
MAX_SCORED = 150          # frames scored, spread evenly over the sculpture's span
REACH = 0.35              # of the spacing between even keyframes, how far a keyframe may move
CENTRE_PULL = 0.1         # score given up for a move of the whole reach (ties stay even)
CHUNK = 60                # frames of body vertices made at a time
VERTEX_STRIDE = 16        # every how many body vertices measure how far each part moved


def visible_share(body_depth: np.ndarray, sculpture_depth: np.ndarray, tol: float) -> float:
    """(H, W) m depth of one body (inf off it) and of the sculpture (inf off it), ``tol`` m ->
    share of the body's pixels whose depth is at most ``tol`` behind the sculpture's (1 when
    the body covers no pixel: nothing of it is hidden)."""
    body = np.isfinite(body_depth)
    if not body.any():
        return 1.0
    return float(np.mean(body_depth[body] <= sculpture_depth[body] + tol))


def choose(span: tuple[int, int], k: int, ts: np.ndarray, score: np.ndarray, reach: float = REACH) -> np.ndarray:
    """(<= k,) int fit frames of ``k`` keyframes over ``span`` (inclusive): each even place
    (:func:`~mosculp.render.plate.keyframe_times`) moved to the scored frame ``ts`` (n,) within
    ``reach`` x the spacing of it whose ``score`` (n,) is highest, less :data:`CENTRE_PULL` per
    reach moved (so equal scores keep the even place). With a reach under half the spacing the
    windows do not overlap: the keyframes stay in order and distinct."""
    even = keyframe_times(span, k)
    ts, score = np.asarray(ts, int), np.asarray(score, np.float64)
    if len(even) == 0 or len(ts) == 0:
        return even
    a, b = span
    spacing = (b - a) / (len(even) - 1) if len(even) > 1 else float(b - a)
    w = reach * spacing
    if w < 1:
        return even
    out = []
    for u in even:
        near = np.abs(ts - u) <= w
        if not near.any():
            out.append(int(u))
            continue
        value = score[near] - CENTRE_PULL * np.abs(ts[near] - u) / w
        out.append(int(ts[near][np.argmax(value)]))
    return np.unique(np.asarray(out, int))


def score_key(sc) -> dict:
    """What Scene ``sc``'s frame scores are made from: the fit (size and time of its file), the
    time-aware rule's resolution (:meth:`~mosculp.render.scene.Scene.own_resolution`: the
    sculpture's voxel, known before the sculpture is made), the span, the still's camera and the rule."""
    files = {"body": [sc.wd.body.stat().st_size, sc.wd.body.stat().st_mtime_ns]}
    return {"files": files, "resolution": sc.own_resolution(), "span": list(sc.frames_span), "size": [sc.W, sc.H],
            "K": np.round(sc.K, 6).tolist(), "side": SCORE_SIDE, "most": MAX_SCORED, "rule": "other moments per part, tied"}


def frame_scores(sc) -> tuple[np.ndarray, np.ndarray]:
    """Scene ``sc`` -> ((n,) int fit frames, (n,) share of each frame's body in front of the
    other moments' bodies from the still's camera, :func:`shown_shares`), up to :data:`MAX_SCORED` frames
    spread over the span; read from ``render/keyframe_scores.npz`` when its key matches."""
    path = sc.wd.render_dir / "keyframe_scores.npz"
    key = json.dumps(score_key(sc), sort_keys=True)
    if path.exists():
        try:
            with np.load(path) as f:
                if str(f["key"]) == key:
                    return f["ts"].astype(int), f["score"].astype(np.float64)
        except (OSError, KeyError, ValueError):
            pass
    ts, score = _score(sc)
    sc.wd.render_dir.mkdir(exist_ok=True)
    np.savez(path, ts=ts, score=score, key=np.array(key))
    return ts, score


def shown_shares(depths: np.ndarray, parts: np.ndarray, runs: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """The still's time-aware rule on small maps: (n, H, W) m each scored frame's body depth (inf
    off it), (n, H, W) int the body part seen there (-1: none), (n, P, 2) each frame's own span
    per part (indices into the scored frames, :func:`~mosculp.render.composite.own_spans`), (P,)
    m each part's tolerance -> (n,) share of each frame's body pixels not behind the sculpture of
    the other moments (the nearest of the frames' bodies where the part seen is outside frame
    i's own span for that part) by more than that part's tolerance (:func:`visible_share`, the
    still's ``composite.tied``)."""
    n = len(depths)
    other = np.full(depths.shape, np.inf, np.float32)
    slack = np.zeros(depths.shape, np.float32)              # the tolerance of the part in front
    lo = np.ceil(np.asarray(runs)[..., 0] - 1e-6).astype(int)
    hi = np.floor(np.asarray(runs)[..., 1] + 1e-6).astype(int)
    for p in np.unique(parts[parts >= 0]):
        m = parts == p
        ys, xs = np.nonzero(m.any((0, 2)))[0], np.nonzero(m.any((0, 1)))[0]
        win = (slice(None), slice(ys[0], ys[-1] + 1), slice(xs[0], xs[-1] + 1))   # where the part ever is
        d = np.where(m[win], depths[win], np.inf).astype(np.float32)
        pre = np.minimum.accumulate(d, axis=0)               # pre[i]: min over frames 0..i
        suf = np.minimum.accumulate(d[::-1], axis=0)[::-1]   # suf[i]: min over frames i..n-1
        inf = np.full(d.shape[1:], np.inf, np.float32)
        for i in range(n):
            a, b = lo[i, p], hi[i, p]
            o = np.minimum(pre[a - 1] if a > 0 else inf, suf[b + 1] if b + 1 < n else inf)
            oi, si = other[i][win[1:]], slack[i][win[1:]]
            nearer = o < oi
            oi[nearer], si[nearer] = o[nearer], tol[p]
    return np.array([visible_share(depths[i], other[i] + slack[i], 0.0) for i in range(n)])


def _score(sc) -> tuple[np.ndarray, np.ndarray]:
    from .composite import own_spans, own_tolerance, part_motion
    from .gl import MAX_PARTS, NearestTags, Renderer
    a, b = sc.frames_span
    ts = np.unique(np.linspace(a, b, min(MAX_SCORED, b - a + 1)).round().astype(int))
    s = SCORE_SIDE / max(sc.W, sc.H)
    w, h = max(int(round(sc.W * s)), 8), max(int(round(sc.H * s)), 8)
    K = sc.K.copy()
    K[0] *= w / sc.W
    K[1] *= h / sc.H
    # a small renderer and tagger on the scene's context (its release would end the context: they go with it)
    small = Renderer(w, h, ctx=sc.renderer.ctx, shadow_size=16)
    tagger = NearestTags(w, h, sc.renderer.ctx)
    slots = sc.whole_part_slots()
    faces = sc.whole.faces
    vtags = np.stack([np.zeros(len(slots)), slots], 1).astype(np.float32)
    depths = np.empty((len(ts), h, w), np.float32)
    parts = np.empty((len(ts), h, w), np.int16)
    pts = []
    tol = None
    for c0 in range(0, len(ts), CHUNK):
        V = sc.body_vertices(ts[c0:c0 + CHUNK])
        if tol is None:
            tol = own_tolerance(V[0], slots, MAX_PARTS, sc.own_resolution())
        for i, Vi in enumerate(V):
            depths[c0 + i] = small.depth_map(K, sc.wfc, Vi, faces)
            tagger.begin(K, sc.wfc)
            tagger.draw(Vi, faces, vtags)
            j = tagger.read()[..., 1]
            parts[c0 + i] = np.where(np.isfinite(j), np.rint(np.nan_to_num(j, nan=-1.0)), -1)
        pts.append(V[:, ::VERTEX_STRIDE])
    tagger.release()
    P = np.concatenate(pts)                                   # (n, m, 3)
    sl = slots[::VERTEX_STRIDE]
    runs = np.stack([own_spans(part_motion(P, P[i], sl, MAX_PARTS), i, tol) for i in range(len(P))])
    return ts, shown_shares(depths, parts, runs, tol)
