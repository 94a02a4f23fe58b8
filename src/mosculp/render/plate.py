"""The still's clean background plate and keyframe frames, and their cache in ``render/``.

The plate is the temporal median of up to 40 frames spread over the sculpture's span, each
pixel over the frames where no person covers it (:func:`~mosculp.render.composite.background_plate`).
It and the keyframes' video frames are kept in the work folder with the key they were made
from (the video, the frames, the output size), so a restyled still reads them back instead of
decoding the video again.
"""
from __future__ import annotations

import json

import numpy as np

from .composite import background_plate

PLATE_FRAMES = 40


#: m: a travelling camera's plate takes each pixel from the frames whose camera was within this of
#: the nearest (to the reference camera) that shows it free of the person: the rotation-only warps of
#: frames far apart disagree by their parallax (run_track_panning's ceiling came out doubled)
TRAVEL_PLATE_M = 0.3


def plate_times(span: tuple[int, int]) -> np.ndarray:
    """(k,) int fit frames the plate is made from: up to PLATE_FRAMES spread over ``span`` (inclusive)."""
    a, b = span
    return np.unique(np.linspace(a, b, min(PLATE_FRAMES, b - a + 1)).round().astype(int))


def keyframe_times(span: tuple[int, int], k: int) -> np.ndarray:
    """(<= k,) int fit frames of the still's ``k`` keyframe people, spread over ``span`` (inclusive)."""
    a, b = span
    return np.unique(np.linspace(a, b, k).round().astype(int)) if k > 0 else np.zeros(0, int)


def frames_key(sc, ts) -> dict:
    """What cached frames of Scene ``sc`` at fit frames ``ts`` were made from: video, frames, (W, H)."""
    return {"video": str(sc.track.get("video")), "frames": [int(x) for x in ts], "size": [sc.W, sc.H]}


def plate_key(sc, ts) -> dict:
    """What Scene ``sc``'s plate of fit frames ``ts`` is made from: :func:`frames_key`, and for a
    travelling camera the reach of its nearest views (:data:`TRAVEL_PLATE_M`)."""
    key = frames_key(sc, ts)
    if sc.travelling:
        key["travel_plate_m"] = TRAVEL_PLATE_M
    return key


def cached_plate(wd, key: dict) -> np.ndarray | None:
    """(H, W, 3) uint8 RGB plate from an earlier render of work folder ``wd`` made from ``key``, or None."""
    import cv2
    p, meta = wd.plate_cache
    if p.exists() and meta.exists() and json.loads(meta.read_text()) == key:
        img = cv2.imread(str(p))
        if img is not None:
            return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return None


def make_plate(wd, key: dict, ts, imgs: dict, masks: dict, seen: dict | None = None,
               apart: dict | None = None) -> np.ndarray:
    """Temporal-median plate (H, W, 3) uint8 of frames ``imgs[t]`` and person masks ``masks[t]``
    over fit frames ``ts`` (``seen[t]``: the pixels frame t holds, a panorama's; None: all;
    ``apart[t]``: a travelling camera's distance from the reference camera, m, then each pixel
    from the frames within :data:`TRAVEL_PLATE_M` of the nearest that shows it); written to
    ``wd``'s plate cache with ``key``."""
    import cv2
    plate = background_plate(np.stack([imgs[t] for t in ts]), np.stack([masks[t] for t in ts]),
                             seen=None if seen is None else np.stack([seen[t] for t in ts]),
                             apart=None if apart is None else np.array([apart[t] for t in ts]),
                             reach=TRAVEL_PLATE_M)
    p, meta = wd.plate_cache
    p.parent.mkdir(exist_ok=True)
    cv2.imwrite(str(p), cv2.cvtColor(plate, cv2.COLOR_RGB2BGR))
    meta.write_text(json.dumps(key))
    return plate


def cached_keyframes(wd, key: dict) -> dict[int, np.ndarray] | None:
    """The keyframes' video frames ``{t: (H, W, 3) uint8}`` from an earlier render made from ``key``, or None."""
    p, meta = wd.keyframes_cache
    if p.exists() and meta.exists() and json.loads(meta.read_text()) == key:
        with np.load(p) as z:
            return {int(k): z[k] for k in z.files}
    return None


def cached_frames(wd, key: dict, ts) -> dict[int, np.ndarray]:
    """Those of fit frames ``ts`` that the keyframe cache holds ``{t: (H, W, 3) uint8}``, when it
    is of ``key``'s video and size (whatever its frames); {} otherwise."""
    p, meta = wd.keyframes_cache
    if not (p.exists() and meta.exists()):
        return {}
    kkey = json.loads(meta.read_text())
    if kkey.get("size") != key["size"] or kkey.get("video") != key["video"]:
        return {}
    with np.load(p) as z:
        return {int(k): z[k] for k in z.files if int(k) in ts}


def save_keyframes(wd, key: dict, imgs: dict) -> None:
    """Writes the keyframes' video frames ``{t: (H, W, 3) uint8}`` (those of ``key``'s frames) to the cache."""
    p, meta = wd.keyframes_cache
    np.savez(p, **{str(t): imgs[t] for t in key["frames"]})
    meta.write_text(json.dumps(key))


def plate_and_keyframes(sc, key_ts) -> tuple[np.ndarray, dict, dict]:
    """The still's inputs for Scene ``sc`` and keyframe fit frames ``key_ts``: (plate (H, W, 3)
    uint8, video frames ``{t: (H, W, 3) uint8}``, person masks ``{t: (H, W) bool}``), from the
    cache when it matches, else decoded (and cached)."""
    plate_ts = plate_times(sc.frames_span)
    key = plate_key(sc, plate_ts)
    sc.wd.render_dir.mkdir(exist_ok=True)
    cached = cached_plate(sc.wd, key)
    kkey = frames_key(sc, key_ts)
    imgs = cached_keyframes(sc.wd, kkey) if cached is not None else None
    if imgs is None:
        want = key_ts if cached is not None or maps_apart(sc) else np.union1d(plate_ts, key_ts)
        imgs = dict(sc.frames(want))
        save_keyframes(sc.wd, kkey, imgs)
    masks = {t: sc.mask(t) for t in imgs}
    plate = cached if cached is not None else plate_from_frames(sc, key, plate_ts, imgs, masks)
    return plate, imgs, masks


def maps_apart(sc) -> bool:
    """True when the plate takes the frames by another map than the people (a travelling camera)."""
    return sc.pano is not None and sc.pano.plate_from_frame is not None


def plate_from_frames(sc, key: dict, plate_ts, imgs: dict, masks: dict | None = None) -> np.ndarray:
    """:func:`make_plate` of Scene ``sc``'s plate frames ``plate_ts``: from ``imgs`` and ``masks``
    (the still's frames, when they hold ``plate_ts``) unless the plate takes the frames by its own
    map (:func:`maps_apart`), with each frame's footprint in a panorama."""
    if maps_apart(sc):
        imgs, masks = dict(sc.frames(plate_ts, plate=True)), {t: sc.mask(t, plate=True) for t in plate_ts}
    elif masks is None:
        masks = {t: sc.mask(t) for t in plate_ts}
    seen = None if sc.pano is None else {t: sc.footprint(t, plate=True) for t in plate_ts}
    # the centres are in the reference camera's frame: its own is the origin
    apart = {t: float(np.linalg.norm(sc.fit.frame_centre(t))) for t in plate_ts} if sc.travelling else None
    return make_plate(sc.wd, key, plate_ts, imgs, masks, seen, apart)
