"""BlazePose person detector and landmark model (full or heavy), run with ai-edge-litert.

The detector and the full landmark model are two ``.tflite`` files of the
``mediapipe==0.10.14`` wheel: ``install.sh`` downloads the wheel and reads them out of its
archive into ``models/`` beside this module (``python -m mosculp.keypoints.blazepose WHEEL``).
The heavy landmark model (same inputs and outputs, about 2.5x the time per crop) comes from
npm's ``@mediapipe/pose`` (Apache-2.0), installed into ``web/node_modules`` like three.js and
copied from there (``python -m mosculp.keypoints.blazepose --heavy FILE``). Sizes and SHA-256
are checked at install and again when loaded. mediapipe itself is never installed or
imported, and nothing is downloaded at run time.

The pipeline follows MediaPipe's pose graph: the
detector finds the person on the first frame (and whenever tracking is lost),
its two alignment keypoints give a rotated square ROI, the landmark model runs
on that crop, and the next frame's ROI comes from the current landmarks.
"""
from __future__ import annotations

import hashlib
import math
import os
import sys
import zipfile
from dataclasses import dataclass

import numpy as np

from ..config import DetectorConfig
from ..errors import SetupError
from .detections import CROP_SIZE
from .skeleton import NUM_JOINTS

DETECTOR_SIZE = 224
MEDIAPIPE = "mediapipe==0.10.14"
# name: (file, its path in the mediapipe wheel, bytes, SHA-256); the same in every platform's wheel
MODELS = {
    "detector": ("pose_detection.tflite", "mediapipe/modules/pose_detection/pose_detection.tflite", 2959046,
                 "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c"),
    "landmarks": ("pose_landmark_full.tflite", "mediapipe/modules/pose_landmark/pose_landmark_full.tflite", 6440512,
                  "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f"),
}
#: the heavy landmark model, from npm's @mediapipe/pose (its path in web/node_modules)
NPM_POSE = "@mediapipe/pose@0.5.1675469404"
HEAVY = ("pose_landmark_heavy.tflite", "@mediapipe/pose/pose_landmark_heavy.tflite", 27709200,
         "59e42d71bcd44cbdbabc419f0ff76686595fd265419566bd4009ef703ea8e1fe")
#: landmark model of each ``--detector`` choice
LANDMARK_MODEL = {"full": "landmarks", "heavy": "landmarks_heavy"}
# where the models live (package data); tests point it elsewhere
MODELS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "models")
_checked: set[str] = set()  # model files whose size and hash matched, in this process


def _sha256(f) -> str:
    h = hashlib.sha256()
    for block in iter(lambda: f.read(1 << 20), b""):
        h.update(block)
    return h.hexdigest()


def model_path(name: str) -> str:
    """Path of a BlazePose model (``detector`` or ``landmarks``) in :data:`MODELS_DIR`.

    Its size and SHA-256 are checked once per process; a missing or different file
    raises a one-line :class:`SetupError` naming the fix.
    """
    file, _, size, sha = HEAVY if name == "landmarks_heavy" else MODELS[name]
    path = os.path.join(MODELS_DIR, file)
    if path in _checked:
        return path
    if not os.path.isfile(path):
        hint = " (the heavy model comes from npm: install.sh needs npm)" if name == "landmarks_heavy" else ""
        raise SetupError(f"the BlazePose {name} model {path} is missing: run `bash install.sh`{hint}")
    got = os.path.getsize(path)
    if got != size:
        what = f"{got} bytes, expected {size}"
    else:
        with open(path, "rb") as f:
            got_sha = _sha256(f)
        what = None if got_sha == sha else f"SHA-256 {got_sha[:12]}..., expected {sha[:12]}..."
    if what:
        raise SetupError(f"the BlazePose {name} model {path} is not the expected file ({what}): run `bash install.sh`")
    _checked.add(path)
    return path


def install_models(wheel: str) -> str:
    """Read the models out of a downloaded ``mediapipe==0.10.14`` wheel into :data:`MODELS_DIR`.

    Each file's size and SHA-256 are checked before it replaces the one there.
    Returns :data:`MODELS_DIR`.
    """
    os.makedirs(MODELS_DIR, exist_ok=True)
    try:
        archive = zipfile.ZipFile(wheel)
    except (OSError, zipfile.BadZipFile) as e:
        raise SetupError(f"cannot read the {MEDIAPIPE} wheel {wheel} ({e}): run `bash install.sh` again") from e
    with archive:
        for name, (file, member, size, sha) in MODELS.items():
            try:
                with archive.open(member) as f:
                    got_sha = _sha256(f)
                got = archive.getinfo(member).file_size
            except KeyError:
                raise SetupError(f"{wheel} has no {member}: is it the {MEDIAPIPE} wheel?") from None
            if got != size or got_sha != sha:
                raise SetupError(f"{member} in {wheel} is not the expected BlazePose {name} model "
                                 f"({got} bytes, SHA-256 {got_sha[:12]}...)")
            path = os.path.join(MODELS_DIR, file)
            tmp = f"{path}.{os.getpid()}.tmp"
            try:
                with archive.open(member) as src, open(tmp, "wb") as dst:
                    for block in iter(lambda: src.read(1 << 20), b""):
                        dst.write(block)
                os.replace(tmp, path)
            finally:
                if os.path.exists(tmp):
                    os.remove(tmp)
            _checked.discard(path)
            model_path(name)  # what landed on disk is what was checked
    return MODELS_DIR


def install_heavy(source: str) -> str:
    """Copy the heavy landmark model from ``source`` (npm's ``@mediapipe/pose`` file) into
    :data:`MODELS_DIR`, its size and SHA-256 checked first. Returns :data:`MODELS_DIR`."""
    file, _, size, sha = HEAVY
    try:
        with open(source, "rb") as f:
            got_sha = _sha256(f)
        got = os.path.getsize(source)
    except OSError as e:
        raise SetupError(f"cannot read the heavy BlazePose model {source} ({e}): run `bash install.sh` again") from e
    if got != size or got_sha != sha:
        raise SetupError(f"{source} is not the expected heavy BlazePose model ({got} bytes, SHA-256 {got_sha[:12]}...)")
    os.makedirs(MODELS_DIR, exist_ok=True)
    path = os.path.join(MODELS_DIR, file)
    tmp = f"{path}.{os.getpid()}.tmp"
    import shutil
    try:
        shutil.copyfile(source, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    _checked.discard(path)
    model_path("landmarks_heavy")
    return MODELS_DIR


def _interpreter(name: str, num_threads: int):
    from ai_edge_litert.interpreter import Interpreter

    path = model_path(name)
    # LiteRT prints an INFO line on stderr (fd 2, from C++) when it makes its
    # CPU delegate; users should see only mosculp's own messages there.
    saved = os.dup(2)
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
        os.close(devnull)
        it = Interpreter(model_path=path, num_threads=num_threads)
        it.allocate_tensors()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return it


def ssd_anchors() -> np.ndarray:
    """``(2254, 2)`` anchor centres (x, y in [0, 1]) of the pose detector (fixed anchor size)."""
    strides = (8, 16, 32, 32, 32)
    centres = []
    layer = 0
    while layer < len(strides):
        last = layer
        per_loc = 0
        while last < len(strides) and strides[last] == strides[layer]:
            per_loc += 2  # aspect ratio 1.0 + the interpolated scale
            last += 1
        n = math.ceil(DETECTOR_SIZE / strides[layer])
        ys, xs = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        c = np.stack([xs, ys], -1).reshape(-1, 1, 2).repeat(per_loc, axis=1).reshape(-1, 2)
        centres.append(c)
        layer = last
    return np.concatenate(centres).astype(np.float32)


@dataclass
class PersonROI:
    """A rotated square in the image: centre (px), side (px), rotation (radians)."""

    cx: float
    cy: float
    size: float
    rotation: float
    score: float = 1.0

    def crop_to_image(self, crop: int = CROP_SIZE) -> np.ndarray:
        """``(2, 3)`` affine: continuous crop coordinates (0..crop) to image px."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        k = self.size / crop
        a = np.array([[c * k, -s * k], [s * k, c * k]])
        t = np.array([self.cx, self.cy]) - a @ np.array([crop / 2, crop / 2])
        return np.concatenate([a, t[:, None]], 1)


def roi_from_alignment(p0: np.ndarray, p1: np.ndarray, scale: float, score: float = 1.0) -> PersonROI:
    """MediaPipe's alignment-points ROI: centre ``p0``, radius ``|p1 - p0|``, up along ``p1 - p0``."""
    d = p1 - p0
    rotation = math.pi / 2 - math.atan2(-d[1], d[0])
    rotation = (rotation + math.pi) % (2 * math.pi) - math.pi
    return PersonROI(float(p0[0]), float(p0[1]), float(2 * np.hypot(*d) * scale), rotation, score)


def detector_to_image(width: int, height: int, turn: float = 0.0,
                      window: tuple[float, float, float] | None = None) -> np.ndarray:
    """``(2, 3)`` affine from the detector's input (0..224, continuous) to image px: the frame
    letterboxed (aspect kept, padded evenly) into the square input and turned so that the
    image direction ``turn`` degrees clockwise from up (image y points down) is the input's up.

    The square is the frame's longest side about its centre, so a quarter turn keeps the whole
    frame inside it. ``window`` ``(cx, cy, side)`` px: that square of the frame instead (a zoom,
    for people too small for the detector in the whole frame; outside the frame is black)."""
    cx, cy, side = window if window is not None else (width / 2, height / 2, max(width, height))
    k = side / DETECTOR_SIZE
    c, s = math.cos(math.radians(turn)), math.sin(math.radians(turn))
    a = k * np.array([[c, -s], [s, c]])
    t = np.array([cx, cy], np.float64) - a @ np.array([DETECTOR_SIZE / 2, DETECTOR_SIZE / 2])
    return np.concatenate([a, t[:, None]], 1)


def warp(image: np.ndarray, to_image: np.ndarray, size: int) -> np.ndarray:
    """Sample ``image`` on a ``size x size`` grid whose continuous coords map to the image by ``to_image``."""
    import cv2

    # cv2 works on pixel indices (centres at integers); ours are continuous (centres at +0.5).
    m = to_image.copy()
    m[:, 2] += to_image[:, :2].sum(1) * 0.5 - 0.5
    return cv2.warpAffine(image, m, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80, 80)))


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    x0 = np.maximum(box[0], boxes[:, 0]); y0 = np.maximum(box[1], boxes[:, 1])
    x1 = np.minimum(box[2], boxes[:, 2]); y1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
    return inter / np.maximum(area(box) + area(boxes) - inter, 1e-9)


@dataclass
class PersonDetection:
    """One person found by the detector: box ``(x0, y0, x1, y1)`` and 4 keypoints ``(4, 2)``, image px."""

    box: np.ndarray
    keypoints: np.ndarray
    score: float

    @property
    def area(self) -> float:
        """Square px of the body circle the alignment keypoints give (hips to the radius point).

        The detector's box is of little use for size: it barely changes with the person's size.
        """
        return float(np.pi * np.sum((self.keypoints[1] - self.keypoints[0]) ** 2))


class BlazePose:
    """The two BlazePose models and MediaPipe's ROI tracking, frame by frame."""

    def __init__(self, config: DetectorConfig | None = None):
        self.config = config or DetectorConfig()
        self._det = _interpreter("detector", self.config.num_threads)
        self._lmk = _interpreter(LANDMARK_MODEL[self.config.model], self.config.num_threads)
        self._anchors = ssd_anchors()
        self._det_in = self._det.get_input_details()[0]["index"]
        self._det_out = {d["name"]: d["index"] for d in self._det.get_output_details()}
        self._lmk_in = self._lmk.get_input_details()[0]["index"]
        self._lmk_out = {d["name"]: d["index"] for d in self._lmk.get_output_details()}

    # -- person detector ------------------------------------------------------
    def detect_people(self, image: np.ndarray, turn: float = 0.0,
                      window: tuple[float, float, float] | None = None) -> list[PersonDetection]:
        """All people in an RGB frame ``(H, W, 3) uint8``, sorted left to right.

        ``turn`` (degrees): the detector sees the frame turned so that the image direction
        ``turn`` degrees clockwise from up is its up (:func:`detector_to_image`): 180 shows it
        an upside-down person upright. ``window`` ``(cx, cy, side)`` px: it sees only that
        square of the frame, enlarged. Boxes and keypoints are in the frame's own px either way.
        """
        h, w = image.shape[:2]
        to_image = detector_to_image(w, h, turn, window)
        x = warp(image, to_image, DETECTOR_SIZE).astype(np.float32) / 127.5 - 1.0
        self._det.set_tensor(self._det_in, x[None])
        self._det.invoke()
        raw = self._det.get_tensor(self._det_out["Identity"])[0]
        scores = _sigmoid(np.clip(self._det.get_tensor(self._det_out["Identity_1"])[0, :, 0], -100, 100))
        keep = np.nonzero(scores >= self.config.min_detection_score)[0]
        if keep.size == 0:
            return []
        raw, scores = raw[keep].astype(np.float64), scores[keep]
        anchors = self._anchors[keep] * DETECTOR_SIZE
        ctr = raw[:, :2] + anchors
        half = raw[:, 2:4] / 2
        boxes = np.concatenate([ctr - half, ctr + half], 1)
        kps = raw[:, 4:12].reshape(-1, 4, 2) + anchors[:, None, :]
        people = []
        order = list(np.argsort(-scores))
        while order:
            i = order[0]
            ious = _iou(boxes[i], boxes[order])
            group = [order[j] for j in np.nonzero(ious > self.config.nms_iou)[0]]
            wts = scores[group] / scores[group].sum()
            box = (boxes[group] * wts[:, None]).sum(0)
            kp = (kps[group] * wts[:, None, None]).sum(0)
            order = [o for o in order if o not in group]
            corners = np.array([box[:2], box[2:], [box[0], box[3]], [box[2], box[1]]]) @ to_image[:, :2].T + to_image[:, 2]
            box_img = np.concatenate([corners.min(0), corners.max(0)])
            kp_img = kp @ to_image[:, :2].T + to_image[:, 2]
            people.append(PersonDetection(box_img, kp_img, float(scores[i])))
        people.sort(key=lambda p: p.keypoints[0, 0])  # left to right by the hips
        return people

    def roi_from_detection(self, person: PersonDetection) -> PersonROI:
        return roi_from_alignment(person.keypoints[0], person.keypoints[1], self.config.roi_scale, person.score)

    # -- landmark model -------------------------------------------------------
    def landmarks(self, image: np.ndarray, roi: PersonROI) -> dict:
        """Run the landmark model on ``roi``.

        Returns ``landmarks (39, 5)`` (x, y image px; z; visibility, presence
        as probabilities), ``heatmaps (64, 64, 33) float16`` logits, ``mask
        (256, 256) uint8``, ``crop_to_image (2, 3)`` and ``score`` (pose flag).
        """
        a = roi.crop_to_image()
        x = warp(image, a, CROP_SIZE).astype(np.float32) * (1.0 / 255.0)
        self._lmk.set_tensor(self._lmk_in, x[None])
        self._lmk.invoke()
        get = lambda n: self._lmk.get_tensor(self._lmk_out[n])[0]  # noqa: E731
        raw = get("Identity").reshape(39, 5).astype(np.float64)
        score = float(np.asarray(get("Identity_1")).reshape(-1)[0])
        lm = np.empty((39, 5), np.float32)
        lm[:, :2] = raw[:, :2] @ a[:, :2].T + a[:, 2]
        lm[:, 2] = raw[:, 2] * roi.size / CROP_SIZE
        lm[:, 3:] = _sigmoid(raw[:, 3:])
        heat = get("Identity_3")[:, :, :NUM_JOINTS].astype(np.float16)
        mask = (_sigmoid(get("Identity_2")[:, :, 0]) * 255 + 0.5).astype(np.uint8)
        return {"landmarks": lm, "heatmaps": heat, "mask": mask, "crop_to_image": a.astype(np.float32), "score": score}

    def roi_from_landmarks(self, landmarks: np.ndarray) -> PersonROI:
        """Next frame's ROI from the auxiliary landmarks 33 (centre) and 34 (scale), as MediaPipe."""
        return roi_from_alignment(landmarks[33, :2].astype(np.float64), landmarks[34, :2].astype(np.float64),
                                  self.config.roi_scale)


if __name__ == "__main__":  # install.sh: python -m mosculp.keypoints.blazepose [WHEEL | --heavy FILE]
    # with a wheel: read the models out of it; --heavy: copy the heavy model; without: check the
    # installed ones (exit 1 if not there)
    try:
        if sys.argv[1:2] == ["--heavy"]:
            install_heavy(sys.argv[2])
            model_path("landmarks_heavy")
            print(MODELS_DIR)
            sys.exit(0)
        if len(sys.argv) > 1:
            install_models(sys.argv[1])
        for _name in MODELS:
            model_path(_name)
    except SetupError as _e:
        print(f"mosculp: {_e}", file=sys.stderr)
        sys.exit(1)
    print(MODELS_DIR)
