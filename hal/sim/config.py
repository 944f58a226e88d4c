"""Configs of the SAPIEN stand-ins: the world and one per simulated device. All parameters of the simulation live here.

Every config is a validated, keyword-only dataclass with units in its field names; each field's comment says why it exists.
Sources for the numbers: ``shared/reference/sim-facts.md`` (time step, solver iterations, friction, drive gains that hold a
grasp), ``hardware-facts.md`` (3F counts and modes, MPL115A2 range) and the vendors' data sheets where named.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hal.config import check_choice, check_int, check_positive, check_range
from hal.errors import ConfigError
from hal.sim.regime import REGIME_NAMES
from hal.takktile.processing import ProcessingConfig
from hal.types import GripperMode

FAMILIES: tuple[str, ...] = ("mug", "bottle", "bowl", "box", "can", "tool", "composite", "convex")
SPLITS: tuple[str, ...] = ("train", "test", "all")


def _check_vec(name: str, value: tuple[float, ...], n: int) -> None:
    if not isinstance(value, tuple) or len(value) != n:
        raise ConfigError(name, f"must be a tuple of {n} numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(name, f"must hold finite numbers, got {value!r}")


def _check_interval(name: str, value: tuple[float, float], *, positive: bool = True) -> None:
    _check_vec(name, value, 2)
    if value[0] > value[1] or (positive and value[0] <= 0):
        raise ConfigError(name, f"must be (low, high) with {'0 < ' if positive else ''}low <= high, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class SimWorldConfig:
    """The scene: physics settings, table, object spawning and the checks that make a trial valid."""

    # --- physics (sim-facts: dt 1/500 s, more solver iterations and friction 1..2 make grasps hold) ---
    timestep_s: float = 1.0 / 500.0  # physics step; grasps held in tests at this step
    solver_position_iterations: int = 10  # sim-facts: 10 held grasps at ~50x real time; 25 costs about 2x
    solver_velocity_iterations: int = 1
    enable_tgs: bool = True  # PhysX TGS solver; PGS costs ~20% less per step but left distal pads tilted (fewer taxel contacts)
    contact_offset_m: float = 0.002  # PhysX generates contacts this far apart; 2 mm cost 17% less per trial than 4 mm here
    hand_self_collision: bool = False  # the fingers never reach each other (A passes between B and C); off saves ~20% per step
    enhanced_determinism: bool = False  # PhysX's extra determinism flag; a fresh scene per reset is already bit-identical
    gravity_m_s2: float = 9.81
    render: bool = True  # False: physics only (no visual shapes, no camera), for headless physics workers
    # --- table: world frame = robot base frame, origin on the table top, z up ---
    table_size_m: tuple[float, float, float] = (1.0, 1.2, 0.04)  # x (away from the robot), y, thickness
    table_center_xy_m: tuple[float, float] = (0.5, 0.0)  # the table top spans center +- size/2
    table_friction: float = 0.8
    # the floor this far below the table top (collision only, never rendered: the depth images do not change): an object
    # the hand knocks off the table lands there, a failed grasp; without a floor it fell for ever and tripped the
    # divergence check below (max_body_distance_m), which turned a knocked-off object into an "invalid" trial
    floor_below_table_m: float = 0.75
    # --- objects (paper: a random set of objects at random stable poses on the table) ---
    n_objects: tuple[int, int] = (1, 4)  # inclusive range of objects per scene
    spawn_center_xy_m: tuple[float, float] = (0.5, 0.0)  # where objects are dropped: the camera's view of the table
    spawn_half_extent_xy_m: tuple[float, float] = (0.15, 0.25)
    spawn_clearance_m: float = 0.02  # gap kept between objects' footprints when sampling (re-sample otherwise)
    families: tuple[str, ...] = FAMILIES  # families scenes draw from
    held_out_families: tuple[str, ...] = ()  # families that only the "test" split draws (never seen in training)
    held_out_shape_every: int = 5  # shape ids divisible by this are test-only shapes of the training families
    split: str = "train"  # "train", "test" (held-out families and shapes only) or "all"
    mass_scale_kg: tuple[float, float] = (0.05, 0.5)  # sampled object masses are clipped into this range
    object_friction: tuple[float, float] = (0.5, 1.0)  # per-object friction, sampled in this range
    # a lab's own object files (hal.sim.mesh_objects, docs/objects.md): scenes draw from this folder instead of the library
    objects_dir: str | None = None
    objects_split: str | None = None  # the files' split ("train", "test", "all"); None: `split` (a file is train or test whole)
    mix_library: bool = False  # with objects_dir: each draw picks the folder or the procedural library with equal chance
    # --- settling and re-sampling (robustness) ---
    settle_s: float = 0.4  # simulated time objects get to come to rest after the drop
    rest_speed_m_s: float = 0.02  # an object moving faster than this after settling is not at rest: re-sampled
    max_settle_drift_m: float = 0.06  # an object that slid or rolled further than this while settling is re-sampled
    max_penetration_m: float = 0.004  # object-object penetration beyond this after settling: re-sampled
    max_spawn_attempts: int = 20  # re-sampling rounds before reset gives up (SceneSpawnError)
    # --- divergence detection (a NaN or exploding simulation makes the trial invalid, not failed) ---
    max_body_speed_m_s: float = 20.0  # no body in a grasp trial moves this fast unless the solver exploded
    max_body_distance_m: float = 5.0  # bodies further than this from the table centre have exploded away
    health_check_every_steps: int = 50  # divergence is checked this often while stepping (and after every blocking call)
    # --- the gripper's home pose (wrist frame = URDF root `palm`; approach = palm +y) ---
    home_xyz_m: tuple[float, float, float] = (0.5, 0.0, 0.75)  # above the table, outside the head camera's view
    home_approach_down: bool = True  # palm +y pointing to world -z at home
    # --- domain randomization of what the camera cannot see (hal.sim.regime; sources in docs/regime.md) ---
    regime: str = "nominal"  # "nominal" (draws nothing: the scenes as before) or "realistic"

    def __post_init__(self) -> None:
        check_range("timestep_s", self.timestep_s, 1e-4, 0.02)
        for name in ("solver_position_iterations", "solver_velocity_iterations", "max_spawn_attempts", "held_out_shape_every",
                     "health_check_every_steps"):
            v = getattr(self, name)
            check_int(name, v, low=1)
        check_positive("contact_offset_m", self.contact_offset_m)
        check_range("gravity_m_s2", self.gravity_m_s2, 0.0, 20.0)
        _check_vec("table_size_m", self.table_size_m, 3)
        if min(self.table_size_m) <= 0:
            raise ConfigError("table_size_m", "must be positive")
        _check_vec("table_center_xy_m", self.table_center_xy_m, 2)
        check_range("table_friction", self.table_friction, 0.0, 5.0)
        check_range("floor_below_table_m", self.floor_below_table_m, self.table_size_m[2], self.max_body_distance_m / 2)
        if (not isinstance(self.n_objects, tuple) or len(self.n_objects) != 2 or not all(isinstance(n, int) for n in self.n_objects)
                or not 1 <= self.n_objects[0] <= self.n_objects[1] <= 12):
            raise ConfigError("n_objects", f"must be (low, high) integers with 1 <= low <= high <= 12, got {self.n_objects!r}")
        _check_vec("spawn_center_xy_m", self.spawn_center_xy_m, 2)
        _check_vec("spawn_half_extent_xy_m", self.spawn_half_extent_xy_m, 2)
        check_positive("spawn_clearance_m", self.spawn_clearance_m, allow_zero=True)
        if not self.families:
            raise ConfigError("families", "at least one object family is needed")
        for f in (*self.families, *self.held_out_families):
            check_choice("families", f, FAMILIES)
        check_choice("split", self.split, SPLITS)
        if self.split == "train" and set(self.families) <= set(self.held_out_families):
            raise ConfigError("held_out_families", "every family is held out: the train split has nothing to draw")
        _check_interval("mass_scale_kg", self.mass_scale_kg)
        _check_interval("object_friction", self.object_friction)
        if self.objects_dir is not None and (not isinstance(self.objects_dir, str) or not self.objects_dir):
            raise ConfigError("objects_dir", f"must be a folder path or None, got {self.objects_dir!r}")
        if self.objects_split is not None:
            check_choice("objects_split", self.objects_split, SPLITS)
        if not isinstance(self.mix_library, bool):
            raise ConfigError("mix_library", f"must be a bool, got {self.mix_library!r}")
        if self.mix_library and self.objects_dir is None:
            raise ConfigError("mix_library", "mixes file objects into the library's: it needs objects_dir", hint="give objects_dir")
        check_choice("regime", self.regime, REGIME_NAMES)
        for name in ("settle_s", "rest_speed_m_s", "max_settle_drift_m", "max_penetration_m", "max_body_speed_m_s",
                     "max_body_distance_m"):
            check_positive(name, getattr(self, name))
        _check_vec("home_xyz_m", self.home_xyz_m, 3)

    @property
    def table_top_z_m(self) -> float:
        return 0.0


@dataclass(frozen=True, kw_only=True)
class SimGripperConfig:
    """The simulated Robotiq 3-Finger gripper: command semantics of the real one, an honest simple underactuation model.

    Approximation (documented in :mod:`hal.sim.gripper`): one actuator count per finger advances toward the requested count at
    the commanded speed; each phalanx joint is a PD drive toward the published free-motion angle of that count under a torque
    limit set by the commanded force. A blocked proximal phalanx hands its deficit to the medial joint (the finger wraps);
    the count stops (the motor stalls, object detected) once the proximal and medial phalanges are both blocked.
    """

    name: str = "sim-3f"  # identity in logs and errors
    activation_mode: GripperMode = GripperMode.BASIC  # the mode an activation leaves the gripper in (as RobotiqConfig)
    activation_time_s: float = 1.0  # simulated time of an activation (the real 3F sweeps its fingers for a few seconds)
    mode_change_time_s: float = 0.6  # simulated time of a mode change (palm joints move)
    full_stroke_fast_s: float = 1.2  # 0 -> 255 at speed 255 (3F data sheet: 22..110 mm/s finger speed)
    full_stroke_slow_s: float = 6.0  # 0 -> 255 at speed 0
    proximal_torque_nm: tuple[float, float] = (0.4, 3.0)  # joint_1 torque limit at force 0 and 255 (fingertip ~4..30 N)
    distal_torque_ratio: float = 0.5  # joint_2 / joint_3 torque limits relative to joint_1's
    opposed_finger_torque_ratio: float = 2.0  # finger A opposes B and C together: twice their torque balances the grasp
    scissor_torque_nm: float = 10.0
    stiffness_nm_per_rad: float = 100.0  # PD stiffness of the finger joints; stiffness * stall_error_rad exceeds any torque limit
    damping_nm_s_per_rad: float = 2.0
    free_error_rad: float = 0.05  # tracking error below this is free motion (no contact)
    stall_error_rad: float = 0.15  # tracking error above this means the phalanx is blocked
    at_target_counts: float = 1.0  # |actual - requested| below this is "at the requested position"
    control_period_steps: int = 4  # physics steps per control update (125 Hz at dt 1/500; the real 3F updates at 200 Hz)
    finger_friction: float = 1.5  # rubber pads (sim-facts: finger friction around 1 to 2)
    max_force: int = 255  # commands above these counts are clipped (and the clip logged), e.g. to protect fragile objects
    max_speed: int = 255

    def __post_init__(self) -> None:
        for name in ("activation_time_s", "mode_change_time_s", "full_stroke_fast_s", "full_stroke_slow_s", "distal_torque_ratio",
                     "opposed_finger_torque_ratio",
                     "scissor_torque_nm", "stiffness_nm_per_rad", "damping_nm_s_per_rad", "free_error_rad", "stall_error_rad",
                     "at_target_counts", "finger_friction"):
            check_positive(name, getattr(self, name))
        if not isinstance(self.activation_mode, GripperMode):
            raise ConfigError("activation_mode", f"must be a GripperMode, got {self.activation_mode!r}")
        if self.full_stroke_fast_s > self.full_stroke_slow_s:
            raise ConfigError("full_stroke_fast_s", "must not exceed full_stroke_slow_s")
        _check_interval("proximal_torque_nm", self.proximal_torque_nm)
        if self.free_error_rad >= self.stall_error_rad:
            raise ConfigError("free_error_rad", "must be below stall_error_rad")
        if self.stiffness_nm_per_rad * self.stall_error_rad < self.proximal_torque_nm[1] * max(1.0, self.opposed_finger_torque_ratio):
            raise ConfigError("stiffness_nm_per_rad", "stiffness * stall_error_rad must reach the largest torque limit")
        check_int("control_period_steps", self.control_period_steps, low=1)
        for name in ("max_force", "max_speed"):
            v = getattr(self, name)
            check_int(name, v, low=0, high=255)


@dataclass(frozen=True, kw_only=True)
class SimArmConfig:
    """The wrist as a floating base pulled along a straight path by a 6-DoF PD drive (a stand-in for the arm's controller)."""

    name: str = "sim-arm"
    linear_stiffness_n_per_m: float = 5e4  # PD drive from the path target to the palm (sim-facts: 2e4 held a 50 cm lift)
    linear_damping_n_s_per_m: float = 1.5e3
    linear_force_limit_n: float = 1e4
    angular_stiffness_nm_per_rad: float = 2e3
    angular_damping_nm_s_per_rad: float = 1e2
    angular_force_limit_nm: float = 1e4
    max_speed_m_s: float = 1.0  # commands above this are clipped (and logged)
    angular_speed_rad_s: float = 1.5  # orientation changes along a path at this rate
    position_tolerance_m: float = 0.003  # move_to returns once the palm is this close to the goal...
    angle_tolerance_rad: float = 0.02  # ...and this close in orientation
    settle_timeout_s: float = 0.5  # simulated time allowed after the path for the palm to come within tolerance
    workspace_min_m: tuple[float, float, float] = (-0.2, -0.8, -0.05)  # goals outside this box raise ConfigError
    workspace_max_m: tuple[float, float, float] = (1.2, 0.8, 1.2)
    control_period_steps: int = 4  # path targets at 125 Hz (the velocity target carries the drive between updates)

    def __post_init__(self) -> None:
        for name in ("linear_stiffness_n_per_m", "linear_damping_n_s_per_m", "linear_force_limit_n", "angular_stiffness_nm_per_rad",
                     "angular_damping_nm_s_per_rad", "angular_force_limit_nm", "max_speed_m_s", "angular_speed_rad_s",
                     "position_tolerance_m", "angle_tolerance_rad", "settle_timeout_s"):
            check_positive(name, getattr(self, name))
        _check_vec("workspace_min_m", self.workspace_min_m, 3)
        _check_vec("workspace_max_m", self.workspace_max_m, 3)
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise ConfigError("workspace_min_m", "must be below workspace_max_m on every axis")
        check_int("control_period_steps", self.control_period_steps, low=1)


@dataclass(frozen=True, kw_only=True)
class SimTactileConfig:
    """Simulated TakkTile taxels: contact force on each taxel's patch -> kPa -> MPL115A2 raw counts -> the real array logic.

    The chain, per cell: ``p = ambient + preload + drift + transmission * F_patch / patch_area + noise`` (kPa), then the
    MPL115A2 compensation run backwards with the cell's own coefficients and die temperature to Padc/Tadc counts, rounded
    to integers and clipped at the converter's rails. Those counts go through the same processing as a real array's (tare,
    drift tracking, contact detection; a cell pressed past 115 kPa reads as an overloaded contact, clipped).
    """

    name: str = "sim-takktile"
    layout: str | None = None  # taxel layout JSON; None = the shipped default (the same file the real reader uses)
    sample_rate_hz: float = 100.0  # TakkTile-USB delivers about 100 Hz to the host
    coefficient_seed: int = 7  # per-cell factory coefficients (hal.takktile.mpl115a2.make_cell_coefficients)
    patch_length_m: float = 0.008  # along the strip: the 8 mm cell pitch (each cell owns its pitch of the pad)
    patch_width_m: float = 0.008  # across the strip: the TakkTile cell's rubber footprint
    pad_tolerance_m: float = 0.004  # contact points within this distance of the pad plane count as pad contacts
    contact_spread_m: float = 0.002  # the rubber spreads a point load over at least this radius
    touching_within_m: float = 0.001  # contact points closer than this outline a contact patch even without force
    transmission: float = 0.15  # fraction of the pad pressure that reaches the barometer through the rubber: 2.3 kPa per N
    # pressed on one cell's patch, so a cell overloads near 5 N (12 kPa of headroom above its baseline) and the 1 kPa
    # contact threshold is about 0.4 N; a flat pad pressed with 20 N over 10 cm^2 reads about 3 kPa per cell
    ambient_kpa: float = 101.325
    preload_kpa: tuple[float, float] = (1.0, 3.0)  # per-cell rubber preload over ambient, drawn once per device
    temperature_c: float = 25.0
    temperature_spread_c: float = 0.5  # per-cell die temperature spread, drawn once per device
    temperature_noise_c: float = 0.05  # per-sample die temperature noise
    noise_kpa: float = 0.1  # white noise before quantisation (one Padc count is about 0.15 kPa), as the TakkTile emulator
    drift_kpa_per_sqrt_s: float = 0.02  # random-walk baseline drift (temperature, rubber creep)
    dead_cells: tuple[str, ...] = ()  # taxel names that never answer (fault injection; their `present` is False)
    tare_frames_on_reset: int = 20  # after every world reset the array is tared on this many frames of the free pads
    # the real array logic (tare, drift tracking, contact detection, saturation): the same config the TakkTile reader uses
    processing: ProcessingConfig = field(default_factory=ProcessingConfig)

    def __post_init__(self) -> None:
        for name in ("sample_rate_hz", "patch_length_m", "patch_width_m", "pad_tolerance_m", "transmission", "ambient_kpa"):
            check_positive(name, getattr(self, name))
        for name in ("contact_spread_m", "touching_within_m", "noise_kpa", "drift_kpa_per_sqrt_s", "temperature_spread_c",
                     "temperature_noise_c"):
            check_positive(name, getattr(self, name), allow_zero=True)
        _check_interval("preload_kpa", self.preload_kpa, positive=False)
        check_range("temperature_c", self.temperature_c, -40.0, 105.0)
        check_range("ambient_kpa", self.ambient_kpa, 50.0, 115.0)
        check_int("tare_frames_on_reset", self.tare_frames_on_reset, low=0)
        if not isinstance(self.processing, ProcessingConfig):
            raise ConfigError("processing", "must be a hal.takktile.processing.ProcessingConfig")


@dataclass(frozen=True, kw_only=True)
class SimCameraConfig:
    """A depth camera with a real camera's intrinsics (default: RealSense D435 depth aligned to colour, 640x480)."""

    name: str = "sim-d435"
    width: int = 640
    height: int = 480
    fx: float = 615.0  # D435 colour stream at 640x480 (depth aligned to colour), typical factory values
    fy: float = 615.0
    cx: float = 320.0
    cy: float = 240.0
    near_m: float = 0.05  # render clip planes
    far_m: float = 10.0
    min_depth_m: float = 0.28  # D435 minimum range at 640x480: nearer pixels are invalid (no stereo match)
    max_depth_m: float = 3.0  # beyond this the D435's returns are unreliable: invalid
    mount: str = "head"  # "head": fixed in the world at eye/target; "wrist": rigidly on the palm at T_wrist_camera
    eye_m: tuple[float, float, float] = (0.05, 0.0, 0.65)  # head camera: a robot's head behind the table...
    target_m: tuple[float, float, float] = (0.5, 0.0, 0.0)  # ...looking at the spawn area
    wrist_offset_m: tuple[float, float, float] = (0.0, -0.04, 0.07)  # wrist camera position in the palm frame
    noise: str = "d435"  # "none" or "d435" (the documented model in hal.sim.camera)
    noise_seed: int = 0
    rgb: bool = True  # also render colour into DepthFrame.rgb

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            check_int(name, v, low=16, high=4096)
        for name in ("fx", "fy", "near_m", "far_m", "min_depth_m", "max_depth_m"):
            check_positive(name, getattr(self, name))
        check_range("cx", self.cx, 0.0, float(self.width))
        check_range("cy", self.cy, 0.0, float(self.height))
        if self.near_m >= self.far_m or self.min_depth_m >= self.max_depth_m:
            raise ConfigError("near_m/far_m", "near must be below far and min_depth_m below max_depth_m")
        check_choice("mount", self.mount, ("head", "wrist"))
        check_choice("noise", self.noise, ("none", "d435"))
        for name in ("eye_m", "target_m", "wrist_offset_m"):
            _check_vec(name, getattr(self, name), 3)
