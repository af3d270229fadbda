"""World builder: a MuJoCo model (MjSpec) of a scenario's home and its NAO-sized robots.

Static world (group 0, contype 1): textured floors, walls, furniture and objects. Robots:
a root body on the floor moved by three velocity actuators (slide x, slide y, hinge yaw)
carrying an invisible collision cylinder (group 3, seen by sonar rays, not by cameras); a
torso with gait joints (bob, sway, pitch) held by position servos; a head with HeadYaw and
HeadPitch servos carrying ``CameraTop`` exactly where :func:`shared.robot_model.camera_in_base`
puts it. Floors do not collide with anything (the base does not need them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from services.sim import catalogue, textures
from shared.robot_model import NAO, R_HEAD_OPTICAL, NaoGeometry
from shared.scenario import Scenario, SceneObject

WORLD_GROUP = 0  # static home geoms
ROBOT_VISUAL_GROUP = 1  # rendered, ignored by sonar rays
ROBOT_COLLISION_GROUP = 3  # not rendered, hit by sonar rays and other robots
SONAR_GEOMGROUP = np.array([1, 0, 0, 1, 0, 0], dtype=np.uint8)

# Object shapes (metres). Sizes fit SceneObject.radius_m.
FIRE_SIZE_M = (0.4, 0.5)  # width, flame height
BOTTLE_RADIUS_M, BOTTLE_HALF_LEN_M = 0.035, 0.11
PLATE_RADIUS_M, PLATE_HALF_THICK_M = 0.12, 0.008
RED_BOX_HALF_M = (0.17, 0.17, 0.08)
TOY_HALF_M = (0.075, 0.075, 0.075)
BOOK_HALF_M = (0.11, 0.08, 0.02)


@dataclass
class RobotIndex:
    """MuJoCo ids and addresses of one robot (filled after compiling)."""

    id: str
    start: tuple[float, float, float]
    body: int = -1  # root body (collision cylinder); sonar rays exclude it
    qpos: dict[str, int] = field(default_factory=dict)  # joint name → qpos address
    dof: dict[str, int] = field(default_factory=dict)  # joint name → dof address
    act: dict[str, int] = field(default_factory=dict)  # joint name → actuator id
    camera: int = -1
    imu_site: int = -1
    gyro_adr: int = -1
    accel_adr: int = -1
    geoms: set[int] = field(default_factory=set)


@dataclass
class World:
    model: mujoco.MjModel
    robots: dict[str, RobotIndex]
    fire_geoms: list[int]  # flame geoms whose material flickers
    fire_materials: list[int]  # prebuilt flame material ids
    objects: list[SceneObject]


ROBOT_JOINTS = ("x", "y", "yaw", "bob", "sway", "pitch", "head_yaw", "head_pitch")


def _quat_yaw(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _mat_quat(r: np.ndarray) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(r, float).ravel())
    return q.tolist()


class _Materials:
    """Textures are uploaded once; materials (repeat, uniform mapping) are made per use.

    Why per use: on boxes MuJoCo maps a 2D texture over each face (``texuniform`` only works
    for planes), so a wall needs its own repeat count to keep bricks a realistic size."""

    def __init__(self, spec: mujoco.MjSpec):
        self.spec = spec
        self.textures: set[str] = set()
        self.materials: dict[tuple, str] = {}

    def texture(self, name: str, img: np.ndarray) -> str:
        if name not in self.textures:
            h, w, c = img.shape
            tex = self.spec.add_texture(
                name=f"tex_{name}",
                type=mujoco.mjtTexture.mjTEXTURE_2D,
                width=w,
                height=h,
                nchannel=c,
            )
            tex.data = np.ascontiguousarray(img).tobytes()
            self.textures.add(name)
        return f"tex_{name}"

    def material(
        self,
        tex: str,
        img: np.ndarray | None = None,
        repeat=(1.0, 1.0),
        uniform: bool = False,
        emission: float = 0.0,
        specular: float = 0.1,
        name: str | None = None,
        alpha: float = 1.0,
    ) -> str:
        rep = (round(max(repeat[0], 0.05), 2), round(max(repeat[1], 0.05), 2))
        key = (tex, rep, uniform, emission, specular)
        if name is None and key in self.materials:
            return self.materials[key]
        tname = self.texture(tex, img if img is not None else textures.surface(tex))
        mname = name or f"mat_{tex}_{len(self.materials)}"
        mat = self.spec.add_material(name=mname)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tname
        mat.texrepeat = list(rep)
        mat.texuniform = uniform
        mat.emission = emission
        mat.specular = specular
        mat.rgba = [1.0, 1.0, 1.0, alpha]  # alpha < 1: drawn blended, so RGBA texels can be clear
        self.materials[key] = mname
        return mname


TILE_M = 1.0  # one texture tile covers about 1 m of wall, furniture or floor


def _static(geom, material: str | None = None, rgba=None) -> None:
    geom.group = WORLD_GROUP
    geom.contype, geom.conaffinity = 1, 0  # only robots (conaffinity 1) collide with it
    if material:
        geom.material = material
    if rgba is not None:
        geom.rgba = list(rgba)


def _add_home(spec: mujoco.MjSpec, sc: Scenario, mats: _Materials) -> None:
    wb = spec.worldbody

    for room in sc.rooms:
        for k, (x0, y0, x1, y1) in enumerate(room.rects):  # an L-shaped room: two planes
            g = wb.add_geom(
                name=f"floor/{room.name}" + (f"/{k}" if k else ""),
                type=mujoco.mjtGeom.mjGEOM_PLANE,
                pos=[(x0 + x1) / 2, (y0 + y1) / 2, 0.0],
                size=[(x1 - x0) / 2, (y1 - y0) / 2, 0.5],
            )
            _static(
                g, mats.material(room.floor_texture, repeat=(1 / TILE_M, 1 / TILE_M), uniform=True)
            )
            g.contype, g.conaffinity = 0, 0
    for i, w in enumerate(sc.walls):
        (ax, ay), (bx, by) = w.start_m, w.end_m
        length = math.hypot(bx - ax, by - ay)
        g = wb.add_geom(
            name=f"wall/{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[(ax + bx) / 2, (ay + by) / 2, w.height_m / 2],
            size=[length / 2 + w.thickness_m / 2, w.thickness_m / 2, w.height_m / 2],
            quat=_quat_yaw(math.atan2(by - ay, bx - ax)),
        )
        _static(g, mats.material(w.texture, repeat=(length / TILE_M, w.height_m / TILE_M)))
    for f in sc.furniture:
        g = wb.add_geom(
            name=f"furniture/{f.name}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[f.center_m[0], f.center_m[1], f.size_m[2] / 2],
            size=[s / 2 for s in f.size_m],
            quat=_quat_yaw(math.radians(f.yaw_deg)),
        )
        lx, ly, lz = f.size_m
        _static(g, mats.material(f.texture, repeat=(max(lx, ly) / TILE_M, lz / TILE_M)))


def _add_objects(
    spec: mujoco.MjSpec, sc: Scenario, flicker_frames: int, mats: _Materials
) -> list[str]:
    """Objects as static geoms; returns the names of the flame geoms."""
    wb = spec.worldbody
    flames: list[str] = []
    fire_mats = [
        mats.material(
            f"flame{k}",
            textures.flame(k),
            emission=0.8,
            specular=0.0,
            name=f"mat_flame{k}",
            alpha=0.99,
        )
        for k in range(flicker_frames)
    ]
    cloth = mats.material("red_cloth", textures.red_cloth(), repeat=(1, 1), specular=0.05)
    for o in sc.objects:
        x, y = o.center_m
        yaw = math.radians(o.yaw_deg)
        k = o.scale
        if o.kind == "fire":
            w, h = FIRE_SIZE_M[0] * k, FIRE_SIZE_M[1] * o.intensity
            base = wb.add_geom(
                name=f"object/{o.name}/embers",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[x, y, 0.03],
                size=[w / 2, w / 2, 0.03],
                quat=_quat_yaw(yaw),
            )
            _static(base, rgba=(0.15, 0.07, 0.03, 1))
            for j, a in enumerate((0.0, math.pi / 2)):  # two crossed flame sheets
                g = wb.add_geom(
                    name=f"object/{o.name}/flame{j}",
                    type=mujoco.mjtGeom.mjGEOM_BOX,
                    pos=[x, y, 0.06 + h / 2],
                    size=[w / 2, 0.01, h / 2],
                    quat=_quat_yaw(yaw + a),
                )
                _static(g, fire_mats[0])
                flames.append(g.name)
        elif o.kind == "red_box":
            _box(wb, o, RED_BOX_HALF_M, material=cloth)
        elif o.kind == "bottle":
            r, half = BOTTLE_RADIUS_M * k, BOTTLE_HALF_LEN_M * k
            if o.lying:  # axis horizontal along yaw: rotate the z axis onto (cos, sin, 0)
                quat, z = _mat_quat(_yaw_lie(yaw)), r
            else:
                quat, z = [1.0, 0, 0, 0], half
            g = wb.add_geom(
                name=f"object/{o.name}",
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                pos=[x, y, z],
                size=[r, half, 0],
                quat=quat,
            )
            _static(g, rgba=(*(o.rgb or (0.1, 0.3, 0.9)), o.alpha))
        elif o.kind == "plate":
            _plate(wb, o)
        elif o.kind == "toy":
            _box(wb, o, TOY_HALF_M, rgba=(0.95, 0.85, 0.1, 1))
        elif o.kind == "book":
            _box(wb, o, BOOK_HALF_M, rgba=(0.1, 0.4, 0.2, 1))
        elif o.kind in CLUTTER_HALF_M:
            _box(wb, o, CLUTTER_HALF_M[o.kind], rgba=(*(o.rgb or (0.5, 0.5, 0.5)), 1))
        elif o.kind in ("rug", "sweater", "poster"):
            if o.kind == "rug":
                img = catalogue.rug_texture(o.pattern or "stripes")
            elif o.kind == "sweater":
                img = catalogue.knit_texture(o.rgb or (0.8, 0.1, 0.1))
            else:
                img = catalogue.poster_texture(textures.flame(0))
            tex = f"{o.kind}_{o.name}"
            mat = mats.material(tex, img, repeat=(1, 1), specular=0.05, name=f"mat_{tex}")
            sizes = {"rug": RUG_HALF_M, "sweater": SWEATER_HALF_M, "poster": POSTER_HALF_M}
            hx, hy, hz = sizes[o.kind]
            z = POSTER_CENTRE_Z_M if o.kind == "poster" else hz
            g = wb.add_geom(
                name=f"object/{o.name}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[x, y, z],
                size=[hx * k, hy * k, hz if o.kind != "poster" else hz * k],
                quat=_quat_yaw(yaw),
            )
            _static(g, mat)
            if o.kind in ("rug", "sweater"):
                g.contype = 0  # walked over: no collision
        elif o.kind == "lampshade":
            _lamp(spec, wb, o)
    return flames


# Clutter, hard negatives (half sizes, metres; times SceneObject.scale).
CLUTTER_HALF_M = {"shoe": (0.14, 0.05, 0.05), "bag": (0.17, 0.08, 0.15), "cushion": RED_BOX_HALF_M}
RUG_HALF_M = (0.7, 0.45, 0.003)
SWEATER_HALF_M = (0.24, 0.18, 0.015)
POSTER_HALF_M = (0.4, 0.01, 0.3)  # along the wall, out of it, up
POSTER_CENTRE_Z_M = 0.6
LAMP_SHADE_Z_M, LAMP_SHADE_R_M, LAMP_SHADE_HALF_M = 0.62, 0.17, 0.12


def _box(wb, o: SceneObject, half, rgba=None, material: str | None = None) -> None:
    h = [v * o.scale for v in half]
    g = wb.add_geom(
        name=f"object/{o.name}",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[o.center_m[0], o.center_m[1], h[2]],
        size=h,
        quat=_quat_yaw(math.radians(o.yaw_deg)),
    )
    _static(g, material, rgba)


def _plate(wb, o: SceneObject) -> None:
    """A plate (flat disc) or a bowl (a deeper, narrower cylinder), with an optional second
    colour: a rim (the inner disc in the main colour, the outer ring in the second) or a
    centre spot."""
    x, y = o.center_m
    main = o.rgb or (0.96, 0.96, 0.94)
    second = o.rgb2 or main
    bowl = o.variant == "bowl"
    r = (0.085 if bowl else PLATE_RADIUS_M) * o.scale
    half = 0.03 if bowl else PLATE_HALF_THICK_M
    outer = second if o.pattern == "rim" else main
    g = wb.add_geom(
        name=f"object/{o.name}",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[x, y, half],
        size=[r, half, 0],
    )
    _static(g, rgba=(*outer, 1))
    if o.pattern in ("rim", "centre"):
        inner_r = r * (0.75 if o.pattern == "rim" else 0.4)
        g2 = wb.add_geom(
            name=f"object/{o.name}/pattern",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[x, y, 2 * half + 0.001],
            size=[inner_r, 0.001, 0],
        )
        _static(g2, rgba=(*(main if o.pattern == "rim" else second), 1))
        g2.contype = 0


def _lamp(spec: mujoco.MjSpec, wb, o: SceneObject) -> None:
    """A floor lamp: a grey base and pole and a shade glowing (emission) in its colour."""
    x, y = o.center_m
    base = wb.add_geom(
        name=f"object/{o.name}",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[x, y, 0.01],
        size=[0.15, 0.01, 0],
    )
    _static(base, rgba=(0.3, 0.3, 0.3, 1))
    pole = wb.add_geom(
        name=f"object/{o.name}/pole",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[x, y, LAMP_SHADE_Z_M / 2],
        size=[0.015, LAMP_SHADE_Z_M / 2, 0],
    )
    _static(pole, rgba=(0.35, 0.35, 0.35, 1))
    mat = spec.add_material(name=f"mat_lamp_{o.name}")
    mat.rgba = [*(o.rgb or (0.95, 0.5, 0.12)), 1.0]
    mat.emission = 0.6  # lit from inside
    mat.specular = 0.0
    shade = wb.add_geom(
        name=f"object/{o.name}/shade",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[x, y, LAMP_SHADE_Z_M + LAMP_SHADE_HALF_M],
        size=[LAMP_SHADE_R_M * o.scale, LAMP_SHADE_HALF_M, 0],
    )
    _static(shade, mat.name)


def _yaw_lie(yaw: float) -> np.ndarray:
    """Rotation whose z axis lies horizontally along ``yaw``."""
    z = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    x = np.array([0.0, 0.0, 1.0])
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _add_robot(spec: mujoco.MjSpec, rid: str, geom: NaoGeometry, color, fovy_deg: float) -> None:
    wb = spec.worldbody
    base = wb.add_body(name=f"{rid}/base")
    base.add_joint(name=f"{rid}/x", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    base.add_joint(name=f"{rid}/y", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0])
    base.add_joint(name=f"{rid}/yaw", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1])
    h = geom.height_m
    cyl = base.add_geom(
        name=f"{rid}/collision",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[0, 0, h / 2],
        size=[geom.body_radius_m, h / 2, 0],
        mass=3.6,
    )
    cyl.group = ROBOT_COLLISION_GROUP
    cyl.contype, cyl.conaffinity = 2, 3  # hits the static world (1) and other robots (2)
    cyl.friction = [0.3, 0.005, 0.0001]
    white, dark = (0.92, 0.92, 0.95, 1), (0.25, 0.25, 0.3, 1)
    for side in (1, -1):  # legs (visual)
        leg = base.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[0.035, 0.1, 0],
            pos=[0, 0.05 * side, 0.12],
            rgba=list(white),
            mass=0.0,
        )
        leg.group, leg.contype, leg.conaffinity = ROBOT_VISUAL_GROUP, 0, 0
        foot = base.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.08, 0.04, 0.015],
            pos=[0.02, 0.05 * side, 0.015],
            rgba=list(dark),
            mass=0.0,
        )
        foot.group, foot.contype, foot.conaffinity = ROBOT_VISUAL_GROUP, 0, 0
    torso = base.add_body(
        name=f"{rid}/torso",
        pos=[0, 0, geom.torso_height_m],
        mass=1.3,
        inertia=[0.01, 0.01, 0.01],
        gravcomp=1.0,
    )
    torso.add_joint(
        name=f"{rid}/bob", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1], armature=0.1
    )
    torso.add_joint(
        name=f"{rid}/sway", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[1, 0, 0], armature=0.01
    )
    torso.add_joint(
        name=f"{rid}/pitch", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0], armature=0.01
    )
    chest = torso.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.045, 0.085, 0.09],
        pos=[0, 0, 0],
        rgba=list(color),
        mass=0.0,
    )
    chest.group, chest.contype, chest.conaffinity = ROBOT_VISUAL_GROUP, 0, 0
    for side in (1, -1):  # arms
        arm = torso.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[0.025, 0.08, 0],
            pos=[0, 0.11 * side, -0.02],
            rgba=list(white),
            mass=0.0,
        )
        arm.group, arm.contype, arm.conaffinity = ROBOT_VISUAL_GROUP, 0, 0
    torso.add_site(name=f"{rid}/imu", pos=[0, 0, 0])
    pivot = geom.head_pivot_height_m - geom.torso_height_m
    head_y = torso.add_body(
        name=f"{rid}/head_yaw_link",
        pos=[0, 0, pivot],
        mass=0.1,
        inertia=[1e-4, 1e-4, 1e-4],
        gravcomp=1.0,
    )
    head_y.add_joint(
        name=f"{rid}/head_yaw",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 0, 1],
        armature=0.005,
        range=[-geom.head_yaw_limit_rad, geom.head_yaw_limit_rad],
    )
    head_p = head_y.add_body(name=f"{rid}/head", mass=0.4, inertia=[1e-3, 1e-3, 1e-3], gravcomp=1.0)
    head_p.add_joint(
        name=f"{rid}/head_pitch",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 1, 0],
        armature=0.005,
        range=[geom.head_pitch_min_rad, geom.head_pitch_max_rad],
    )
    skull = head_p.add_geom(
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.045, 0, 0],
        pos=[-0.005, 0, 0.05],
        rgba=list(white),
        mass=0.0,
    )
    skull.group, skull.contype, skull.conaffinity = ROBOT_VISUAL_GROUP, 0, 0
    # MuJoCo cameras look along -z with y up; the optical frame looks along +z with y down.
    r_cam = R_HEAD_OPTICAL @ np.diag([1.0, -1.0, -1.0])
    head_p.add_camera(
        name=f"{rid}/CameraTop",
        pos=list(geom.camera_offset_m),
        quat=_mat_quat(r_cam),
        fovy=fovy_deg,
    )  # degrees whatever compiler.degree says
    for name, kv in (("x", 300.0), ("y", 300.0), ("yaw", 8.0)):
        a = spec.add_actuator(
            name=f"{rid}/{name}", target=f"{rid}/{name}", trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        a.set_to_velocity(kv=kv)
    for name, kp in (
        ("bob", 4000.0),
        ("sway", 60.0),
        ("pitch", 60.0),
        ("head_yaw", 3.0),
        ("head_pitch", 3.0),
    ):
        a = spec.add_actuator(
            name=f"{rid}/{name}", target=f"{rid}/{name}", trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        a.set_to_position(kp=kp, dampratio=1.0)
    spec.add_sensor(
        name=f"{rid}/gyro",
        type=mujoco.mjtSensor.mjSENS_GYRO,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=f"{rid}/imu",
    )
    spec.add_sensor(
        name=f"{rid}/accelerometer",
        type=mujoco.mjtSensor.mjSENS_ACCELEROMETER,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=f"{rid}/imu",
    )


ROBOT_COLORS = [(0.9, 0.5, 0.1, 1), (0.2, 0.5, 0.9, 1), (0.3, 0.8, 0.3, 1), (0.8, 0.2, 0.7, 1)]


def build_spec(
    sc: Scenario,
    robot_ids: list[str],
    width: int,
    height: int,
    timestep_s: float,
    flicker_frames: int = 6,
    geom: NaoGeometry = NAO,
) -> tuple[mujoco.MjSpec, list[str]]:
    spec = mujoco.MjSpec()
    spec.modelname = sc.name
    spec.compiler.degree = False
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = max(width, 640)
    spec.visual.global_.offheight = max(height, 480)
    spec.visual.global_.fovy = geom.fovy_deg(width, height)
    spec.visual.quality.offsamples = 0  # no MSAA: it dominates render time on llvmpipe
    spec.visual.quality.shadowsize = 0
    # Coarser tessellation of spheres, capsules and cylinders, one quad per box face: llvmpipe's
    # cost is about linear in triangles, and the robots' round limbs dominated it (8 robots at
    # 160x120: 6.5 -> 2.7 ms per frame); images differ in < 0.1 % of pixels.
    spec.visual.quality.numslices = 16
    spec.visual.quality.numstacks = 8
    spec.visual.quality.numquads = 1
    spec.visual.map.znear = 0.001  # relative to the model extent: keeps near objects visible
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    mats = _Materials(spec)
    _add_home(spec, sc, mats)
    flames = _add_objects(spec, sc, flicker_frames, mats)
    hx0, hy0, hx1, hy1 = sc.home_bounds_m
    xs, ys = [hx0, hx1], [hy0, hy1]
    for dx, dy in ((0.3, 0.2), (-0.2, -0.3)):  # two directional lights, no shadows
        spec.worldbody.add_light(
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            castshadow=False,
            pos=[(min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2, 5.0],
            dir=[dx, dy, -1.0],
            diffuse=[0.4, 0.4, 0.4],
            specular=[0.05, 0.05, 0.05],
        )
    for i, rid in enumerate(robot_ids):
        _add_robot(
            spec, rid, geom, ROBOT_COLORS[i % len(ROBOT_COLORS)], geom.fovy_deg(width, height)
        )
    return spec, flames


def build_world(
    sc: Scenario,
    robot_ids: list[str],
    width: int = 320,
    height: int = 240,
    timestep_s: float = 0.005,
    flicker_frames: int = 6,
    geom: NaoGeometry = NAO,
) -> World:
    """Compile the home with the given robots (a subset of ``sc.robots``, in order)."""
    spec, flames = build_spec(sc, robot_ids, width, height, timestep_s, flicker_frames, geom)
    model = spec.compile()
    robots: dict[str, RobotIndex] = {}
    for rid in robot_ids:
        st = sc.robot(rid)
        ri = RobotIndex(rid, (st.start_m[0], st.start_m[1], math.radians(st.start_yaw_deg)))
        ri.body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{rid}/base")
        for j in ROBOT_JOINTS:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{rid}/{j}")
            ri.qpos[j] = int(model.jnt_qposadr[jid])
            ri.dof[j] = int(model.jnt_dofadr[jid])
            ri.act[j] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{rid}/{j}")
        ri.camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, f"{rid}/CameraTop")
        ri.imu_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{rid}/imu")
        for s, attr in (("gyro", "gyro_adr"), ("accelerometer", "accel_adr")):
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"{rid}/{s}")
            setattr(ri, attr, int(model.sensor_adr[sid]))
        bodies = {b for b in range(model.nbody) if _root_robot_body(model, b) == ri.body}
        ri.geoms = {g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies}
        robots[rid] = ri
    fire_geoms = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in flames]
    fire_mats = [
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, f"mat_flame{k}")
        for k in range(flicker_frames)
    ]
    return World(model, robots, fire_geoms, fire_mats, list(sc.objects))


def _root_robot_body(model: mujoco.MjModel, b: int) -> int:
    """The child-of-world ancestor of body ``b`` (a robot's base body)."""
    while int(model.body_parentid[b]) != 0:
        b = int(model.body_parentid[b])
    return b
