"""Hand-eye calibration with a ChArUco board and OpenCV's solvers, with residuals that say how far to trust the answer.

Two set-ups (frame names as in :mod:`hal.geometry`; "wrist" is the gripper's root frame that :class:`hal.interfaces.Arm`
moves, "base" the arm's world frame):

- ``eye_to_hand``: the camera is fixed and looks at a board held by the gripper. Unknown ``T_base_camera``; the board is
  rigid on the wrist, so ``T_wrist_board = inv(T_base_wrist_i) @ T_base_camera @ T_camera_board_i`` is the same for every i.
- ``eye_in_hand``: the camera rides on the wrist and looks at a board fixed on the table. Unknown ``T_wrist_camera``;
  ``T_base_board = T_base_wrist_i @ T_wrist_camera @ T_camera_board_i`` is the same for every i.

Solvers: OpenCV's ``calibrateHandEye`` (tsai, park, horaud, andreff, daniilidis) and ``calibrateRobotWorldHandEye``
(shah, li), or ``auto``: all of them, keeping the one with the smallest residual.

Residuals: each sample's estimate of the fixed transform (board in wrist, or board in base) is compared with their mean:
RMS and worst translation (metres) and rotation (degrees) deviation, and which sample is worst. They are zero for perfect
data and grow with pose noise, detection error, a board that slipped, or arm-camera time skew; they are what the
``calibrate`` command reports.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hal.config import check_choice, check_int, check_positive
from hal.errors import ConfigError
from hal.geometry import Pose, as_pose, invert, make_pose
from hal.interfaces import Arm, DepthCamera
from hal.types import CameraIntrinsics

log = logging.getLogger(__name__)

SETUPS = ("eye_to_hand", "eye_in_hand")
HAND_EYE_METHODS: dict[str, int] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS: dict[str, int] = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
METHODS = (*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS, "auto")
MIN_SAMPLES = 3  # OpenCV's minimum; use 10 to 20 in practice
MIN_ROTATION_SPREAD_DEG = 5.0  # relative wrist rotations about at least two axes, each above this


class CalibrationError(ValueError):
    """The data cannot give a calibration: too few samples, degenerate motions, or no board found."""


# ---------------------------------------------------------------------------------------------------------- board


@dataclass(frozen=True, kw_only=True)
class CharucoBoardSpec:
    """A ChArUco board as printed. Measure the printed squares: printers scale."""

    squares_x: int = 7
    squares_y: int = 5
    square_length_m: float = 0.04
    marker_length_m: float = 0.03
    # OpenCV predefined dictionary name (cv2.aruco.DICT_*): it must be the one the board was generated with.
    dictionary: str = "DICT_5X5_100"
    # Boards made by OpenCV < 4.6 or calib.io with an even number of rows use the legacy corner layout.
    legacy_pattern: bool = False

    def __post_init__(self) -> None:
        for name in ("squares_x", "squares_y"):
            v = getattr(self, name)
            check_int(name, v, low=2)
        check_positive("square_length_m", self.square_length_m)
        check_positive("marker_length_m", self.marker_length_m)
        if self.marker_length_m >= self.square_length_m:
            raise ConfigError("marker_length_m", "must be smaller than square_length_m")
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            raise ConfigError("dictionary", f"unknown ArUco dictionary {self.dictionary!r}", hint="e.g. DICT_5X5_100")
        n_markers = (self.squares_x * self.squares_y) // 2
        size = int(self.dictionary.rsplit("_", 1)[-1]) if self.dictionary.rsplit("_", 1)[-1].isdigit() else 10**6
        if n_markers > size:
            raise ConfigError("dictionary", f"{self.dictionary} has {size} markers; the board needs {n_markers}")

    def board(self) -> Any:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_length_m, self.marker_length_m,
                                       dictionary)
        board.setLegacyPattern(self.legacy_pattern)
        return board

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_length_m, self.squares_y * self.square_length_m

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("squares_x", "squares_y", "square_length_m", "marker_length_m",
                                              "dictionary", "legacy_pattern")}


@dataclass(frozen=True, eq=False)
class BoardDetection:
    """The board's pose in the camera and how well the corners fit it."""

    T_camera_board: Pose
    n_corners: int
    reprojection_rms_px: float
    corners_px: NDArray[np.float32]
    ids: NDArray[np.int32]


def _gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    if image.ndim == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), dtype=np.uint8)
    return image


def detect_board(
    image: NDArray[np.uint8], spec: CharucoBoardSpec, intrinsics: CameraIntrinsics, *, min_corners: int = 6
) -> BoardDetection | None:
    """Find the ChArUco corners in ``image`` (gray or RGB) and solve the board pose; None when too few corners are seen."""
    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = detector.detectBoard(_gray(image))
    if ids is None or corners is None or len(ids) < max(min_corners, 4):
        return None
    obj, img = board.matchImagePoints(corners, ids)
    if obj is None or len(obj) < max(min_corners, 4):
        return None
    obj = obj.reshape(-1, 3).astype(np.float64)
    img = img.reshape(-1, 2).astype(np.float64)
    if np.ptp(obj[:, 0]) == 0 or np.ptp(obj[:, 1]) == 0:  # collinear corners: no pose
        return None
    ok, rvec, tvec = cv2.solvePnP(obj, img, intrinsics.K, intrinsics.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, intrinsics.K, intrinsics.dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, intrinsics.K, intrinsics.dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    R, _ = cv2.Rodrigues(rvec)
    return BoardDetection(
        T_camera_board=make_pose(R, tvec.reshape(3)),
        n_corners=len(obj),
        reprojection_rms_px=rms,
        corners_px=np.asarray(corners, dtype=np.float32).reshape(-1, 2),
        ids=np.asarray(ids, dtype=np.int32).reshape(-1),
    )


def render_board_view(
    spec: CharucoBoardSpec,
    intrinsics: CameraIntrinsics,
    T_camera_board: Pose,
    *,
    px_per_m: float = 8000.0,
    supersample: int = 2,
    background: int = 128,
) -> NDArray[np.uint8]:
    """A gray image of the board as a pinhole camera (no distortion) at ``T_camera_board`` sees it.

    The board image comes from OpenCV (``CharucoBoard.generateImage``); it is warped by the plane-to-image homography at
    ``supersample`` times the resolution and reduced by area averaging, so edges are anti-aliased like a real sensor's.
    Board frame (OpenCV's): origin at one outer corner, x along ``squares_x``, y along ``squares_y``, z out of the back.
    """
    w_m, h_m = spec.size_m
    w_px, h_px = int(round(w_m * px_per_m)), int(round(h_m * px_per_m))
    art = spec.board().generateImage((w_px, h_px), marginSize=0, borderBits=1)
    s = float(supersample)
    K = intrinsics.K.copy()
    K[:2] *= s
    K[0, 2] += (s - 1) / 2.0  # pixel centres: x_hi = s * x_lo + (s - 1) / 2
    K[1, 2] += (s - 1) / 2.0
    T = as_pose(T_camera_board, name="T_camera_board")
    # board pixel (u, v) centre -> board metres ((u + 0.5) / ppm, (v + 0.5) / ppm, 0) -> camera -> image
    S = np.array([[1.0 / px_per_m, 0.0, 0.5 / px_per_m], [0.0, 1.0 / px_per_m, 0.5 / px_per_m], [0.0, 0.0, 1.0]])
    H = K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ S
    size_hi = (intrinsics.width * supersample, intrinsics.height * supersample)
    hi = cv2.warpPerspective(art, H, size_hi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=background)
    # pixels the board does not cover keep the background even if the warp's border handling bleeds
    lo = cv2.resize(hi, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA)
    return np.asarray(lo, dtype=np.uint8)


# ---------------------------------------------------------------------------------------------------------- solving


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    """The calibration and its residuals. ``T`` is ``T_base_camera`` (eye_to_hand) or ``T_wrist_camera`` (eye_in_hand)."""

    setup: str
    method: str
    T: Pose
    T_fixed: Pose  # T_wrist_board (eye_to_hand) or T_base_board (eye_in_hand): the other unknown, also solved
    n_samples: int
    translation_rms_m: float
    rotation_rms_deg: float
    translation_max_m: float
    rotation_max_deg: float
    worst_sample: int
    per_sample_translation_m: list[float] = field(default_factory=list)
    per_sample_rotation_deg: list[float] = field(default_factory=list)
    methods_tried: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return "T_base_camera" if self.setup == "eye_to_hand" else "T_wrist_camera"

    def to_dict(self) -> dict[str, Any]:
        return {
            "setup": self.setup,
            "method": self.method,
            self.name: np.round(self.T, 9).tolist(),
            ("T_wrist_board" if self.setup == "eye_to_hand" else "T_base_board"): np.round(self.T_fixed, 9).tolist(),
            "n_samples": self.n_samples,
            "residual": {
                "translation_rms_mm": round(self.translation_rms_m * 1000, 4),
                "rotation_rms_deg": round(self.rotation_rms_deg, 5),
                "translation_max_mm": round(self.translation_max_m * 1000, 4),
                "rotation_max_deg": round(self.rotation_max_deg, 5),
                "worst_sample": self.worst_sample,
            },
            "methods_tried": self.methods_tried,
        }


def rotation_angle_deg(R: NDArray[np.float64]) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def mean_pose(poses: Sequence[Pose]) -> Pose:
    """Chordal L2 mean: the rotation nearest (Frobenius) to the average matrix, the mean translation."""
    M = np.sum([P[:3, :3] for P in poses], axis=0)
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))]) @ Vt
    return make_pose(R, np.mean([P[:3, 3] for P in poses], axis=0))


def _fixed_estimates(setup: str, T: Pose, base_wrist: Sequence[Pose], cam_board: Sequence[Pose]) -> list[Pose]:
    if setup == "eye_to_hand":
        return [invert(Bw) @ T @ Cb for Bw, Cb in zip(base_wrist, cam_board, strict=True)]
    return [Bw @ T @ Cb for Bw, Cb in zip(base_wrist, cam_board, strict=True)]


def _check_motion(base_wrist: Sequence[Pose]) -> None:
    axes = []
    for A, B in zip(base_wrist[:-1], base_wrist[1:], strict=True):
        R = (invert(A) @ B)[:3, :3]
        angle = rotation_angle_deg(R)
        if angle > MIN_ROTATION_SPREAD_DEG:
            rv, _ = cv2.Rodrigues(R)
            axes.append(rv.reshape(3) / np.linalg.norm(rv))
    if len(axes) < 2 or np.linalg.svd(np.array(axes), compute_uv=False)[1] < 0.2:
        raise CalibrationError(
            f"the wrist poses rotate about fewer than two distinct axes by more than {MIN_ROTATION_SPREAD_DEG} deg: "
            "hand-eye calibration is then undetermined; tilt the wrist about different axes between poses")


def _col(P: Pose) -> NDArray[np.float64]:
    return np.ascontiguousarray(P[:3, 3].reshape(3, 1))  # OpenCV wants 3x1 translations


def _solve_one(setup: str, method: str, base_wrist: Sequence[Pose], cam_board: Sequence[Pose]) -> tuple[Pose, Pose]:
    if method in HAND_EYE_METHODS:
        # OpenCV's formulation is eye-in-hand (gripper2base, target2cam -> cam2gripper); eye-to-hand feeds base2gripper
        A = [invert(P) for P in base_wrist] if setup == "eye_to_hand" else list(base_wrist)
        R, t = cv2.calibrateHandEye([P[:3, :3] for P in A], [_col(P) for P in A],
                                    [P[:3, :3] for P in cam_board], [_col(P) for P in cam_board],
                                    method=HAND_EYE_METHODS[method])
        T = make_pose(R, np.asarray(t).reshape(3))
        return T, mean_pose(_fixed_estimates(setup, T, base_wrist, cam_board))
    # Robot-world/hand-eye: T_cam_world_i T_world_base = T_cam_gripper T_gripper_base_i (OpenCV's names)
    if setup == "eye_in_hand":  # world := board, gripper := wrist
        W = list(cam_board)  # world2cam = T_camera_board
        G = [invert(P) for P in base_wrist]  # base2gripper = T_wrist_base
    else:  # OpenCV's "cam" := our board, "world" := our camera, "gripper" := our wrist
        W = [invert(P) for P in cam_board]  # T_board_camera
        G = [invert(P) for P in base_wrist]  # T_wrist_base
    Rbw, tbw, Rgc, tgc = cv2.calibrateRobotWorldHandEye(
        [P[:3, :3] for P in W], [_col(P) for P in W], [P[:3, :3] for P in G], [_col(P) for P in G],
        method=ROBOT_WORLD_METHODS[method])
    T_world_base = make_pose(Rbw, np.asarray(tbw).reshape(3))
    T_cam_gripper = make_pose(Rgc, np.asarray(tgc).reshape(3))
    if setup == "eye_in_hand":
        return invert(T_cam_gripper), invert(T_world_base)  # T_wrist_camera, T_base_board
    return invert(T_world_base), invert(T_cam_gripper)  # T_base_camera, T_wrist_board


def residuals(setup: str, T: Pose, base_wrist: Sequence[Pose], cam_board: Sequence[Pose]) -> tuple[Pose, list[float], list[float]]:
    """The mean fixed transform and each sample's translation (m) and rotation (deg) deviation from it."""
    estimates = _fixed_estimates(setup, T, base_wrist, cam_board)
    mean = mean_pose(estimates)
    dt = [float(np.linalg.norm(E[:3, 3] - mean[:3, 3])) for E in estimates]
    dr = [rotation_angle_deg(mean[:3, :3].T @ E[:3, :3]) for E in estimates]
    return mean, dt, dr


def solve_hand_eye(
    base_wrist: Sequence[Pose], cam_board: Sequence[Pose], *, setup: str = "eye_to_hand", method: str = "park"
) -> HandEyeResult:
    """Solve from pairs (``T_base_wrist`` measured by the arm, ``T_camera_board`` from :func:`detect_board`)."""
    check_choice("setup", setup, SETUPS)
    check_choice("method", method, METHODS)
    if len(base_wrist) != len(cam_board):
        raise CalibrationError(f"{len(base_wrist)} wrist poses but {len(cam_board)} board poses")
    if len(base_wrist) < MIN_SAMPLES:
        raise CalibrationError(f"need at least {MIN_SAMPLES} samples (10-20 recommended), got {len(base_wrist)}")
    bw = [as_pose(P, name=f"T_base_wrist[{i}]") for i, P in enumerate(base_wrist)]
    cb = [as_pose(P, name=f"T_camera_board[{i}]") for i, P in enumerate(cam_board)]
    _check_motion(bw)
    candidates = [m for m in METHODS if m != "auto"] if method == "auto" else [method]
    tried: dict[str, dict[str, float]] = {}
    best: HandEyeResult | None = None
    for m in candidates:
        try:
            T, _ = _solve_one(setup, m, bw, cb)
            T = as_pose(T, name=f"{m} result")
        except (cv2.error, ConfigError) as exc:
            log.warning("hand-eye method %s failed: %s", m, exc)
            tried[m] = {"failed": 1.0}
            continue
        mean, dt, dr = residuals(setup, T, bw, cb)
        t_rms = float(np.sqrt(np.mean(np.square(dt))))
        r_rms = float(np.sqrt(np.mean(np.square(dr))))
        tried[m] = {"translation_rms_mm": round(t_rms * 1000, 4), "rotation_rms_deg": round(r_rms, 5)}
        score = t_rms + math.radians(r_rms) * 0.1  # 1 deg weighs like 1.7 mm: a board pose 10 cm away
        worst = int(np.argmax(np.asarray(dt) / max(t_rms, 1e-12) + np.asarray(dr) / max(r_rms, 1e-12)))
        result = HandEyeResult(
            setup=setup, method=m, T=T, T_fixed=mean, n_samples=len(bw),
            translation_rms_m=t_rms, rotation_rms_deg=r_rms, translation_max_m=max(dt), rotation_max_deg=max(dr),
            worst_sample=worst, per_sample_translation_m=dt, per_sample_rotation_deg=dr, methods_tried=tried,
        )
        if best is None or score < best.translation_rms_m + math.radians(best.rotation_rms_deg) * 0.1:
            best = result
    if best is None:
        raise CalibrationError(f"every method failed: {sorted(tried)}")
    return best


# ---------------------------------------------------------------------------------------------------------- samples


@dataclass(frozen=True, eq=False)
class CalibrationSample:
    """One pose of the collection: the arm's wrist pose, the image, and the board found in it."""

    T_base_wrist: Pose
    image: NDArray[np.uint8]
    detection: BoardDetection | None


def collect_samples(
    arm: Arm,
    camera: DepthCamera,
    wrist_poses: Sequence[Pose],
    spec: CharucoBoardSpec,
    *,
    speed_m_s: float = 0.1,
    move_timeout_s: float = 20.0,
    settle_s: float = 0.5,
    capture_timeout_s: float = 2.0,
) -> list[CalibrationSample]:
    """Move to each pose, wait ``settle_s`` (vibration, auto-exposure), capture a colour frame, detect the board.

    The wrist pose is read after the frame, with the arm at rest, so arm and camera see the same instant. Poses where the
    board is not found are kept with ``detection=None`` (and logged) so the operator sees which ones to change.
    """
    samples = []
    for i, goal in enumerate(wrist_poses):
        arm.move_to(goal, speed_m_s=speed_m_s, timeout_s=move_timeout_s)
        time.sleep(settle_s)
        frame = camera.capture(timeout_s=capture_timeout_s)
        if frame.rgb is None:
            raise CalibrationError(f"{camera} gives no colour image; enable its colour stream for calibration")
        T = arm.wrist_pose()
        det = detect_board(frame.rgb, spec, frame.intrinsics)
        if det is None:
            log.warning("pose %d: board not found", i)
        samples.append(CalibrationSample(T_base_wrist=T, image=frame.rgb, detection=det))
    return samples


def wrist_poses_around(
    T_center: Pose, n: int, *, tilt_deg: float = 20.0, shift_m: float = 0.05, seed: int = 0
) -> list[Pose]:
    """``n`` wrist poses near ``T_center``: tilted about alternating axes (the solvers need rotation about at least two),
    shifted a few centimetres, deterministic for a seed."""
    if n < MIN_SAMPLES:
        raise CalibrationError(f"need at least {MIN_SAMPLES} poses, got {n}")
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        axis = np.zeros(3)
        axis[i % 3] = 1.0
        axis += rng.normal(0.0, 0.3, 3)
        axis /= np.linalg.norm(axis)
        angle = math.radians(tilt_deg) * (1.0 if i % 2 == 0 else -1.0) * rng.uniform(0.5, 1.0)
        R, _ = cv2.Rodrigues(axis * angle)
        T = as_pose(T_center).copy()
        T[:3, :3] = T[:3, :3] @ R
        T[:3, 3] += rng.uniform(-shift_m, shift_m, 3)
        out.append(T)
    return out


def save_samples(directory: Path, samples: Sequence[CalibrationSample], intrinsics: CameraIntrinsics,
                 spec: CharucoBoardSpec) -> Path:
    """Write ``samples.json`` and one PNG per sample, so a calibration can be re-solved offline."""
    directory.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, s in enumerate(samples):
        name = f"sample_{i:03d}.png"
        img = s.image if s.image.ndim == 2 else cv2.cvtColor(s.image, cv2.COLOR_RGB2BGR)
        if not cv2.imwrite(str(directory / name), img):
            raise OSError(f"could not write {directory / name}")
        entries.append({"image": name, "T_base_wrist": np.asarray(s.T_base_wrist).tolist()})
    doc = {"intrinsics": intrinsics.to_dict(), "board": spec.to_dict(), "samples": entries}
    path = directory / "samples.json"
    path.write_text(json.dumps(doc, indent=1))
    return path


def load_samples(directory: Path, *, spec: CharucoBoardSpec | None = None
                 ) -> tuple[list[CalibrationSample], CameraIntrinsics, CharucoBoardSpec]:
    """Read what :func:`save_samples` wrote (or the same layout made by hand) and detect the board in every image."""
    path = directory / "samples.json"
    if not path.is_file():
        raise CalibrationError(f"{path} does not exist")
    doc = json.loads(path.read_text())
    intrinsics = CameraIntrinsics.from_dict(doc["intrinsics"])
    board = spec or CharucoBoardSpec(**doc.get("board", {}))
    samples = []
    for entry in doc["samples"]:
        img = cv2.imread(str(directory / entry["image"]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CalibrationError(f"cannot read image {directory / entry['image']}")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        pixels: NDArray[np.uint8] = np.asarray(img, dtype=np.uint8)
        T = as_pose(np.asarray(entry["T_base_wrist"]), name=f"{entry['image']}: T_base_wrist")
        samples.append(CalibrationSample(T_base_wrist=T, image=pixels, detection=detect_board(pixels, board, intrinsics)))
    return samples, intrinsics, board


def solve_samples(samples: Sequence[CalibrationSample], *, setup: str, method: str = "park") -> HandEyeResult:
    """Solve from the samples whose board was found."""
    used = [s for s in samples if s.detection is not None]
    if len(used) < MIN_SAMPLES:
        raise CalibrationError(f"the board was found in {len(used)} of {len(samples)} images; need {MIN_SAMPLES}")
    return solve_hand_eye([s.T_base_wrist for s in used], [s.detection.T_camera_board for s in used if s.detection],
                          setup=setup, method=method)
