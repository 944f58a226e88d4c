"""Simulation regimes: domain randomization of what the camera cannot see (``nominal`` or ``realistic``).

The paper-era simulator fails too rarely for touch to matter: its objects are light, its pads grip hard, centres of mass sit
where the shape puts them and the camera pose is exact. A regime draws, per scene, the physical properties a depth image
does not show, so grasps fail after closing for the reasons real ones do. One name selects it everywhere
(``SimWorldConfig.regime``; ``vtgrasp collect|sim|daemon --regime``, ``benchmarks/bench_runtime.py --regime``):

- ``nominal``: today's simulator, unchanged. It draws nothing and touches nothing, so a seed gives bit-for-bit the scenes,
  frames and outcomes it gave before regimes existed.
- ``realistic``: the ranges below, each with its source (the same table is in ``docs/regime.md``; sources collected in
  ``shared/reference/realism-facts.md``). Where no source exists the choice is ours and the comment says why.

The draws come from their own random stream, seeded by the scene seed (and the object's slot for per-object draws), so they
never shift the streams that sample the scene: a seed gives the same objects in the same places under either regime, and
the same draws every time. The draws are applied at small hook points: object mass, centre of mass and friction when the
world builds an object (:mod:`hal.sim.world`), pad friction, actuator force and speed in the gripper (:mod:`hal.sim.gripper`),
hand-eye and depth errors in the camera (:mod:`hal.sim.camera`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hal.errors import ConfigError
from hal.geometry import Pose, make_pose, rpy_to_matrix

REGIME_STREAM = 0x4E617  # salt of the regime's random stream (kept apart from the scene's 0x5EED and the camera's noise)
# The sim gripper's torque limits (SimGripperConfig.proximal_torque_nm, 0.4 .. 3.0 N m) are documented as about 4 .. 30 N at
# the fingertip: a 0.1 m lever. Forces in newtons below are converted to joint torques with it.
FINGERTIP_LEVER_M = 0.1


def _interval(name: str, value: object, lo: float, hi: float) -> None:
    if (not isinstance(value, tuple) or len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise ConfigError(name, f"must be a (low, high) tuple of two numbers, got {value!r}")
    if not lo <= value[0] <= value[1] <= hi:
        raise ConfigError(name, f"must satisfy {lo} <= low <= high <= {hi}, got {value!r}",
                          hint="give the range as (low, high)")


def _sigma(name: str, value: object, hi: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= hi:
        raise ConfigError(name, f"must be a number in [0, {hi}], got {value!r}")


@dataclass(frozen=True, kw_only=True)
class RegimeConfig:
    """What a regime randomizes. Every field's identity value (None, (1, 1), 0) leaves that property as the world's
    config sets it; ``nominal`` is all identities. Ranges are uniform unless the comment says log-uniform."""

    name: str
    # --- objects: drawn per object and scene (applied in hal.sim.world when the object is built) ---
    # catalog masses are clipped into this range instead of SimWorldConfig.mass_scale_kg (None: the world's range)
    mass_range_kg: tuple[float, float] | None = None
    mass_scale: tuple[float, float] = (1.0, 1.0)  # each object's mass x U[low, high] per scene, then clipped into the range
    # the centre of mass moves by U[-f, f] x the object's half extent along each of its axes (contents, heavy heads)
    com_offset_fraction: float = 0.0
    # catalog frictions are drawn in this range instead of SimWorldConfig.object_friction (None: the world's range)
    object_friction: tuple[float, float] | None = None
    friction_scale: tuple[float, float] = (1.0, 1.0)  # each object's friction x U[low, high] per scene
    # --- gripper: drawn per scene (applied in hal.sim.gripper) ---
    pad_friction: tuple[float, float] | None = None  # pad friction U[low, high] instead of SimGripperConfig.finger_friction
    force_gain: tuple[float, float] = (1.0, 1.0)  # actuator force x logU[low, high]: the force a command really gives
    speed_gain: tuple[float, float] = (1.0, 1.0)  # finger speed x logU[low, high]
    # the gained force stays in the gripper's documented range (fingertip newtons, converted at FINGERTIP_LEVER_M);
    # None: no clip. Speeds always stay within SimGripperConfig's stroke times (the 3F's 22 .. 110 mm/s).
    fingertip_force_range_n: tuple[float, float] | None = None
    # --- camera: drawn per scene (applied in hal.sim.camera) ---
    hand_eye_translation_sigma_m: float = 0.0  # the reported camera pose is off by N(0, sigma) per axis...
    hand_eye_rotation_sigma_rad: float = 0.0  # ...and turned by N(0, sigma) about each axis (a calibration's residual)
    depth_scale_sigma: float = 0.0  # depth x (1 + N(0, sigma)): the depth unit's scale error
    depth_offset_sigma_m: float = 0.0  # depth + N(0, sigma): its offset

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("regime.name", "must be a non-empty string")
        if self.mass_range_kg is not None:
            _interval("regime.mass_range_kg", self.mass_range_kg, 1e-3, 20.0)
        _interval("regime.mass_scale", self.mass_scale, 0.05, 20.0)
        _sigma("regime.com_offset_fraction", self.com_offset_fraction, 0.9)
        if self.object_friction is not None:
            _interval("regime.object_friction", self.object_friction, 0.0, 5.0)
        _interval("regime.friction_scale", self.friction_scale, 0.0, 10.0)
        if self.pad_friction is not None:
            _interval("regime.pad_friction", self.pad_friction, 0.0, 5.0)
        _interval("regime.force_gain", self.force_gain, 0.05, 20.0)
        _interval("regime.speed_gain", self.speed_gain, 0.05, 20.0)
        if self.fingertip_force_range_n is not None:
            _interval("regime.fingertip_force_range_n", self.fingertip_force_range_n, 0.1, 500.0)
        _sigma("regime.hand_eye_translation_sigma_m", self.hand_eye_translation_sigma_m, 0.05)
        _sigma("regime.hand_eye_rotation_sigma_rad", self.hand_eye_rotation_sigma_rad, 0.2)
        _sigma("regime.depth_scale_sigma", self.depth_scale_sigma, 0.1)
        _sigma("regime.depth_offset_sigma_m", self.depth_offset_sigma_m, 0.05)

    @property
    def is_identity(self) -> bool:
        """True when the regime changes nothing (then the world draws nothing and applies nothing)."""
        return (self.mass_range_kg is None and self.mass_scale == (1.0, 1.0) and self.com_offset_fraction == 0.0
                and self.object_friction is None and self.friction_scale == (1.0, 1.0) and self.pad_friction is None
                and self.force_gain == (1.0, 1.0) and self.speed_gain == (1.0, 1.0) and self.fingertip_force_range_n is None
                and self.hand_eye_translation_sigma_m == 0.0 and self.hand_eye_rotation_sigma_rad == 0.0
                and self.depth_scale_sigma == 0.0 and self.depth_offset_sigma_m == 0.0)


NOMINAL = RegimeConfig(name="nominal")

# The sources of every number: docs/regime.md (one table) and shared/reference/realism-facts.md.
REALISTIC = RegimeConfig(
    name="realistic",
    mass_range_kg=(0.03, 1.13),  # YCB objects (Calli et al. 2015): 0.03 .. 1.13 kg (bleach bottle); the sponge's 6 g is an outlier
    mass_scale=(0.5, 1.5),  # OpenAI in-hand manipulation 2018, Table 1: masses x U[0.5, 1.5]
    # no source for COM offsets: our choice. A quarter of the half extent covers a bottle a third full lying on its side
    # or a tool's heavy head, and keeps every rest pose stable (the COM stays inside the footprint)
    com_offset_fraction=0.25,
    # engineering tables (static friction): polypropylene 0.35-0.45, polycarbonate 0.40-0.65, ABS 0.60-0.75,
    # glass 0.5-0.7: the plastics and glass of household objects span 0.35 .. 0.75
    object_friction=(0.35, 0.75),
    friction_scale=(0.7, 1.3),  # OpenAI 2018, Table 1: friction x U[0.7, 1.3] (dust, moisture, wear)
    # worn rubber pads: no source for rubber on plastic or glass (natural rubber is 1.0-4.0, "varies widely"); our choice is
    # OpenAI's x[0.7, 1.3] about 1.0. PhysX averages the two materials, so pad-object friction spans about 0.45 .. 1.1 with
    # a median near 0.75, where grasp-analysis toolkits put it (0.7-0.8; Dex-Net uses 0.5)
    pad_friction=(0.7, 1.3),
    force_gain=(0.75, 1.5),  # OpenAI 2018, Table 1: actuator gains x logU[0.75, 1.5]
    speed_gain=(0.75, 1.5),  # the same actuator gains for the finger speed (then held within the 3F's 22 .. 110 mm/s)
    fingertip_force_range_n=(15.0, 60.0),  # Robotiq 3-Finger manual: force setting 15 .. 60 N
    # no source collected for hand-eye residuals: our choice, a careful checkerboard calibration's few millimetres and a few
    # tenths of a degree (about 3 mm at the table from the head camera's 0.65 m); Tobin et al. 2017's 1.5 cm is an upper bound
    hand_eye_translation_sigma_m=0.002,
    hand_eye_rotation_sigma_rad=math.radians(0.3),
    # D4xx depth: the data sheet allows 2 % absolute error at 2 m (not in the reference file: check); a calibrated unit at
    # 0.6 m does better, so our choice is a 0.5 % scale and a 1 mm offset per scene
    depth_scale_sigma=0.005,
    depth_offset_sigma_m=0.001,
)

REGIMES: dict[str, RegimeConfig] = {r.name: r for r in (NOMINAL, REALISTIC)}
REGIME_NAMES: tuple[str, ...] = tuple(REGIMES)


def get_regime(name: str | RegimeConfig) -> RegimeConfig:
    """The regime called ``name`` (or ``name`` itself when it is already a RegimeConfig)."""
    if isinstance(name, RegimeConfig):
        return name
    try:
        return REGIMES[name]
    except (KeyError, TypeError):
        raise ConfigError("regime", f"unknown regime {name!r}", hint=f"use one of {list(REGIME_NAMES)}") from None


@dataclass(frozen=True)
class ObjectDraw:
    """One object's physical properties in one scene."""

    mass_kg: float
    com_offset_m: NDArray[np.float64]  # (3,) shift of the centre of mass in the object frame
    friction: float


@dataclass(frozen=True)
class SceneDraw:
    """One scene's draws for the hand and the camera."""

    pad_friction: float | None  # None: the gripper config's
    force_gain: float
    speed_gain: float
    T_camera_reported: Pose  # T_true_reported: the camera reports T_world_camera_true @ this (hand-eye error)
    depth_scale: float
    depth_offset_m: float


def _log_uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi)))) if hi > lo else float(lo)


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def draw_scene(regime: RegimeConfig, seed: int) -> SceneDraw:
    """The hand and camera draws of scene ``seed`` (the same every time)."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, REGIME_STREAM, 0])
    pad = None if regime.pad_friction is None else _uniform(rng, regime.pad_friction)
    force = _log_uniform(rng, regime.force_gain)
    speed = _log_uniform(rng, regime.speed_gain)
    t = rng.normal(0.0, 1.0, 3) * regime.hand_eye_translation_sigma_m
    r = rng.normal(0.0, 1.0, 3) * regime.hand_eye_rotation_sigma_rad
    T = make_pose(rpy_to_matrix(float(r[0]), float(r[1]), float(r[2])), t)
    scale = 1.0 + float(rng.normal()) * regime.depth_scale_sigma
    offset = float(rng.normal()) * regime.depth_offset_sigma_m
    return SceneDraw(pad_friction=pad, force_gain=force, speed_gain=speed, T_camera_reported=T, depth_scale=scale,
                     depth_offset_m=offset)


def draw_object(regime: RegimeConfig, seed: int, slot: int, *, catalog_mass_kg: float, catalog_friction: float,
                half_extent_m: NDArray[np.float64], mass_range_kg: tuple[float, float]) -> ObjectDraw:
    """The properties of the object in slot ``slot`` of scene ``seed``: its catalog mass and friction (the object
    library's, already drawn in the regime's ranges) scaled, and its centre of mass moved within its half extent."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, REGIME_STREAM, 1, int(slot)])
    mass = float(np.clip(catalog_mass_kg * _uniform(rng, regime.mass_scale), *mass_range_kg))
    f = regime.com_offset_fraction
    offset = rng.uniform(-f, f, 3) * np.asarray(half_extent_m, dtype=np.float64) if f > 0 else np.zeros(3)
    friction = float(catalog_friction * _uniform(rng, regime.friction_scale))
    return ObjectDraw(mass_kg=mass, com_offset_m=offset, friction=friction)


def clip_torque(regime: RegimeConfig, torque_nm: float) -> float:
    """A joint_1 torque limit held within the regime's fingertip force range (unchanged when it has none)."""
    if regime.fingertip_force_range_n is None:
        return torque_nm
    lo, hi = regime.fingertip_force_range_n
    return float(min(max(torque_nm, lo * FINGERTIP_LEVER_M), hi * FINGERTIP_LEVER_M))


__all__ = ["FINGERTIP_LEVER_M", "NOMINAL", "REALISTIC", "REGIMES", "REGIME_NAMES", "ObjectDraw", "RegimeConfig", "SceneDraw",
           "clip_torque", "draw_object", "draw_scene", "get_regime"]
