"""The SAPIEN world every simulated device shares: table, lights, procedural objects, the 3-Finger hand, stepping and checks.

One :class:`SimWorld` lives for many trials. :meth:`SimWorld.reset` builds a fresh SAPIEN scene from a seed (a fresh PhysX
scene makes replay bit-identical; the renderer and its compiled shaders are process-wide and survive resets, so only the
first picture of a process pays the ~4 s shader compile). Devices (:mod:`hal.sim.gripper`, ``arm``, ``tactile``, ``camera``)
take the world as a dependency, register control hooks that run between physics steps, and re-bind to the new scene through
reset hooks, so the same device objects serve every trial.

Frames: the world frame is the robot base frame with its origin on the table top, z up. The hand's root link ``palm`` is the
project's wrist frame (approach = palm +y). Time: ``world.time_s`` is simulated seconds since the last reset; every blocking
device call advances it, and device timeouts are in simulated seconds.

Scene sampling (the paper: a random set of objects at random stable poses on the table): objects are drawn from the
:class:`~hal.sim.objects.ObjectLibrary`, given a random rest orientation and yaw, placed without overlapping footprints and
dropped a few millimetres onto the table. After settling, objects that fell off, still move, slid or rolled away, or
interpenetrate are re-sampled and the scene is rebuilt, all from the same seed's random stream, so a seed always gives the
same scene. A NaN or exploding simulation raises :class:`SimulationDivergedError` (the trial is invalid, not failed). A
collision-only floor ``floor_below_table_m`` under the table catches what the hand knocks off (a failed grasp, not an
exploded simulation); it is never rendered, so the depth images are those of a table in free space.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hal.errors import DeviceInitError, DeviceOperationError
from hal.geometry import Pose, make_pose, matrix_to_quat_wxyz, quat_wxyz_to_matrix, rot_z
from hal.layout import TaxelLayout, description_path, load_layout
from hal.sim.config import SimArmConfig, SimWorldConfig
from hal.sim.mesh_objects import FileObjectLibrary, MeshObjectSpec, MixedLibrary, attach_mesh_shapes, object_source
from hal.sim.objects import ObjectLibrary, ObjectSpec
from hal.sim.regime import ObjectDraw, SceneDraw, draw_object, draw_scene, get_regime
from hal.sim.sapien_setup import import_sapien

log = logging.getLogger(__name__)

R_APPROACH_DOWN: NDArray[np.float64] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # palm +y -> world -z
HAND_COLLISION_BIT = 1 << 30  # collision group 2 bit shared by the hand's shapes (no self-collision)
TABLE = -1  # "other" index of the table in contact records
OTHER = -2  # anything else that is not the hand


class SimulationDivergedError(DeviceOperationError):
    """The physics produced NaN or exploded (bodies too fast or too far): the trial is invalid, not a failed grasp."""


class SceneSpawnError(DeviceInitError):
    """No valid scene could be sampled within ``max_spawn_attempts`` re-sampling rounds."""


def pose_to_matrix(p: Any) -> Pose:
    """sapien.Pose -> 4x4."""
    return make_pose(quat_wxyz_to_matrix(p.q), p.p)


def matrix_to_pose(sapien: Any, T: NDArray[np.float64]) -> Any:
    return sapien.Pose(np.asarray(T[:3, 3], dtype=np.float32), np.asarray(matrix_to_quat_wxyz(T[:3, :3]), dtype=np.float32))


@dataclass
class SimObject:
    """An object in the current scene."""

    index: int
    spec: ObjectSpec
    entity: Any
    body: Any  # PhysxRigidDynamicComponent
    spawn_pose: Pose  # as dropped
    render_part: dict[int, int] = field(default_factory=dict)  # render shape per_scene_id -> part index
    rest_pose: Pose | None = None  # after settling
    physical: ObjectDraw | None = None  # the regime's draw (mass, centre of mass, friction); None: the spec's own

    def pose(self) -> Pose:
        """T_world_object now."""
        return pose_to_matrix(self.entity.pose)

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.spec.to_dict())
        d["index"] = self.index
        d["rest_pose"] = None if self.rest_pose is None else np.round(self.rest_pose, 6).tolist()
        if self.physical is not None:  # only under a randomizing regime, so nominal records stay as they were
            d["physical"] = {"mass_kg": round(self.physical.mass_kg, 4), "friction": round(self.physical.friction, 3),
                             "com_offset_m": np.round(self.physical.com_offset_m, 5).tolist()}
        return d


@dataclass(frozen=True)
class GripperContact:
    """One contact point between a hand link and something else, in the world frame."""

    link: str
    other: int  # object index, TABLE or OTHER
    point_world: NDArray[np.float64]
    force_on_link_n: NDArray[np.float64]  # contact force the other body applies to the link (N)
    normal_force_n: float  # its magnitude along the contact normal (>= 0)
    separation_m: float = 0.0  # PhysX separation (negative: penetration)


@dataclass
class HandRig:
    """The hand articulation in the current scene, with name maps the devices use."""

    articulation: Any
    palm: Any  # root link component (the wrist frame)
    drive: Any  # 6-DoF PD drive from the world to the palm (the arm)
    links: dict[str, Any]
    joints: dict[str, Any]
    qindex: dict[str, int]  # joint name -> index in articulation.qpos
    link_ids: dict[int, str]  # entity per_scene_id -> link name
    T_link_taxel: NDArray[np.float64]  # (N, 4, 4) in layout order
    taxel_link: tuple[str, ...]  # link of each taxel

    def qpos(self) -> NDArray[np.float64]:
        return np.asarray(self.articulation.get_qpos(), dtype=np.float64)

    def wrist_pose(self) -> Pose:
        return pose_to_matrix(self.palm.entity_pose)

    def link_pose(self, name: str) -> Pose:
        return pose_to_matrix(self.links[name].entity_pose)


@dataclass(frozen=True)
class SceneInfo:
    seed: int
    attempts: int
    resampled: int  # objects re-sampled because they fell, moved, rolled away or interpenetrated
    objects: tuple[dict[str, Any], ...]

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "attempts": self.attempts, "resampled": self.resampled, "objects": list(self.objects)}


Placement = ObjectSpec | tuple[ObjectSpec, NDArray[np.float64]]


class SimWorld:
    """A SAPIEN scene reused across trials: ``reset(seed)``, ``step(n)``, object poses, hand contacts, health checks."""

    def __init__(self, config: SimWorldConfig | None = None, *, library: ObjectLibrary | None = None,
                 layout: TaxelLayout | None = None) -> None:
        self.config = config if config is not None else SimWorldConfig()
        c = self.config
        # the regime (hal.sim.regime): its catalog ranges shape the library; its per-scene draws are made in reset
        self.regime = get_regime(c.regime)
        self._mass_range_kg = c.mass_scale_kg if self.regime.mass_range_kg is None else self.regime.mass_range_kg
        friction_range = c.object_friction if self.regime.object_friction is None else self.regime.object_friction
        self.library: ObjectLibrary | FileObjectLibrary | MixedLibrary = library if library is not None else ObjectLibrary(
            families=c.families, held_out_families=c.held_out_families, held_out_shape_every=c.held_out_shape_every,
            split=c.split, mass_range_kg=self._mass_range_kg, friction_range=friction_range,
        )
        if library is None and c.objects_dir is not None:  # a lab's object files (hal.sim.mesh_objects), alone or mixed
            self.library = object_source(c.objects_dir, split=c.objects_split or c.split, held_out_every=c.held_out_shape_every,
                                         library=self.library, mix=c.mix_library)
        self.regime_draw: SceneDraw | None = None  # this scene's hand and camera draws; None under an identity regime
        self._draw_seed: int | None = None  # the seed of the scene being built (per-object draws are keyed on it)
        self.layout = layout if layout is not None else load_layout()
        self.sapien = import_sapien()
        self._configure_physx()
        self.scene: Any = None
        self.hand: HandRig | None = None
        self.objects: list[SimObject] = []
        self.seed: int | None = None
        self.info: SceneInfo | None = None
        self.time_s = 0.0
        self.steps = 0
        self._hooks: list[tuple[int, Callable[[], None]]] = []
        self._reset_hooks: list[Callable[[], None]] = []
        self._entity_object: dict[int, int] = {}
        self._table_id = -1
        self._closed = False
        self._hand_builder: Any = None
        self._hand_frames: dict[str, tuple[str, Pose]] = {}

    # --- lifecycle -------------------------------------------------------------------------------------------------------

    def __str__(self) -> str:
        return f"SimWorld(seed={self.seed}, objects={len(self.objects)}, t={self.time_s:.3f}s)"

    @property
    def dt(self) -> float:
        return self.config.timestep_s

    def _configure_physx(self) -> None:
        c = self.config
        px = self.sapien.physx
        px.set_body_config(solver_position_iterations=c.solver_position_iterations,
                           solver_velocity_iterations=c.solver_velocity_iterations)
        px.set_shape_config(contact_offset=c.contact_offset_m, rest_offset=0.0)
        px.set_scene_config(gravity=np.array([0.0, 0.0, -c.gravity_m_s2], dtype=np.float32), enable_tgs=c.enable_tgs,
                            enable_enhanced_determinism=c.enhanced_determinism)

    def add_hook(self, fn: Callable[[], None], *, every_steps: int = 1) -> None:
        """Run ``fn`` before every ``every_steps``-th physics step (device controllers). Hooks survive resets."""
        self._hooks.append((max(1, int(every_steps)), fn))

    def remove_hook(self, fn: Callable[[], None]) -> None:
        self._hooks = [(n, f) for n, f in self._hooks if f != fn]

    def add_reset_hook(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` after every reset, once the new scene has settled (devices re-bind to the new scene)."""
        self._reset_hooks.append(fn)

    def remove_reset_hook(self, fn: Callable[[], None]) -> None:
        self._reset_hooks = [f for f in self._reset_hooks if f != fn]

    def require_scene(self) -> None:
        if self.scene is None or self.hand is None:
            raise DeviceOperationError("the world has no scene yet", device=str(self), hint="call world.reset(seed) first")

    def close(self) -> None:
        self.scene = None
        self.hand = None
        self.objects = []
        self._closed = True

    # --- building --------------------------------------------------------------------------------------------------------

    def _new_scene(self) -> Any:
        sapien = self.sapien
        self._configure_physx()  # PhysX's defaults are process-wide: apply this world's before every new scene
        if self.config.render:
            scene = sapien.Scene()
            scene.set_ambient_light([0.35, 0.35, 0.35])
            scene.add_directional_light([0.3, 0.4, -1.0], [0.9, 0.9, 0.85], shadow=False)
            scene.add_point_light([0.3, -0.4, 1.2], [0.6, 0.6, 0.6])
        else:
            scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
        scene.set_timestep(self.config.timestep_s)
        return scene

    def _build_table(self, scene: Any) -> None:
        sapien = self.sapien
        c = self.config
        sx, sy, sz = c.table_size_m
        mat = sapien.physx.PhysxMaterial(c.table_friction, c.table_friction, 0.0)
        entity = sapien.Entity()
        entity.name = "table"
        body = sapien.physx.PhysxRigidStaticComponent()
        body.attach(sapien.physx.PhysxCollisionShapeBox(half_size=np.array([sx / 2, sy / 2, sz / 2], dtype=np.float32), material=mat))
        entity.add_component(body)
        if c.render:
            rb = sapien.render.RenderBodyComponent()
            rb.attach(sapien.render.RenderShapeBox(np.array([sx / 2, sy / 2, sz / 2], dtype=np.float32),
                                                   sapien.render.RenderMaterial(base_color=[0.55, 0.45, 0.35, 1.0], roughness=0.9)))
            entity.add_component(rb)
        entity.set_pose(sapien.Pose([c.table_center_xy_m[0], c.table_center_xy_m[1], -sz / 2]))
        scene.add_entity(entity)
        self._table_id = entity.per_scene_id
        floor = sapien.Entity()
        floor.name = "floor"
        fb = sapien.physx.PhysxRigidStaticComponent()
        fb.attach(sapien.physx.PhysxCollisionShapePlane(material=mat))  # the plane's normal is its local +x
        floor.add_component(fb)
        floor.set_pose(sapien.Pose([0.0, 0.0, -c.floor_below_table_m], [0.7071068, 0.0, -0.7071068, 0.0]))  # +x -> +z
        scene.add_entity(floor)

    def _object_draw(self, index: int, spec: ObjectSpec) -> ObjectDraw | None:
        """The regime's properties of the object in slot ``index`` of this scene (None: the spec's own, nominal)."""
        if self.regime.is_identity or self._draw_seed is None:
            return None
        pts = spec.surface_points()
        return draw_object(self.regime, self._draw_seed, index, catalog_mass_kg=spec.mass_kg, catalog_friction=spec.friction,
                           half_extent_m=(pts.max(axis=0) - pts.min(axis=0)) / 2.0, mass_range_kg=self._mass_range_kg)

    def _build_object(self, scene: Any, index: int, spec: ObjectSpec, T: Pose) -> SimObject:
        sapien = self.sapien
        draw = self._object_draw(index, spec)
        friction = spec.friction if draw is None else draw.friction
        mass_kg = spec.mass_kg if draw is None else draw.mass_kg
        mat = sapien.physx.PhysxMaterial(friction, friction, 0.0)
        entity = sapien.Entity()
        entity.name = f"obj{index}:{spec.name}"
        body = sapien.physx.PhysxRigidDynamicComponent()
        density = mass_kg / max(spec.volume_m3, 1e-9)
        render = sapien.render.RenderBodyComponent() if self.config.render else None
        shapes_parts: list[tuple[Any, int]] = []
        if isinstance(spec, MeshObjectSpec):  # a file object: convex hulls and one triangle mesh per part (it has no primitives)
            shapes_parts = attach_mesh_shapes(sapien, spec, body, render, mat, lambda k: _material(sapien, spec, k), mass_kg=mass_kg)
        for part_index, prim in () if isinstance(spec, MeshObjectSpec) else spec.primitives:  # a file object's are its hulls
            local = matrix_to_pose(sapien, prim.pose)
            if prim.kind == "box":
                half = np.asarray(prim.size, dtype=np.float32)
                shape = sapien.physx.PhysxCollisionShapeBox(half_size=half, material=mat)
                vis = sapien.render.RenderShapeBox(half, _material(sapien, spec, part_index)) if render is not None else None
                axis_fix = None
            elif prim.kind == "sphere":
                shape = sapien.physx.PhysxCollisionShapeSphere(radius=prim.size[0], material=mat)
                vis = sapien.render.RenderShapeSphere(prim.size[0], _material(sapien, spec, part_index)) if render is not None else None
                axis_fix = None
            elif prim.kind in ("cylinder", "capsule"):
                cls_c = (sapien.physx.PhysxCollisionShapeCylinder if prim.kind == "cylinder" else sapien.physx.PhysxCollisionShapeCapsule)
                shape = cls_c(radius=prim.size[0], half_length=prim.size[1], material=mat)
                if render is not None:
                    cls_r = sapien.render.RenderShapeCylinder if prim.kind == "cylinder" else sapien.render.RenderShapeCapsule
                    vis = cls_r(prim.size[0], prim.size[1], _material(sapien, spec, part_index))
                else:
                    vis = None
                axis_fix = sapien.Pose(q=[math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0])  # SAPIEN's axis is x; ours z
            else:
                verts, tris = prim.mesh()
                shape = sapien.physx.PhysxCollisionShapeConvexMesh(vertices=verts, scale=np.ones(3, dtype=np.float32), material=mat)
                if render is not None:
                    normals = _vertex_normals(verts, tris)
                    vis = sapien.render.RenderShapeTriangleMesh(verts, tris, normals, np.zeros((len(verts), 2), dtype=np.float32),
                                                                _material(sapien, spec, part_index))
                else:
                    vis = None
                axis_fix = None
            shape_pose = local if axis_fix is None else local * axis_fix
            shape.set_local_pose(shape_pose)
            shape.set_density(density)
            body.attach(shape)
            if vis is not None and render is not None:
                vis.set_local_pose(shape_pose)
                render.attach(vis)
                shapes_parts.append((vis, part_index))
        if draw is not None and np.any(draw.com_offset_m):  # the mass was computed from the shapes at attach: move its centre
            cm = body.cmass_local_pose
            body.set_cmass_local_pose(sapien.Pose(np.asarray(cm.p, dtype=np.float64) + draw.com_offset_m, cm.q))
        entity.add_component(body)
        if render is not None:
            entity.add_component(render)
        entity.set_pose(matrix_to_pose(sapien, T))
        scene.add_entity(entity)
        obj = SimObject(index=index, spec=spec, entity=entity, body=body, spawn_pose=T.copy(), physical=draw)
        obj.render_part = {int(vis.per_scene_id): part for vis, part in shapes_parts}
        return obj

    def _build_hand(self, scene: Any) -> HandRig:
        sapien = self.sapien
        path = description_path(self.layout.urdf)  # each taxel layout names the URDF that carries its frames
        if self._hand_builder is None:  # parse once per world; the builder builds into each new scene
            loader = scene.create_urdf_loader()
            loader.fix_root_link = False
            loader.set_material(1.5, 1.5, 0.0)
            try:
                builder = loader.load_file_as_articulation_builder(str(path))
            except (RuntimeError, ValueError, OSError) as exc:
                raise DeviceInitError(f"SAPIEN could not load the gripper URDF {path}: {exc}") from exc
            frames = self._strip_frame_links(builder, path.name)
            if not self.config.render:
                for link_builder in builder.link_builders:
                    link_builder.visual_records = []  # a physics-only scene must hold no visual shapes
            self._hand_builder, self._hand_frames = builder, frames
        builder, frames = self._hand_builder, self._hand_frames
        builder.set_scene(scene)
        try:
            art = builder.build(fix_root_link=False)
        except (RuntimeError, ValueError) as exc:
            raise DeviceInitError(f"SAPIEN could not build the gripper from {path}: {exc}") from exc
        art.set_name("robotiq_3f")
        links = {link.name: link for link in art.get_links()}
        for link in links.values():
            link.disable_gravity = True  # the arm carries the hand; only the held object's weight loads the wrist drive
            if not self.config.hand_self_collision:
                for shape in link.get_collision_shapes():  # SAPIEN: shapes sharing a bit of group 2 never collide
                    groups = shape.get_collision_groups()
                    groups[2] |= HAND_COLLISION_BIT
                    shape.set_collision_groups(groups)
        joints = {j.name: j for j in art.get_active_joints()}
        qindex = {j.name: i for i, j in enumerate(art.get_active_joints())}
        palm = art.get_root()
        T_home = self.home_pose()
        art.set_root_pose(matrix_to_pose(sapien, T_home))
        art.set_qpos(np.zeros(art.dof, dtype=np.float32))
        a = SimArmConfig()
        drive = sapien.physx.PhysxDriveComponent(palm)
        drive.set_pose_in_child(sapien.Pose())
        drive.set_pose_in_parent(sapien.Pose())
        palm.entity.add_component(drive)
        for ax in ("x", "y", "z"):
            getattr(drive, f"set_drive_property_{ax}")(a.linear_stiffness_n_per_m, a.linear_damping_n_s_per_m, a.linear_force_limit_n)
        drive.set_drive_property_slerp(a.angular_stiffness_nm_per_rad, a.angular_damping_nm_s_per_rad, a.angular_force_limit_nm)
        drive.set_drive_target(matrix_to_pose(sapien, T_home))
        for j in joints.values():
            j.set_drive_properties(100.0, 2.0, 1.0)
            j.set_drive_target(0.0)
        taxel_T = []
        taxel_link = []
        for t in self.layout.taxels:
            parent, T_parent_taxel = frames[t.name]
            if parent != t.link or t.link not in links:
                raise DeviceInitError(f"taxel frame {t.name} hangs on {parent} in {path.name}, the layout says {t.link}")
            taxel_T.append(T_parent_taxel)
            taxel_link.append(t.link)
        link_ids = {int(link.entity.per_scene_id): name for name, link in links.items()}
        return HandRig(articulation=art, palm=palm, drive=drive, links=links, joints=joints, qindex=qindex, link_ids=link_ids,
                       T_link_taxel=np.stack(taxel_T), taxel_link=tuple(taxel_link))

    def _strip_frame_links(self, builder: Any, urdf_name: str) -> dict[str, tuple[str, Pose]]:
        """Take the massless frame links (taxels, tool) out of the articulation: 31 leaf links that only carry frames would
        more than double the articulation's size and its cost per step. Returns {frame: (parent link, T_parent_frame)}."""
        wanted = set(self.layout.names()) | {"tool"}
        frames: dict[str, tuple[str, Pose]] = {}
        keep = []
        for b in builder.link_builders:
            if b.name not in wanted:
                keep.append(b)
                continue
            jr = b.joint_record
            if jr.joint_type != "fixed" or b.parent is None or b.collision_records:
                raise DeviceInitError(f"frame link {b.name} in {urdf_name} must be a fixed leaf without collision geometry")
            T = pose_to_matrix(jr.pose_in_parent) @ np.linalg.inv(pose_to_matrix(jr.pose_in_child))
            frames[b.name] = (b.parent.name, T)
        missing = [n for n in self.layout.names() if n not in frames]
        if missing:
            raise DeviceInitError(f"taxel frames {missing[:3]}... of layout {self.layout.layout_id} are not in {urdf_name}")
        stripped = {id(b) for b in builder.link_builders if b.name in frames}
        for b in keep:
            if b.parent is not None and id(b.parent) in stripped:
                raise DeviceInitError(f"link {b.name} in {urdf_name} hangs on the frame link {b.parent.name}")
        for i, b in enumerate(keep):
            b.index = i
        builder.link_builders = keep
        return frames

    def home_pose(self) -> Pose:
        R = R_APPROACH_DOWN if self.config.home_approach_down else np.eye(3)
        return make_pose(R, self.config.home_xyz_m)

    # --- reset -----------------------------------------------------------------------------------------------------------

    def reset(self, seed: int, *, objects: Sequence[Placement] | None = None, n_objects: int | None = None) -> SceneInfo:
        """Build a new scene for ``seed``: objects sampled from the library (or the given specs, optionally with their
        T_world_object), settled and checked; the hand at home. Returns what was built. Same seed, same scene."""
        if self._closed:
            raise DeviceOperationError("the world is closed", device=str(self))
        c = self.config
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x5EED])
        self._draw_seed = int(seed)  # the regime's own stream: the scene's rng above draws exactly as without a regime
        self.regime_draw = None if self.regime.is_identity else draw_scene(self.regime, int(seed))
        fixed: list[tuple[ObjectSpec, Pose | None]] = []
        if objects is not None:
            for item in objects:
                if isinstance(item, tuple):
                    fixed.append((item[0], np.asarray(item[1], dtype=np.float64)))
                else:
                    fixed.append((item, None))
        if objects is None:
            count = int(rng.integers(c.n_objects[0], c.n_objects[1] + 1)) if n_objects is None else int(n_objects)
            wanted: list[tuple[ObjectSpec | None, Pose | None]] = [(None, None)] * count
        else:
            wanted = list(fixed)
        placements: list[tuple[ObjectSpec, Pose]] = []
        kept: list[tuple[ObjectSpec | None, Pose | None]] = []
        resampled = 0
        for spec, T in wanted:
            if spec is not None and T is not None and self._intersects(spec, T, placements):
                log.debug("seed %d: %s given intersecting an earlier object: re-sampled", seed, spec.name)
                T = None
                resampled += 1
            placed = self._place(rng, spec, T, placements)
            if placed is None:
                log.debug("seed %d: no room for another object; the scene keeps %d", seed, len(placements))
                continue
            placements.append(placed)
            kept.append((spec, T))
        if not placements:
            raise SceneSpawnError(f"seed {seed}: no object fits the spawn area", device=str(self),
                                  hint="enlarge spawn_half_extent_xy_m")
        wanted = kept
        for attempt in range(1, c.max_spawn_attempts + 1):
            self._build(placements)
            bad = self._settle_and_check()
            if not bad:
                break
            if attempt == c.max_spawn_attempts:
                raise SceneSpawnError(f"seed {seed}: objects {bad} would not come to rest after {attempt} rounds",
                                      device=str(self), hint="enlarge the spawn area or lower n_objects")
            log.debug("seed %d round %d: re-sampling objects %s", seed, attempt, bad)
            keep = [p for i, p in enumerate(placements) if i not in bad]
            for i in sorted(bad):
                spec_i, T_i = wanted[i]
                if T_i is not None:  # an explicitly posed object that cannot rest there: let it be placed freely
                    wanted[i] = (spec_i, None)
                new = self._place(rng, spec_i, None, keep)
                if new is None and spec_i is None:
                    new = self._place(rng, None, None, [])  # nothing fits beside the others: any object, alone-fitting
                if new is None:
                    raise SceneSpawnError(f"seed {seed}: object {i} cannot be re-sampled", device=str(self))
                keep.insert(i, new)
                resampled += 1
            placements = keep
        self.hand = self._build_hand(self.scene)
        self.seed = int(seed)
        self.time_s = 0.0
        self.steps = 0
        for obj in self.objects:
            obj.rest_pose = obj.pose()
        self.info = SceneInfo(seed=int(seed), attempts=attempt, resampled=resampled, objects=tuple(o.to_dict() for o in self.objects))
        for fn in list(self._reset_hooks):
            fn()
        return self.info

    @staticmethod
    def _intersects(spec: ObjectSpec, T: Pose, placed: Sequence[tuple[ObjectSpec, Pose]]) -> bool:
        """Whether ``spec`` at ``T`` overlaps any placed object (footprint circles and height ranges)."""
        z_low, centre, radius, height = spec.rested_extent(T[:3, :3])
        z0 = T[2, 3] + z_low
        for other, To in placed:
            zl_o, c_o, r_o, h_o = other.rested_extent(To[:3, :3])
            z0_o = To[2, 3] + zl_o
            apart_z = z0 >= z0_o + h_o or z0_o >= z0 + height
            if not apart_z and np.linalg.norm(T[:2, 3] + centre - To[:2, 3] - c_o) < radius + r_o:
                return True
        return False

    def _place(self, rng: np.random.Generator, spec: ObjectSpec | None, T: Pose | None,
               placed: Sequence[tuple[ObjectSpec, Pose]]) -> tuple[ObjectSpec, Pose] | None:
        """A spec and drop pose whose footprint keeps clear of ``placed``; None when none fits (the scene gets fewer objects)."""
        c = self.config
        if T is not None and spec is not None:
            return spec, T
        circles = []
        for other, To in placed:
            _, centre, r_o, _ = other.rested_extent(To[:3, :3])
            circles.append((To[:2, 3] + centre, r_o))
        for _ in range(20):
            s = spec if spec is not None else self.library.sample(rng)
            R = rot_z(float(rng.uniform(0.0, 2.0 * math.pi))) @ s.rest_rotations[int(rng.integers(len(s.rest_rotations)))]
            z_low, centre, radius, _ = s.rested_extent(R)
            for _ in range(30):
                xy = np.asarray(c.spawn_center_xy_m) + rng.uniform(-1.0, 1.0, 2) * np.asarray(c.spawn_half_extent_xy_m)
                if all(np.linalg.norm(xy - cxy) >= radius + r_o + c.spawn_clearance_m for cxy, r_o in circles):
                    origin = xy - centre
                    return s, make_pose(R, (origin[0], origin[1], -z_low + 0.003))
        return None

    def _build(self, placements: Sequence[tuple[ObjectSpec, Pose]]) -> None:
        """A fresh scene with the table and the objects; the hand is added after the objects have settled."""
        scene = self._new_scene()
        self._build_table(scene)
        self.objects = [self._build_object(scene, i, spec, T) for i, (spec, T) in enumerate(placements)]
        self._entity_object = {int(o.entity.per_scene_id): o.index for o in self.objects}
        self.hand = None
        self.scene = scene
        self.time_s = 0.0
        self.steps = 0

    def _settle_and_check(self) -> set[int]:
        c = self.config
        n = max(1, int(round(c.settle_s / c.timestep_s)))
        for _ in range(n):
            self.scene.step()
        bad: set[int] = set()
        tx, ty = c.table_center_xy_m
        sx, sy, _ = c.table_size_m
        for o in self.objects:
            T = o.pose()
            p = T[:3, 3]
            v = np.asarray(o.body.linear_velocity, dtype=np.float64)
            if not (np.all(np.isfinite(T)) and np.all(np.isfinite(v))):
                bad.add(o.index)
                continue
            fell = p[2] < -0.02 or abs(p[0] - tx) > sx / 2 or abs(p[1] - ty) > sy / 2
            moving = float(np.linalg.norm(v)) > c.rest_speed_m_s
            drift = float(np.linalg.norm(p[:2] - o.spawn_pose[:2, 3])) > c.max_settle_drift_m
            if fell or moving or drift:
                bad.add(o.index)
        for ct in self.scene.get_contacts():
            a = self._entity_object.get(int(ct.bodies[0].entity.per_scene_id))
            b = self._entity_object.get(int(ct.bodies[1].entity.per_scene_id))
            if a is None or b is None:
                continue
            if min(float(pt.separation) for pt in ct.points) < -c.max_penetration_m:
                bad.add(max(a, b))
        return bad

    # --- stepping --------------------------------------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps, running the device hooks; checks for divergence as it goes."""
        self.require_scene()
        every = self.config.health_check_every_steps
        scene = self.scene
        hooks = self._hooks
        for _ in range(int(n)):
            k = self.steps
            for period, fn in hooks:
                if k % period == 0:
                    fn()
            scene.step()
            self.steps = k + 1
            self.time_s = self.steps * self.config.timestep_s
            if self.steps % every == 0:
                self.check_health()

    def step_for(self, seconds: float) -> None:
        self.step(max(0, int(round(seconds / self.config.timestep_s))))

    def step_until(self, done: Callable[[], bool], *, timeout_s: float, check_every_steps: int = 5) -> bool:
        """Step until ``done()`` is true (checked every few steps) or ``timeout_s`` simulated seconds pass. Returns done."""
        end = self.time_s + timeout_s
        while self.time_s < end - 1e-12:
            if done():
                return True
            self.step(check_every_steps)
        return bool(done())

    def check_health(self) -> None:
        """Raise SimulationDivergedError when any body's pose or velocity is NaN or beyond the configured limits."""
        self.require_scene()
        c = self.config
        center = np.array([c.table_center_xy_m[0], c.table_center_xy_m[1], 0.0])
        assert self.hand is not None
        checks: list[tuple[str, Any]] = [(o.entity.name, o.body) for o in self.objects]
        checks.append(("palm", self.hand.palm))
        for name, body in checks:
            p = np.asarray(body.entity_pose.p, dtype=np.float64)
            v = np.asarray(body.linear_velocity, dtype=np.float64)
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
                raise SimulationDivergedError(f"{name}: NaN in pose or velocity at t={self.time_s:.3f}s", device=str(self))
            if float(np.linalg.norm(v)) > c.max_body_speed_m_s:
                raise SimulationDivergedError(f"{name}: speed {np.linalg.norm(v):.1f} m/s exceeds {c.max_body_speed_m_s} m/s "
                                              f"at t={self.time_s:.3f}s (the solver exploded)", device=str(self))
            if float(np.linalg.norm(p - center)) > c.max_body_distance_m:
                raise SimulationDivergedError(f"{name}: {np.linalg.norm(p - center):.1f} m from the table at t={self.time_s:.3f}s",
                                              device=str(self))
        q = self.hand.qpos()
        if not np.all(np.isfinite(q)):
            raise SimulationDivergedError(f"hand joint angles are NaN at t={self.time_s:.3f}s", device=str(self))

    # --- queries ---------------------------------------------------------------------------------------------------------

    def object_poses(self) -> list[Pose]:
        self.require_scene()
        return [o.pose() for o in self.objects]

    def object_index_of_entity(self, per_scene_id: int) -> int | None:
        return self._entity_object.get(int(per_scene_id))

    def hand_contacts(self, *, min_normal_force_n: float = 0.0, touching_within_m: float | None = None) -> list[GripperContact]:
        """Every contact point of the last physics step between a hand link and another body that carries force.

        With ``touching_within_m``, points that carry no force but are at most that far apart are returned too (PhysX spreads
        a face contact's force over its patch corners unevenly; the corners without force still outline the patch)."""
        self.require_scene()
        assert self.hand is not None
        dt = self.config.timestep_s
        link_ids = self.hand.link_ids
        out: list[GripperContact] = []
        for ct in self.scene.get_contacts():
            id0 = int(ct.bodies[0].entity.per_scene_id)
            id1 = int(ct.bodies[1].entity.per_scene_id)
            l0, l1 = link_ids.get(id0), link_ids.get(id1)
            if (l0 is None) == (l1 is None):
                continue  # not a hand contact, or the hand touching itself
            if l0 is not None:
                link, other_id, sign = l0, id1, 1.0
            else:
                assert l1 is not None
                link, other_id, sign = l1, id0, -1.0
            other = self._entity_object.get(other_id, TABLE if other_id == self._table_id else OTHER)
            for pt in ct.points:
                imp = np.asarray(pt.impulse, dtype=np.float64)
                sep = float(pt.separation)
                if not np.any(imp) and (touching_within_m is None or sep > touching_within_m):
                    continue
                f = sign * imp / dt
                fn = abs(float(np.dot(f, np.asarray(pt.normal, dtype=np.float64))))
                if fn < min_normal_force_n:
                    continue
                out.append(GripperContact(link=link, other=other, point_world=np.asarray(pt.position, dtype=np.float64),
                                          force_on_link_n=f, normal_force_n=fn, separation_m=sep))
        # PhysX orders contact pairs by memory address: sort, so that a seed gives the same list (and sums) every time
        out.sort(key=lambda c: (c.link, c.other, *c.point_world.tolist(), c.normal_force_n))
        return out

    def taxel_poses(self) -> NDArray[np.float64]:
        """(N, 4, 4) T_world_taxel of every taxel in layout order, from the simulated links."""
        self.require_scene()
        assert self.hand is not None
        cache: dict[str, Pose] = {}
        out = np.empty((len(self.hand.taxel_link), 4, 4))
        for i, link in enumerate(self.hand.taxel_link):
            if link not in cache:
                cache[link] = self.hand.link_pose(link)
            out[i] = cache[link] @ self.hand.T_link_taxel[i]
        return out


def _material(sapien: Any, spec: ObjectSpec, part_index: int) -> Any:
    r, g, b = spec.parts[part_index].color
    return sapien.render.RenderMaterial(base_color=[r, g, b, 1.0], roughness=0.6)


def _vertex_normals(verts: NDArray[np.float32], tris: NDArray[np.uint32]) -> NDArray[np.float32]:
    centre = verts.mean(axis=0)
    n = verts - centre
    return np.asarray(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9), dtype=np.float32)


__all__ = ["GripperContact", "HandRig", "OTHER", "R_APPROACH_DOWN", "SceneInfo", "SceneSpawnError", "SimObject", "SimWorld",
           "SimulationDivergedError", "TABLE", "matrix_to_pose", "pose_to_matrix"]
