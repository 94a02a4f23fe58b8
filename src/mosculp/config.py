"""The settings of every stage, as one tree of frozen dataclasses.

``RunConfig(track, fit, sculpt, render)`` holds everything ``mosculp run`` needs; each stage
reads only its own branch. Every field has a docstring with its unit (read by the command
line for its help texts, :func:`field_docs`); values are checked when a config is made
(``__post_init__``), so a bad setting fails at entry with one line, before any work. Configs
are never changed in place: :func:`dataclasses.replace` makes a changed copy.

This module is a leaf: it imports nothing from the stages, so every module may import it.
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import math
import numbers
from dataclasses import dataclass, field

from .errors import MosculpError
from .sculpture.smoothing import SURFACE_ROUNDS

OUTPUTS = ("still", "video", "scene", "turntable")
PRINT_FORMATS = ("stl", "3mf")
VIEW_FORMATS = ("obj", "ply", "glb")
DEVICES = ("auto", "cpu", "cuda")
# the COCO-23 keypoints whose BlazePose depth the fit may use (FitConfig.depth_kp)
DEPTH_NAMES = ("nose", "left_ear", "right_ear", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
               "left_wrist", "right_wrist", "left_hip", "right_hip")


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise MosculpError(message)


def check_device(name: str, device: str) -> None:
    _check(device in DEVICES or device.startswith("cuda:"), f"{name} {device!r}: choose cpu, cuda or auto")


# ----------------------------------------------------------------------------- track

@dataclass(frozen=True)
class DetectorConfig:
    """Settings of the BlazePose stage (defaults are MediaPipe's)."""

    min_detection_score: float = 0.5
    """person detector's score threshold, 0-1"""
    min_tracking_score: float = 0.5
    """pose flag below this means tracking is lost: detect again, 0-1"""
    nms_iou: float = 0.3
    """overlap (IoU, 0-1) above which two person detections are one"""
    roi_scale: float = 1.25
    """side of the landmark crop / (2 x the detector's alignment radius)"""
    num_threads: int = 2
    """CPU threads of the LiteRT interpreter"""
    person: int | None = None
    """which person to follow: K-th of the first frame's detections, left to right (1-based); None: the largest"""
    model: str = "full"
    """landmark model: full (the mediapipe wheel's) or heavy (npm's @mediapipe/pose; about 2.5x the time a crop)"""
    turns: tuple[float, ...] = (180.0, 90.0, 270.0)
    """frame turns (degrees clockwise) the detector tries, in order, when it finds nobody upright; (): none"""
    spin_ahead: float | None = 5.0
    """spin (degrees a frame, two frames running: a cartwheel) over which the next crop turns ahead; None: never"""
    zooms: tuple[float, ...] = (2.0, 4.0)
    """when the whole frame shows nobody: the detector looks at squares of 1/z the frame's longer side
    (each z in turn, overlapping by half): people down to about 5% of it, too small for the whole frame; (): never"""
    zoom_score: float = 0.9
    """landmark flag (0-1) a person found zoomed must reach: an enlarged square of texture can pass the tracking score"""
    zoom_every: int = 5
    """while nobody is followed, the zoomed search runs on one frame in this many (it costs about 35 detector runs at 1152x648)"""

    def __post_init__(self):
        _check(self.person is None or self.person >= 1, f"--person {self.person}: give 1 or more")
        _check(self.num_threads >= 1, f"detector threads {self.num_threads}: give 1 or more")
        _check(self.model in ("full", "heavy"), f"--detector {self.model}: choose full or heavy")
        _check(self.spin_ahead is None or self.spin_ahead >= 0, f"spin_ahead {self.spin_ahead}: give 0 or more degrees")
        _check(all(z > 1 for z in self.zooms), f"detector zooms {self.zooms}: give factors over 1")
        _check(self.zoom_every >= 1, f"zoom_every {self.zoom_every}: give 1 or more frames")


@dataclass(frozen=True)
class TemporalConfig:
    """Settings of the temporal stage (the HMM). ``TemporalConfig.seed()`` is the paper's exact HMM."""

    smoothing: str = "forward_backward"
    """HMM marginal: forward (the paper), forward_backward, or none (per-frame argmax)"""
    sigma_px: float | None = None
    """transition std, px; None: estimated per joint from the clip"""
    sigma_min_px: float = 3.0
    """floor of the estimated sigma, px (the seed's value)"""
    jump_fraction: float | None = None
    """weight of the wide "burst" transition component, 0-1; None: from the clip; 0: off"""
    jump_sigma_px: float | None = None
    """the burst component's sigma, px; None: from the clip"""
    jump_max: float = 0.06
    """largest estimated burst sigma, as a fraction of the person's crop size"""
    stride_px: float | None = None
    """HMM grid spacing, px; None: the person's crop size / 160, at least 2 px"""
    truncate: float = 4.0
    """transition kernel radius, in sigmas"""
    prune: float = 1e-6
    """message cells below this fraction of the maximum are dropped (0: dense, exact)"""
    min_peak: float = 0.2
    """heatmap peak probability below which a joint counts as missing, 0-1"""
    fix_swaps: bool = True
    """repair left/right label swaps (face, arms, legs) with a Viterbi over frames"""
    swap_penalty: float = 1.0
    """cost of declaring a frame's labels swapped, in squared jumps / swap_scale^2"""
    swap_scale: float = 0.05
    """jump scale of the swap repair, as a fraction of the person's crop size"""
    outside: float = 1e-9
    """emission probability outside the detector's crop"""
    workers: int = 2
    """processes over joints (1: in this process)"""
    window: int = 1800
    """frames per HMM pass; longer stretches go in overlapping windows (memory)"""
    window_overlap: int = 150
    """frames each window runs past the part it keeps, on both sides"""

    def __post_init__(self):
        _check(self.smoothing in ("forward", "forward_backward", "none"),
               f"smoothing {self.smoothing!r}: choose forward, forward_backward or none")
        _check(self.sigma_px is None or self.sigma_px > 0, f"--sigma {self.sigma_px}: give a positive number of px")
        _check(self.stride_px is None or self.stride_px > 0, f"--stride {self.stride_px}: give a positive number of px")
        _check(self.workers >= 1 and self.window > 2 * self.window_overlap >= 0,
               "temporal workers >= 1 and window > 2 x window_overlap")

    @classmethod
    def seed(cls) -> "TemporalConfig":
        """Exactly the supplementary's HMM: forward marginal, sigma 3 px, no swap repair."""
        return cls(smoothing="forward", sigma_px=3.0, jump_fraction=0.0, fix_swaps=False)


@dataclass(frozen=True)
class CameraConfig:
    """Settings of the camera-motion estimate (:mod:`mosculp.camera`): background features, the
    rotation-and-zoom model and the thresholds that name static, moving and bad cases."""

    mode: str = "auto"
    """auto: estimate the camera's rotation and zoom from the background; static: assume it does not move"""
    max_side: int = 640
    """frames are analysed scaled so their longest side is this, px"""
    max_corners: int = 400
    """background corners followed per frame"""
    mask_dilate: float = 0.03
    """the person's mask is grown by this share of the frame's diagonal before features are taken outside it"""
    static_px: float = 1.0
    """a static camera's background moves less than this a frame (the clip's mean; and see static_drift), px"""
    static_drift: float = 0.03
    """a static camera's background stays within this share of the image diagonal of where it was in the first
    frame (a phone held still drifts: taiji.mp4 by 1.6%)"""
    moving_px: float = 1.0
    """a quarter of the background off the turning-camera model by more than this is a travelling camera, px
    at max_side"""
    min_features: int = 30
    """fewer background corners than this in most frames: too few to estimate the motion"""
    cut_fraction: float = 0.25
    """a frame keeping less than this share of the previous frame's background corners is a cut, 0-1"""
    fill_fraction: float = 0.8
    """a person whose grown mask covers more than this share of most frames fills the frame, 0-1"""
    focal_min_deg: float = 10.0
    """the focal length is estimated when the camera turns at least this far, degrees; else assumed"""
    ba_points: int = 150
    """observations per frame kept for the joint refinement of rotations and focals"""
    corner_strength: float = 3e-4
    """a corner weaker than this (its structure tensor's smaller eigenvalue, OpenCV's cornerMinEigenVal over
    7 px) is sensor noise, not texture"""

    def __post_init__(self):
        _check(self.mode in ("auto", "static"), f"--camera {self.mode}: choose auto or static")
        _check(self.max_side >= 64, f"camera max_side {self.max_side}: give at least 64 px")
        _check(0 < self.cut_fraction < 1 and 0 < self.fill_fraction <= 1,
               "camera cut_fraction and fill_fraction: give shares between 0 and 1")
        _check(self.min_features >= 8, f"camera min_features {self.min_features}: give at least 8")


@dataclass(frozen=True)
class TrackConfig:
    """Settings of ``mosculp track``: frame range, detector, temporal model, overlay."""

    start: int = 0
    """first frame of the video to use (0-based)"""
    end: int | None = None
    """stop before this frame (exclusive); None: to the end"""
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    """the BlazePose stage"""
    temporal: TemporalConfig = field(default_factory=TemporalConfig)
    """the HMM over frames"""
    overlay: bool = True
    """write overlay.mp4, the keypoints drawn on the video (``mosculp run`` skips it)"""
    image_fps: float = 30.0
    """frame rate given to a folder of images, frames/s"""
    max_side: int = 3840
    """larger frames (8K) are processed scaled down to this longest side, px"""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """the camera's motion, estimated from the background"""

    def __post_init__(self):
        _check(self.image_fps > 0, f"--fps {self.image_fps}: give a positive frame rate")
        _check(self.max_side >= 64, f"max_side {self.max_side}: give at least 64 px")


# ----------------------------------------------------------------------------- fit

#: the limb-depth choice's cues (:mod:`mosculp.body.limbdepth`)
LIMB_DEPTH_CUES = ("prior", "blazepose", "occlusion", "crossing")
#: the limb chains whose depth can be chosen and corrected, and the segments a correction flips
LIMB_CHAINS = ("arm.L", "arm.R", "leg.L", "leg.R")
LIMB_SEGMENTS = ("upper", "lower")
HEIGHT_RANGE_M = (0.5, 2.5)  # m: the standing heights a user may give (FitConfig.height_m)
MAX_MOVE_M = 1.0          # m: the largest depth move a limb depth correction may ask for


@dataclass(frozen=True)
class FitConfig:
    """Weights and solver settings of the body fit (see :mod:`mosculp.body.fit`).

    Residuals are in px scaled to a 1469 px diagonal (1280x720), so the weights do not depend
    on the video's resolution. ``w_depth`` (BlazePose's own relative landmark depth, not in
    the seed) is off by default: docs/experiments.md has the figures behind that choice.
    """

    device: str = "auto"
    """torch device: cpu, cuda, or auto (cuda when torch sees one)"""
    focal_px: float | None = None
    """focal length, px; None: the image diagonal"""
    gm_sigma_px: float = 50.0
    """Geman-McClure scale of the keypoint residual, px"""
    min_confidence: float = 0.2
    """keypoints below this confidence (0-1) weigh nothing"""
    interpolated_weight: float = 0.3
    """weight of joints the tracker filled in, 0-1"""
    w_pose: float = 20.0
    """alpha1: weight of the pose prior (natural pose and joint limits)"""
    w_pen: float = 5.0
    """alpha1's share for interpenetration"""
    w_shape: float = 10.0
    """weight of the shape prior, per frame with data"""
    height_m: float | None = None
    """the person's standing height, m, when known (held within 1 cm); None: unknown, an adult's
    height is assumed loosely (ADULT_HEIGHT_M, sd ADULT_HEIGHT_SD_M): one camera cannot see the size"""
    w_height: float = 10.0
    """weight of the height prior, per frame with data (0: off)"""
    flip_px: float = 100.0
    """the seed's pose-flip threshold, px at a 1469 px image diagonal (1280x720; scaled with the video's size)"""
    flip_switch_cost: float = 500.0
    """cost of changing the flip choice between frames (0: per frame, as the seed)"""
    stage1_iters: int = 120
    """L-BFGS iterations of stage 1 (per frame)"""
    stage2_iters: int = 200
    """L-BFGS iterations of stage 2 (the whole clip)"""
    history1: int = 20
    """L-BFGS pairs kept per frame in stage 1"""
    history2: int = 100
    """L-BFGS pairs kept for the clip in stage 2"""
    alpha2: float = 2.0e5
    """temporal weight at 30 fps (scaled by (fps/30)^2)"""
    lam_global: float = 1.0
    """eq. 11: smoothness of the root's motion (its velocity), per m^2"""
    lam_global_accel: float = 0.0
    """the root's acceleration, per (m/frame^2)^2 at 30 fps (0: off, as the seed). Eq. 11 costs steady
    motion too: it shortened a run towards the camera, seen only in depth, to a third of its length, but
    trading most of it for this lost depth order on a hop and on the real 4-camera take
    (docs/experiments.md, "The root's smoothness"); the floor pass of a clip fitted floating uses it"""
    lam_local: float = 1.0 / 13718
    """eq. 12: smoothness of the vertices' local motion, per vertex"""
    lam_rotation: float = 0.002
    """eq. 13: smoothness of the joint rotations, per component, per rad^2"""
    stage1_shape: bool = False
    """a phenotype per frame in stage 1 (2x slower); else the mean body"""
    stage2: bool = True
    """run stage 2 (the temporal fit over the clip)"""
    w_depth: float = 0.0
    """weight of BlazePose's relative landmark depth in stage 2, per m^2 (0: off)"""
    depth_sigma_m: float = 0.1
    """Geman-McClure scale of the depth residual, m"""
    depth_kp: tuple[str, ...] = DEPTH_NAMES
    """the COCO-23 keypoints whose depth term is used"""
    limb_depth: str = "occlusion,crossing"
    """limb depth as an explicit choice after stage 1 (mosculp.body.limbdepth): off, all, continuity,
    or a comma-separated subset of the cues prior, blazepose, occlusion, crossing (continuity is always
    on; occlusion and crossing need BlazePose's visibility, which the fit stage reads from the detections)"""
    depth_corrections: tuple[tuple, ...] | None = None
    """None, or the user's word on limb depth: (chain, first frame, last frame, segment), video frames inclusive; each flips
    that segment's depth (upper: the elbow or knee, and what hangs from it; lower: the hand or foot) from the
    automatic choice over those frames; with a fifth item, a move in m, it slides that segment's joint that far away
    from the camera instead (negative: nearer) (mosculp.body.limbdepth; a JSON file on the command line)"""
    w_flat: float = 0.0
    """weight of the limb-plane prior in stage 2, per m^2: each limb segment's depth span squared (elbow or
    knee against its shoulder or hip, wrist or ankle against its elbow or knee) in units of the body's size,
    in the frames where the 2D shows it near its longest (mosculp.body.fit.flat_weights) (0: off, the
    default: it helps the demo and hurts other clips, docs/experiments.md)"""
    floor_iters: int = 60
    """L-BFGS iterations of the floor pass: after stage 2, when some frame is fitted under the floor found
    from the whole clip, stage 2 goes on with the floor term (0: off)"""
    w_floor: float = 20.0
    """weight of the floor term: a keypoint 1 cm under the floor (less its contact offset) costs this"""
    floor_tol_m: float = 0.02
    """the floor pass runs when a frame's lowest point is more than this under the floor, m"""
    w_ground: float = 20.0
    """weight of the ground term in the floor pass of a clip fitted floating: a frame whose lowest point
    is 10 cm above the floor costs this (0: off)"""
    float_m: float = 0.25
    """a frame whose lowest point is more than this above the floor floats, m"""
    float_share: float = 0.25
    """the floor pass holds every frame on the floor when more than this share of the frames float
    (a leap or a flight phase is short)"""
    ground_smoothing: tuple[float, float] = (0.1, 30.0)
    """(lam_global, lam_global_accel) of stage 2 fitted again for a clip fitted floating, before that
    floor pass: eq. 11 had shortened its walk away from the camera into a rise"""
    ground_iters: int = 200
    """L-BFGS iterations of that second stage 2"""
    scene_lines: bool = True
    """read the scene's straight lines (the vanishing points of verticals and of floor and wall edges) from
    the video of a camera that stands still, as evidence for the floor's up beside the body's contacts
    (mosculp.camera.lines); False: the body alone"""
    window: int = 300
    """longer clips are fitted in windows of this many frames"""
    overlap: int = 30
    """frames by which windows overlap, blended across the overlap"""

    def __post_init__(self):
        check_device("--device", self.device)
        _check(self.focal_px is None or self.focal_px > 0, f"--focal {self.focal_px}: give a positive number of px")
        lo, hi = HEIGHT_RANGE_M
        _check(self.height_m is None or lo <= self.height_m <= hi,
               f"--height {self.height_m if self.height_m is None else round(self.height_m * 100, 1)} cm: "
               f"give {lo * 100:.0f} to {hi * 100:.0f}")
        _check(self.w_height >= 0, f"height prior weight {self.w_height}: give 0 or more")
        cues = [c.strip() for c in self.limb_depth.lower().split(",") if c.strip()]
        _check(self.limb_depth.strip().lower() in ("", "off", "none", "all")
               or all(c in LIMB_DEPTH_CUES + ("continuity",) for c in cues),
               f"--limb-depth {self.limb_depth}: use off, all, continuity or cues of {', '.join(LIMB_DEPTH_CUES)}")
        _check(self.stage1_iters >= 1, f"--iters1 {self.stage1_iters}: give 1 or more")
        _check(self.stage2_iters >= 0, f"--iters2 {self.stage2_iters}: give 0 or more")
        for c in self.depth_corrections or ():
            _check(len(c) in (4, 5) and c[0] in LIMB_CHAINS and c[3] in LIMB_SEGMENTS
                   and isinstance(c[1], int) and isinstance(c[2], int) and 0 <= c[1] <= c[2]
                   and (len(c) == 4 or (isinstance(c[4], numbers.Real) and not isinstance(c[4], bool)
                                        and 0 < abs(c[4]) <= MAX_MOVE_M)),
                   f"depth correction {c!r}: give (chain of {', '.join(LIMB_CHAINS)}, first frame, last frame, "
                   f"upper or lower[, move in m, 0 < |move| <= {MAX_MOVE_M:g}])")
        _check(self.floor_iters >= 0 and self.w_floor >= 0, "the floor pass needs floor_iters and w_floor >= 0")
        _check(self.w_ground >= 0 and self.float_m > 0 and 0 <= self.float_share <= 1 and self.ground_iters >= 0
               and min(self.ground_smoothing) >= 0,
               f"the ground pass needs w_ground, ground_iters and ground_smoothing >= 0, float_m > 0 and float_share "
               f"in 0..1, got {self.w_ground}, {self.ground_iters}, {self.ground_smoothing}, {self.float_m}, "
               f"{self.float_share}")
        _check(self.window > 2 * self.overlap >= 0, f"fit window {self.window} must exceed 2 x overlap {self.overlap}")


# ----------------------------------------------------------------------------- sculpt

@dataclass(frozen=True)
class SculptConfig:
    """What to sweep and how to build the sculpture."""

    parts: str = "all"
    """comma-separated parts or groups: all, body, arms, legs, upper_arm.L/R, lower_arm.L/R, upper_leg.L/R,
    lower_leg.L/R, torso, head, hand.L/R, foot.L/R, ..."""
    start: float | str | None = None
    """first frame of the span (inclusive): a fit frame, or seconds as '2.5s'; None: the clip's start"""
    end: float | str | None = None
    """last frame of the span (inclusive): a fit frame, or seconds as '4s'; None: the clip's end"""
    tol: float = 0.01
    """largest vertex step between swept samples, m"""
    detail: float = 0.005
    """voxel size, m at body scale"""
    method: str = "voxel"
    """union method: voxel or manifold"""
    smooth: float = 0.0
    """extra blur of the occupancy before the surface, voxels"""
    smooth_rounds: int = SURFACE_ROUNDS
    """rounds of Taubin smoothing of the union's surface, each vertex within half a voxel, and the display's normals
    averaged: they take the voxel terraces out (0: the surface as marching cubes leaves it)"""
    simplify_mm: float = 0.1
    """the print mesh is simplified while no point moves more than this, mm at print size (0: off)"""
    printer: str = "ender-3"
    """printer whose bed the print fits: ender-3 (Creality Ender-3, 220x220x250 mm), prusa-mk4 (250x210x220),
    prusa-mk3s (250x210x210), prusa-mini (180x180x180), bambu-x1 and bambu-p1 (256x256x256),
    bambu-a1-mini (180x180x180), form-3 (Formlabs Form 3, 145x145x185)"""
    bed: str | None = None
    """print volume width x depth x height, mm, e.g. '220x220x250' (overrides the printer's)"""
    print_size: float | None = None
    """longest side of the print, m; None: the largest that fits the bed, 5 mm from its edges"""
    upright: bool = False
    """print standing as in the video (Z up) instead of turned to need the least support (with a base plate it
    always stands on it)"""
    base: bool = False
    """add a base plate joined to the sculpture"""
    base_mm: float = 4.0
    """thickness of the base plate, mm at print size"""
    min_wall_mm: float = 1.5
    """thinnest printable wall, mm at print size (thinner spots are reported)"""
    formats: tuple[str, ...] = ("stl", "3mf", "glb")
    """files to write: stl, 3mf (print), obj, ply, glb (view)"""
    collection: int = 8
    """bodies in collection.glb, the "collection of humans" (0: none)"""
    chunk_frames: int = 150
    """the sweep is built this many frames at a time, so memory does not grow with the clip (same result)"""
    display: str = "labelled"
    """display meshes: labelled (the union's surface, its vertices clustered on cubes of 1.5 voxels, each triangle labelled
    by part) or parts (each part's own surface, as before issue 23; always with a base plate)"""

    def __post_init__(self):
        for v in (self.start, self.end):
            span_frame(v, 30.0)                 # the format only; the clip's rate is applied by the stage
        _check(self.tol > 0, f"--tol {self.tol * 100:g} cm: give a positive step")
        _check(self.detail > 0, f"--detail {self.detail * 1000:g} mm: give a positive voxel size")
        _check(self.method in ("voxel", "manifold"), f"unknown union method {self.method!r} (voxel or manifold)")
        _check(self.print_size is None or self.print_size > 0,
               f"--print-size {(self.print_size or 0) * 100:g} cm: give a positive size")
        from .sculpture.printer import bed_of
        bed_of(self.printer, self.bed)          # a one-line error for an unknown printer or a bad --bed
        for f in self.formats:
            _check(f in PRINT_FORMATS + VIEW_FORMATS,
                   f"unknown format {f!r}; choose from {', '.join(PRINT_FORMATS + VIEW_FORMATS)}")
        _check(self.collection >= 0, f"--collection {self.collection}: give 0 or more")
        _check(self.smooth_rounds >= 0, f"--smooth-rounds {self.smooth_rounds}: give 0 or more")
        _check(self.chunk_frames >= 2, f"chunk_frames {self.chunk_frames}: give 2 or more")
        _check(self.display in ("labelled", "parts"), f"unknown display mode {self.display!r} (labelled or parts)")


def span_frame(value: float | str | None, fps: float) -> float | None:
    """A span end as a frame position: a number is a frame, ``'2.5s'`` is seconds at ``fps`` frames/s."""
    if value is None or isinstance(value, (int, float)):
        return value
    t = str(value).strip().lower()
    try:
        return float(t[:-1]) * fps if t.endswith("s") else float(t)
    except ValueError:
        raise MosculpError(f"--from/--to: {value!r} is neither a frame number nor seconds like 2.5s") from None


# ----------------------------------------------------------------------------- render

@dataclass(frozen=True)
class RenderConfig:
    """Style and outputs of the render stage."""

    materials: str = "marble"
    """leather, tarp, wood, marble, metal, glass, original, plain; per part: 'marble,arms=metal,torso=wood'"""
    lights: str = "left,right,top"
    """any of left, right, top (comma-separated)"""
    specular: bool = True
    """specular highlights (off: matte surfaces)"""
    shadows: bool = True
    """shadows of the sculpture"""
    transparency: float = 0.0
    """sculpture transparency, 0-0.8"""
    keyframes: int = 4
    """copies of the person in the still"""
    keyframe_place: str = "visible"
    """where they go: visible (each near its even place in time, where the person shows most in front of the sculpture) or even"""
    size: int = 1280
    """longest side of the still, the scene and the growing video, px (a smaller video is upscaled to it)"""
    outputs: tuple[str, ...] = OUTPUTS
    """any of still, video, scene, turntable"""
    video_tol: float = 0.02
    """sample spacing of the growing sculpture, m"""
    lag: int = 3
    """frames the growing sculpture trails the person"""
    turntable_frames: int = 48
    """frames of one turn of the turntable"""
    turntable_size: int = 640
    """longest side of the turntable video, px"""
    device: str = "auto"
    """OpenGL over EGL: auto (the GPU if any) or cpu"""
    mrf_beta: float = 1.5
    """Potts weight of the front/behind MRF, per pair of 4-neighbours"""
    fill_fraction: float = 0.08
    """how far the person's depth is carried into their mask, as a share of the body's height in the image"""

    def __post_init__(self):
        _check(0.0 <= self.transparency <= 0.8, f"transparency {self.transparency} is outside 0-0.8")
        for o in self.outputs:
            _check(o in OUTPUTS, f"unknown output {o!r}: choose from {', '.join(OUTPUTS)}")
        _check(self.keyframes >= 0, f"--keyframes {self.keyframes}: give 0 or more")
        _check(self.keyframe_place in ("visible", "even"), f"--keyframe-place {self.keyframe_place!r}: choose visible or even")
        _check(self.size >= 64, f"--size {self.size} px is too small (at least 64)")
        _check(self.device in ("auto", "cpu", "gpu") or self.device.startswith("cuda"),
               f"--render-device {self.device!r}: choose auto or cpu")
        parse_materials(self.materials)          # a bad material or light fails here, before any work
        parse_lights(self.lights)


# ----------------------------------------------------------------------------- the tree

@dataclass(frozen=True)
class ClusterConfig:
    """Where a run's independent pieces go (issue 23): the fit's windows (clips longer than
    ``FitConfig.window`` frames) and the sculpture's time chunks (spans longer than
    ``SculptConfig.chunk_frames``) as Ray tasks. Not part of any stage's key: a run on Ray makes
    the same artifacts as one in this process."""

    address: str | None = None
    """an existing Ray cluster (ray://host:10001 or auto); None: a local instance of ``workers`` CPUs"""
    workers: int = 0
    """CPUs of a local Ray instance; 0 (and no address): no Ray, everything in this process"""
    threads: int = 0
    """CPU threads each task may use (torch); 0: as many as this process's torch uses, so that a
    task's sums round as they do here and its fit equals the in-process one (the optimiser
    carries a rounding difference a long way: 9 mm at 1 thread against 2)"""

    def __post_init__(self):
        _check(self.workers >= 0 and self.threads >= 0, "cluster: workers 0 or more, threads 0 (as here) or more")

    def task_threads(self) -> int:
        """The torch threads of each task: ``threads``, or this process's when 0."""
        if self.threads:
            return self.threads
        import torch
        return torch.get_num_threads()

    @property
    def enabled(self) -> bool:
        """Whether the run hands pieces to Ray."""
        return self.address is not None or self.workers > 0


@dataclass(frozen=True)
class RunConfig:
    """Every stage's settings: what ``mosculp run`` uses."""

    track: TrackConfig = field(default_factory=lambda: TrackConfig(overlay=False))
    """video in, 2D keypoints over time out (no overlay video: it is for checking a track by eye)"""
    fit: FitConfig = field(default_factory=FitConfig)
    """2D keypoints in, the 3D body over time out"""
    sculpt: SculptConfig = field(default_factory=SculptConfig)
    """the body over time in, the swept sculpture out"""
    render: RenderConfig = field(default_factory=RenderConfig)
    """the sculpture in the video, in a scene and on a turntable"""
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    """Ray for the fit's windows of a long clip (off by default)"""
    print_beside_render: bool = True
    """the print stage in a second, lower-priority process while the render runs (its files are
    ready sooner; the render, waiting on OpenGL, leaves a core part idle); False: after it"""

    @classmethod
    def demo(cls) -> "RunConfig":
        """``mosculp demo``: the built-in clip, the arms swept."""
        return cls(sculpt=SculptConfig(parts="arms"))

    def replace(self, **stages) -> "RunConfig":
        """A copy with some stages' configs replaced, e.g. ``cfg.replace(fit=FitConfig(device="cpu"))``."""
        return dataclasses.replace(self, **stages)

    @classmethod
    def seed(cls) -> "RunConfig":
        """The paper's exact HMM in the track stage; everything else as the defaults."""
        return cls(track=TrackConfig(overlay=False, temporal=TemporalConfig.seed()))


@dataclass(frozen=True)
class BatchConfig:
    """``mosculp batch``: many clips on Ray, each clip's stages as a chain of tasks."""

    address: str | None = None
    """an existing Ray cluster (ray://host:10001 or auto); None: start a local instance"""
    workers: int = 2
    """CPUs of the local Ray instance"""
    retries: int = 3
    """attempts per stage after a worker dies"""
    threads: int = 1
    """CPU threads each task may use (torch, numba)"""
    run: RunConfig = field(default_factory=RunConfig)
    """every clip's stage settings, as ``mosculp run``'s"""

    def __post_init__(self):
        _check(self.workers >= 1 and self.threads >= 1 and self.retries >= 0,
               "batch: workers and threads 1 or more, retries 0 or more")


@functools.cache
def field_docs(cls) -> dict[str, str]:
    """``{field name: its docstring}`` of a config dataclass (the string literal under each field)."""
    try:
        tree = ast.parse(inspect.getsource(cls))
    except (OSError, TypeError):          # installed without sources: no help texts, still works
        return {}
    body = tree.body[0].body
    docs = {}
    for a, b in zip(body, body[1:]):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs



# ----------------------------------------------------------------------------- style

BACKGROUNDS = ("video", "scene")


@dataclass(frozen=True)
class Style:
    """How a sculpture is drawn: the render stage's look and what the rendering window changes.

    Made by :meth:`Style.parse` from a dict (the web page's JSON, the preview's argument) or by
    :meth:`Style.of` from a :class:`RenderConfig`; its defaults are the RenderConfig's. The part,
    material and light names are those of :mod:`mosculp.sculpture.parts` and
    :mod:`mosculp.render.materials` (both modules import nothing else of mosculp).
    """

    parts: tuple[str, ...]
    """the atomic parts shown, in ATOMIC_NAMES order (at least one)"""
    materials: tuple[tuple[str, str], ...]
    """(atomic part, material name) for every atomic part, in ATOMIC_NAMES order"""
    lights: tuple[str, ...]
    """the lights on, in LIGHTS order (at least one of left, right, top)"""
    specular: bool
    """specular highlights"""
    shadows: bool
    """shadows of the sculpture"""
    transparency: float
    """sculpture transparency, 0-0.8"""
    keyframes: int
    """copies of the person in the still"""
    background: str
    """video (the clip's clean plate) or scene (the synthetic floor and wall)"""
    span: tuple[int, int]
    """first and last fit frame shown, inclusive"""

    def __post_init__(self):
        from .render.materials import LIGHTS, MATERIALS
        from .sculpture.parts import ATOMIC_NAMES
        _check(len(self.parts) > 0, "parts: the last part cannot be deselected (keep at least one body part)")
        _check(all(p in ATOMIC_NAMES for p in self.parts), f"parts {self.parts}: choose from {', '.join(ATOMIC_NAMES)}")
        _check(tuple(p for p, _ in self.materials) == ATOMIC_NAMES, "materials: give one per atomic part")
        for _, m in self.materials:
            _check(m in MATERIALS, f"materials: unknown material {m!r}: choose from {', '.join(MATERIALS)}")
        _check(len(self.lights) > 0, "lights: the last light cannot be deselected (keep at least one light)")
        _check(all(x in LIGHTS for x in self.lights), f"lights {self.lights}: choose from {', '.join(LIGHTS)}")
        _check(0.0 <= self.transparency <= 0.8, f"transparency {self.transparency} is outside 0-0.8")
        _check(self.keyframes >= 0, f"keyframes: {self.keyframes!r}: give a whole number >= 0")
        _check(self.background in BACKGROUNDS,
               f"background: {self.background!r}: choose 'video' (the clip's plate) or 'scene' (floor and wall)")
        _check(self.span[0] <= self.span[1], f"span {list(self.span)}: the start is after the end")

    @property
    def material_of(self) -> dict[str, str]:
        """{atomic part: material name}, every atomic part in ATOMIC_NAMES order."""
        return dict(self.materials)

    def to_dict(self) -> dict:
        """The style as JSON values (lists, a dict of materials): what :meth:`parse` reads back."""
        return {"parts": list(self.parts), "materials": self.material_of, "lights": list(self.lights),
                "specular": self.specular, "shadows": self.shadows, "transparency": self.transparency,
                "keyframes": self.keyframes, "background": self.background, "span": list(self.span)}

    @classmethod
    def of(cls, config: RenderConfig, parts, span: tuple[int, int]) -> "Style":
        """The look a render stage ``config`` gives a sculpture of atomic ``parts`` over fit frames ``span``."""
        return cls.parse({}, parts, span, config)

    @classmethod
    def parse(cls, style: dict | None, parts, span: tuple[int, int], defaults: RenderConfig | None = None,
              max_keyframes: int | None = None) -> "Style":
        """A style dict -> the checked Style; raises :class:`MosculpError` with a line for the user.

        ``style``'s keys, all optional: ``parts`` (atomic or group names, a list or comma
        separated), ``materials`` ({part or group: material} or ``"marble,arms=metal"``), ``lights``
        (a list or ``"left,top"``), ``specular``, ``shadows`` (bool), ``transparency`` (0-0.8),
        ``keyframes`` (int, at most ``max_keyframes`` when given), ``background`` (video or scene),
        ``span`` ([start, end] fit frames). ``parts`` (atomic names) and ``span`` (first, last fit
        frame) are the sculpture's: what the style may show and its default; the rest defaults to
        ``defaults`` (a :class:`RenderConfig`, its defaults when None)."""
        cfg = defaults or RenderConfig()
        s = {} if style is None else style
        _check(isinstance(s, dict), "a style is a JSON object")
        unknown = sorted(set(s) - set(STYLE_KEYS))
        _check(not unknown, f"unknown style keys {unknown}: use {sorted(STYLE_KEYS)}")
        mats = parse_materials(cfg.materials)
        if "materials" in s:
            mats = parse_materials(s["materials"], mats)
        return cls(parts=_shown_parts(s.get("parts"), parts), materials=tuple(mats.items()),
                   lights=parse_lights(s.get("lights", cfg.lights)),
                   specular=_flag("specular", s.get("specular", cfg.specular)),
                   shadows=_flag("shadows", s.get("shadows", cfg.shadows)),
                   transparency=_number(s.get("transparency", cfg.transparency)),
                   keyframes=_keyframes(s.get("keyframes", cfg.keyframes), max_keyframes),
                   background=s.get("background", "video"), span=_span(s.get("span"), span))


STYLE_KEYS = tuple(f.name for f in dataclasses.fields(Style))


def parse_materials(spec, base: dict[str, str] | None = None) -> dict[str, str]:
    """``"marble"``, ``"marble,hand.L=metal,torso=wood"`` or ``{part or group: material}`` ->
    ``{atomic part: material}`` over every atomic part: a bare name sets every part, ``part=material``
    its part or group; parts not named keep ``base`` (by default the RenderConfig's material)."""
    from .render.materials import MATERIALS
    from .sculpture.parts import ATOMIC_NAMES, resolve
    # the default spec is one bare material name
    out = dict(base) if base else dict.fromkeys(ATOMIC_NAMES, RenderConfig.materials)
    if isinstance(spec, dict):
        items = [(str(k), v) for k, v in spec.items()]
    elif isinstance(spec, str):
        items = [tuple(s.strip().rpartition("=")[::2]) for s in spec.split(",") if s.strip()]
    else:
        raise MosculpError(f"materials: {spec!r}: give a dict part -> material or a spec like 'marble,arms=metal'")
    for name, mat in items:
        _check(isinstance(mat, str) and mat in MATERIALS,
               f"materials: unknown material {mat!r}: choose from {', '.join(MATERIALS)}")
        try:
            targets = ATOMIC_NAMES if not name else resolve(name)
        except KeyError:
            raise MosculpError(f"materials: unknown body part {name!r}") from None
        for p in targets:
            out[p] = mat
    return out


def parse_lights(spec) -> tuple[str, ...]:
    """``"left,top"`` or ``["left", "top"]`` -> the lights on, in LIGHTS order (at least one)."""
    from .render.materials import LIGHTS
    if isinstance(spec, str):
        names = [x.strip() for x in spec.split(",") if x.strip()]
    elif isinstance(spec, (list, tuple)):
        names = list(spec)
    else:
        raise MosculpError(f"lights: {spec!r}: give a list of lights or 'left,right,top'")
    _check(len(names) > 0, "lights: the last light cannot be deselected (keep at least one light)")
    unknown = [x for x in names if x not in LIGHTS]
    _check(not unknown, f"lights: unknown light(s) {', '.join(map(repr, unknown))}: choose from {', '.join(LIGHTS)}")
    return tuple(x for x in LIGHTS if x in names)


def _shown_parts(given, available) -> tuple[str, ...]:
    """A style's ``parts`` (None: all) -> the shown atomic parts of a sculpture of ``available`` ones
    (named parts the sculpture lacks show nothing; at least one named part must be in it)."""
    from .sculpture.parts import ATOMIC_NAMES, resolve
    avail = tuple(a for a in ATOMIC_NAMES if a in set(available))
    if given is None:
        return avail
    if isinstance(given, str):
        given = [n.strip() for n in given.split(",") if n.strip()]
    _check(isinstance(given, (list, tuple)), f"parts: {given!r}: give a list of body parts")
    _check(len(given) > 0, "parts: the last part cannot be deselected (keep at least one body part)")
    try:
        chosen = resolve(list(given))
    except (KeyError, TypeError) as e:
        raise MosculpError(f"parts: unknown body part {e.args[0]!r}: choose from {', '.join(avail)}") from None
    shown = tuple(p for p in avail if p in chosen)
    _check(len(shown) > 0, f"parts {list(given)}: none is in this sculpture ({', '.join(avail)})")
    return shown


def _number(value) -> float:
    """A style's transparency as a finite float; a one-line error when it is not a number."""
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise MosculpError(f"transparency: {value!r}: give a number 0-0.8") from None
    _check(not isinstance(value, bool) and math.isfinite(x), f"transparency: {value!r}: give a number 0-0.8")
    return x


def _flag(name: str, value) -> bool:
    """A style's on/off setting: true or false, nothing else (``"no"`` is not off by accident)."""
    _check(isinstance(value, bool), f"{name}: {value!r}: give true or false")
    return bool(value)


def _keyframes(value, most: int | None) -> int:
    """A style's keyframes: a whole number 0 or more (at most ``most`` when given)."""
    _check(not isinstance(value, bool) and hasattr(type(value), "__index__"),
           f"keyframes: {value!r}: give a whole number >= 0")
    _check(most is None or int(value) <= most, f"keyframes {value} is outside 0-{most}")
    return int(value)


def _span(given, available: tuple[int, int]) -> tuple[int, int]:
    """A style's span ([start, end] fit frames; None: all) inside the sculpture's ``available`` frames."""
    a, b = (int(x) for x in available)
    if given is None:
        return a, b
    try:
        s0, s1 = (round(float(x)) for x in given)
    except (TypeError, ValueError, OverflowError):
        raise MosculpError(f"span: {given!r}: give [start, end] fit frames") from None
    _check(a <= s0 and s1 <= b, f"span {[s0, s1]} is outside the sculpture's frames [{a}, {b}]")
    return s0, s1
