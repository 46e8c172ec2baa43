"""The simulated object library: YCB-sized, textured objects with class labels, bins, cups, supports.

Objects come from pybullet_data meshes (duck, teddy, soccer ball, mug, lego, jenga, domino, toy
shapes, random shapes) and from primitives with procedural textures, each scaled to a YCB-like
size. Four sets of task objects (tool-, food-, kitchen-, shape-like), plus coloured bins and cups
(placement targets) and supports (for the VOSVS heights). `spawn` puts one in a pybullet world.
"""
from __future__ import annotations

import hashlib
import io
import math
import os
import tempfile
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pybullet as pb
import pybullet_data

from drivers.atomic_file import write_bytes_atomic

DATA = pybullet_data.getDataPath()
Kind = Literal["object", "bin", "cup", "support", "person", "hands"]
RGB = tuple[float, float, float]


@dataclass(frozen=True)
class Texture:
    """A procedural texture: pattern drawn in two colours (0-1 RGB)."""

    pattern: Literal["stripes", "checker", "dots", "noise", "band", "rings"]
    a: RGB
    b: RGB
    period: int = 16


@dataclass(frozen=True)
class ObjectSpec:
    """What an object is: its label, set and how to build it at what size."""

    label: str
    set: str                          # tool | food | kitchen | shape | bin | cup | support
    source: Literal["box", "cylinder", "sphere", "urdf", "mesh"]
    size: tuple[float, ...]           # box: (x, y, z); cylinder: (radius, height); sphere: (radius,);
                                      # urdf/mesh: (largest extent,) the model is scaled to
    mass: float = 0.1
    path: str = ""                    # urdf (urdf) or visual obj (mesh), relative to pybullet_data
    collision_path: str = ""          # mesh: collision obj (default: the visual one)
    texture: Texture | None = None
    rgba: tuple[float, float, float, float] | None = None
    lying: bool = False               # cylinder: lie on its side
    in_scenes: bool = True            # used in the tidy-up scenes (graspable: <= ~0.12 m on the narrow side);
                                      # the others belong to the VOSVS benchmark's library only
    kind: Kind = "object"
    not_graspable: str = ""           # why the HSR cannot pick it up (too flat, too heavy, too wide), if so


def _t(pattern, a, b, period=16) -> Texture:
    return Texture(pattern, a, b, period)


RED, WHITE, YELLOW, GREEN, BLUE, ORANGE, BROWN, BLACK = (
    (0.8, 0.1, 0.1), (0.95, 0.95, 0.95), (0.95, 0.85, 0.1), (0.15, 0.6, 0.2), (0.15, 0.3, 0.8),
    (0.95, 0.5, 0.1), (0.55, 0.35, 0.15), (0.1, 0.1, 0.1))

OBJECTS: tuple[ObjectSpec, ...] = (
    # tool-like
    ObjectSpec("marker", "tool", "cylinder", (0.01, 0.125), 0.02, texture=_t("band", BLACK, WHITE, 24), lying=True),
    ObjectSpec("wood_block", "tool", "box", (0.085, 0.085, 0.10), 0.2,
               texture=_t("stripes", BROWN, (0.75, 0.55, 0.3), 10)),
    ObjectSpec("lego_brick", "tool", "urdf", (0.07,), 0.05, path="lego/lego.urdf", rgba=(0.9, 0.15, 0.1, 1)),
    ObjectSpec("jenga_block", "tool", "urdf", (0.11,), 0.05, path="jenga/jenga.urdf"),
    ObjectSpec("domino", "tool", "urdf", (0.07,), 0.03, path="domino/domino.urdf"),
    ObjectSpec("screwdriver", "tool", "cylinder", (0.012, 0.19), 0.08, texture=_t("band", YELLOW, BLACK, 20),
               lying=True, in_scenes=False),
    ObjectSpec("ruler", "tool", "box", (0.30, 0.03, 0.004), 0.03, texture=_t("stripes", WHITE, BLACK, 6),
               in_scenes=False, not_graspable="too flat (4 mm)"),
    # food-like
    ObjectSpec("soup_can", "food", "cylinder", (0.033, 0.10), 0.2, texture=_t("band", RED, WHITE, 32)),
    ObjectSpec("cracker_box", "food", "box", (0.06, 0.16, 0.21), 0.2, texture=_t("checker", RED, YELLOW, 32)),
    ObjectSpec("apple", "food", "sphere", (0.037,), 0.15, texture=_t("noise", (0.75, 0.05, 0.05), (0.9, 0.3, 0.1))),
    ObjectSpec("orange", "food", "sphere", (0.036,), 0.15, texture=_t("dots", ORANGE, (0.85, 0.4, 0.05), 6)),
    ObjectSpec("sugar_box", "food", "box", (0.04, 0.09, 0.175), 0.15, texture=_t("stripes", WHITE, BLUE, 20)),
    ObjectSpec("gelatin_box", "food", "box", (0.028, 0.085, 0.073), 0.1,
               texture=_t("checker", (0.8, 0.1, 0.5), WHITE, 12)),
    ObjectSpec("rice_sack", "food", "box", (0.22, 0.14, 0.08), 5.0, texture=_t("noise", WHITE, (0.8, 0.75, 0.6)),
               in_scenes=False, not_graspable="too heavy (5 kg; the HSR lifts 1.2 kg)"),
    # kitchen-like
    ObjectSpec("mug", "kitchen", "urdf", (0.11,), 0.15, path="objects/mug.urdf", rgba=(0.2, 0.45, 0.85, 1)),
    ObjectSpec("sponge", "kitchen", "box", (0.11, 0.07, 0.03), 0.03, texture=_t("dots", YELLOW, GREEN, 8)),
    ObjectSpec("bottle", "kitchen", "cylinder", (0.032, 0.20), 0.2, texture=_t("rings", GREEN, WHITE, 20)),
    ObjectSpec("tumbler", "kitchen", "cylinder", (0.04, 0.11), 0.1, texture=_t("stripes", (0.6, 0.2, 0.7), WHITE, 12)),
    ObjectSpec("tray", "kitchen", "urdf", (0.3,), 0.3, path="tray/traybox.urdf", in_scenes=False,
               not_graspable="too wide (0.3 m) and flat"),
    ObjectSpec("plate", "kitchen", "cylinder", (0.11, 0.012), 0.3, texture=_t("rings", WHITE, BLUE, 12),
               in_scenes=False, not_graspable="too flat (12 mm) and too wide (0.22 m)"),
    ObjectSpec("cutting_board", "kitchen", "box", (0.46, 0.25, 0.02), 0.8,
               texture=_t("stripes", BROWN, (0.8, 0.6, 0.35), 8), in_scenes=False,
               not_graspable="too wide (0.25 m) and flat"),
    ObjectSpec("cast_iron_pot", "kitchen", "cylinder", (0.06, 0.10), 3.0, texture=_t("noise", BLACK, (0.3, 0.3, 0.3)),
               in_scenes=False, not_graspable="too heavy (3 kg)"),
    # shape-like
    # the duck's concave collision mesh lets the fingers push it into the floor: library only
    ObjectSpec("duck", "shape", "urdf", (0.10,), 0.1, path="duck_vhacd.urdf", in_scenes=False),
    ObjectSpec("washer", "shape", "cylinder", (0.02, 0.0045), 0.02, texture=_t("rings", (0.7, 0.7, 0.75), WHITE, 8),
               in_scenes=False, not_graspable="too flat (4.5 mm)"),
    ObjectSpec("dumbbell", "shape", "cylinder", (0.035, 0.14), 4.0, texture=_t("band", BLACK, (0.5, 0.5, 0.5), 16),
               lying=True, in_scenes=False, not_graspable="too heavy (4 kg)"),
    ObjectSpec("teddy", "shape", "urdf", (0.12,), 0.1, path="teddy_vhacd.urdf", rgba=(0.6, 0.4, 0.2, 1)),
    ObjectSpec("soccer_ball", "shape", "urdf", (0.10,), 0.1, path="soccerball.urdf"),
    ObjectSpec("toy_cube", "shape", "box", (0.06, 0.06, 0.06), 0.05, texture=_t("checker", BLUE, YELLOW, 16)),
    ObjectSpec("blob", "shape", "urdf", (0.09,), 0.1, path="random_urdfs/017/017.urdf",
               texture=_t("noise", (0.3, 0.3, 0.9), WHITE)),
    ObjectSpec("rock", "shape", "urdf", (0.09,), 0.1, path="random_urdfs/250/250.urdf",
               texture=_t("stripes", ORANGE, BLACK, 8)),
)

SETS = ("tool", "food", "kitchen", "shape")
COLOURS: dict[str, RGB] = {"red": (0.85, 0.1, 0.1), "green": (0.1, 0.65, 0.2), "blue": (0.1, 0.25, 0.85),
                           "yellow": (0.95, 0.8, 0.1)}

BIN_SIZE = (0.32, 0.32, 0.14)          # outer (x, y, z), open at the top
CUP_SIZE = (0.035, 0.09)               # radius, height


def bin_spec(colour: str | None = None) -> ObjectSpec:
    """A bin: `bin` (grey) or `bin_<colour>`."""
    label = "bin" if colour is None else f"bin_{colour}"
    rgb = (0.45, 0.47, 0.5) if colour is None else COLOURS[colour]
    return ObjectSpec(label, "bin", "box", BIN_SIZE, 0.0, rgba=(*rgb, 1.0), kind="bin")


def cup_spec(colour: str) -> ObjectSpec:
    return ObjectSpec(f"cup_{colour}", "cup", "cylinder", CUP_SIZE, 0.08,
                      texture=_t("rings", COLOURS[colour], WHITE, 40), kind="cup")


def support_spec(height: float) -> ObjectSpec:
    return ObjectSpec(f"support_{round(height * 1000):d}mm", "support", "box", (0.24, 0.24, height), 0.0,
                      texture=_t("noise", (0.55, 0.5, 0.45), (0.7, 0.66, 0.6)), kind="support")


PERSON_SIZE = (0.55, 0.42, 0.66)       # a person sitting on the floor, hands held out in front
HANDS_SIZE = (0.16, 0.24, 0.03)        # the open hands, palms up, held out in front of the person
HANDS_AT = (0.12, 0.0, 0.285)          # where the hands' bottom centre is in the person's frame (x forward)
SKIN = (0.85, 0.66, 0.52, 1.0)


def person_spec() -> ObjectSpec:
    """A seated person (static), forearms held out; the open hands are a body of their own (hands_spec)."""
    return ObjectSpec("person", "person", "box", PERSON_SIZE, 0.0, kind="person")


def hands_spec() -> ObjectSpec:
    """The person's open hands, palms up (static): the `person` variant's placement target `hands`."""
    return ObjectSpec("hands", "person", "box", HANDS_SIZE, 0.0, rgba=SKIN, kind="hands")


def spec(label: str) -> ObjectSpec:
    """The spec of an object, bin, cup or support by label; ValueError names the known labels."""
    for s in OBJECTS:
        if s.label == label:
            return s
    if label == "bin":
        return bin_spec()
    if label == "person":
        return person_spec()
    if label == "hands":
        return hands_spec()
    for prefix, make in (("bin_", bin_spec), ("cup_", cup_spec)):
        if label.startswith(prefix) and label[len(prefix):] in COLOURS:
            return make(label[len(prefix):])
    raise ValueError(f"unknown object {label!r}; known: {[s.label for s in OBJECTS]} + bin, bin_<c>, cup_<c> "
                     f"for c in {sorted(COLOURS)}")


def scene_objects(sets: tuple[str, ...] = SETS) -> list[ObjectSpec]:
    return [s for s in OBJECTS if s.set in sets and s.in_scenes]


def benchmark_objects(set_name: str) -> list[ObjectSpec]:
    """The VOSVS benchmark's library of one set: every object of it, those the HSR cannot grasp included."""
    if set_name not in SETS:
        raise ValueError(f"unknown object set {set_name!r}; known: {list(SETS)}")
    return [s for s in OBJECTS if s.set == set_name]


# ---------------------------------------------------------------------------------------------
# textures
# ---------------------------------------------------------------------------------------------

def texture_image(tex: Texture, size: int = 128, seed: int = 0) -> np.ndarray:
    """HxWx3 uint8 image of a procedural texture."""
    yy, xx = np.mgrid[0:size, 0:size]
    p = max(int(tex.period), 2)
    if tex.pattern == "stripes":
        mask = (xx // p) % 2 == 0
    elif tex.pattern == "checker":
        mask = ((xx // p) + (yy // p)) % 2 == 0
    elif tex.pattern == "dots":
        mask = ((xx % (2 * p) - p) ** 2 + (yy % (2 * p) - p) ** 2) < (p * 0.6) ** 2
    elif tex.pattern == "band":
        mask = (yy > size // 3) & (yy < 2 * size // 3)
        mask ^= ((xx // p) % 4 == 0) & mask
    elif tex.pattern == "rings":
        mask = (yy // p) % 2 == 0
    elif tex.pattern == "noise":
        rng = np.random.default_rng(seed)
        coarse = rng.random((size // 8, size // 8))
        mask = np.kron(coarse, np.ones((8, 8))) > 0.5
    else:
        raise ValueError(f"unknown texture pattern {tex.pattern!r}")
    a = np.array(tex.a) * 255
    b = np.array(tex.b) * 255
    img = np.where(mask[..., None], a, b)
    rng = np.random.default_rng(seed + 1)
    img = img + rng.normal(0, 6, img.shape)            # a little grain, as printed surfaces have
    return np.clip(img, 0, 255).astype(np.uint8)


_TEXTURE_DIR = os.path.join(tempfile.gettempdir(), f"clickbot_sim_textures_{os.getuid()}")


def texture_file(tex: Texture, seed: int = 0) -> str:
    """A PNG of the texture on disk (cached by content; written atomically)."""
    from PIL import Image

    digest = hashlib.sha1(repr((tex, seed)).encode()).hexdigest()[:16]
    path = os.path.join(_TEXTURE_DIR, f"{digest}.png")
    if not os.path.exists(path):
        buf = io.BytesIO()
        Image.fromarray(texture_image(tex, seed=seed)).save(buf, format="PNG")
        write_bytes_atomic(path, buf.getvalue())
    return path


# ---------------------------------------------------------------------------------------------
# spawning
# ---------------------------------------------------------------------------------------------

@dataclass
class SimObject:
    """An object in the world: its body, label and local bounding box (for visibility)."""

    body: int
    label: str
    kind: Kind
    set: str
    half_extents: np.ndarray     # local AABB half extents (m), at identity orientation
    center_offset: np.ndarray    # local AABB centre relative to the body origin
    surface: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))   # local surface samples (m)
    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))   # their outward normals

    @property
    def size(self) -> list[float]:
        return [round(float(v), 4) for v in 2 * self.half_extents]


_SCALE_CACHE: dict[str, float] = {}


def _body_aabb(body: int, cid: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = (np.array(v) for v in pb.getAABB(body, -1, physicsClientId=cid))
    for link in range(pb.getNumJoints(body, physicsClientId=cid)):
        l2, h2 = (np.array(v) for v in pb.getAABB(body, link, physicsClientId=cid))
        lo, hi = np.minimum(lo, l2), np.maximum(hi, h2)
    return lo, hi


def _load_urdf(s: ObjectSpec, scale: float, cid: int) -> int:
    return pb.loadURDF(os.path.join(DATA, s.path), globalScaling=scale, physicsClientId=cid)


def _load_mesh(s: ObjectSpec, scale: float, cid: int) -> int:
    ms = [scale] * 3
    vis = pb.createVisualShape(pb.GEOM_MESH, fileName=os.path.join(DATA, s.path), meshScale=ms, physicsClientId=cid)
    col = pb.createCollisionShape(pb.GEOM_MESH, fileName=os.path.join(DATA, s.collision_path or s.path),
                                  meshScale=ms, physicsClientId=cid)
    return pb.createMultiBody(s.mass, col, vis, physicsClientId=cid)


def _model_scale(s: ObjectSpec, cid: int) -> float:
    """globalScaling that makes the model's largest extent s.size[0]."""
    if s.label not in _SCALE_CACHE:
        body = (_load_urdf if s.source == "urdf" else _load_mesh)(s, 1.0, cid)
        lo, hi = _body_aabb(body, cid)
        pb.removeBody(body, physicsClientId=cid)
        _SCALE_CACHE[s.label] = s.size[0] / float(np.max(hi - lo))
    return _SCALE_CACHE[s.label]


def _bin_body(s: ObjectSpec, cid: int) -> int:
    sx, sy, sz = s.size
    wall = 0.012
    halves = [[sx / 2, sy / 2, wall / 2], [wall / 2, sy / 2, sz / 2], [wall / 2, sy / 2, sz / 2],
              [sx / 2, wall / 2, sz / 2], [sx / 2, wall / 2, sz / 2]]
    centres = [[0, 0, wall / 2], [sx / 2 - wall / 2, 0, sz / 2], [-sx / 2 + wall / 2, 0, sz / 2],
               [0, sy / 2 - wall / 2, sz / 2], [0, -sy / 2 + wall / 2, sz / 2]]
    n = len(halves)
    col = pb.createCollisionShapeArray([pb.GEOM_BOX] * n, halfExtents=halves, collisionFramePositions=centres,
                                       physicsClientId=cid)
    vis = pb.createVisualShapeArray([pb.GEOM_BOX] * n, halfExtents=halves, visualFramePositions=centres,
                                    rgbaColors=[list(s.rgba)] * n, physicsClientId=cid)
    return pb.createMultiBody(0.0, col, vis, physicsClientId=cid)


def _person_body(cid: int) -> int:
    """Compound of boxes and a sphere; x forward (the way the person faces), origin on the floor."""
    skin, shirt, trousers = list(SKIN), [0.2, 0.45, 0.7, 1], [0.25, 0.25, 0.3, 1]
    parts = [  # (shape, half extents or radius, centre, colour)
        (pb.GEOM_BOX, [0.2, 0.16, 0.06], [0.05, 0.0, 0.06], trousers),          # legs on the floor
        (pb.GEOM_BOX, [0.08, 0.17, 0.2], [-0.17, 0.0, 0.32], shirt),            # torso
        (pb.GEOM_SPHERE, 0.1, [-0.17, 0.0, 0.6], skin),                         # head
        (pb.GEOM_BOX, [0.1, 0.04, 0.04], [-0.03, 0.12, 0.3], shirt),            # forearms
        (pb.GEOM_BOX, [0.1, 0.04, 0.04], [-0.03, -0.12, 0.3], shirt),
    ]
    shapes = [p[0] for p in parts]
    halves = [p[1] if p[0] == pb.GEOM_BOX else [0, 0, 0] for p in parts]
    radii = [p[1] if p[0] == pb.GEOM_SPHERE else 0.0 for p in parts]
    centres = [p[2] for p in parts]
    col = pb.createCollisionShapeArray(shapes, radii=radii, halfExtents=halves, collisionFramePositions=centres,
                                       physicsClientId=cid)
    vis = pb.createVisualShapeArray(shapes, radii=radii, halfExtents=halves, visualFramePositions=centres,
                                    rgbaColors=[p[3] for p in parts], physicsClientId=cid)
    return pb.createMultiBody(0.0, col, vis, physicsClientId=cid)


def _primitive_body(s: ObjectSpec, cid: int) -> int:
    if s.source == "box":
        half = [v / 2 for v in s.size]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    elif s.source == "cylinder":
        r, h = s.size
        orn = pb.getQuaternionFromEuler([math.pi / 2, 0, 0]) if s.lying else [0, 0, 0, 1]
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h, collisionFrameOrientation=orn,
                                      physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=h, visualFrameOrientation=orn,
                                   physicsClientId=cid)
    else:
        r = s.size[0]
        col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=r, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=r, physicsClientId=cid)
    return pb.createMultiBody(s.mass, col, vis, physicsClientId=cid)


def spawn(s: ObjectSpec, cid: int, xy: tuple[float, float], yaw: float = 0.0, z_floor: float = 0.0,
          texture_seed: int = 0) -> SimObject:
    """Create the object resting (its lowest point) on height `z_floor` at `xy` with `yaw`."""
    if s.kind == "bin":
        body = _bin_body(s, cid)
    elif s.kind == "person":
        body = _person_body(cid)
    elif s.source in ("urdf", "mesh"):
        scale = _model_scale(s, cid)
        body = (_load_urdf if s.source == "urdf" else _load_mesh)(s, scale, cid)
        if s.source == "urdf" and s.mass:
            pb.changeDynamics(body, -1, mass=s.mass, physicsClientId=cid)
    else:
        body = _primitive_body(s, cid)
    if s.texture is not None:
        tex = pb.loadTexture(texture_file(s.texture, texture_seed), physicsClientId=cid)
        pb.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
    elif s.rgba is not None and s.kind not in ("bin", "person"):
        pb.changeVisualShape(body, -1, rgbaColor=list(s.rgba), physicsClientId=cid)
    if s.mass > 0:
        pb.changeDynamics(body, -1, lateralFriction=1.0, spinningFriction=0.003, rollingFriction=0.0005,
                          frictionAnchor=1, physicsClientId=cid)
    else:
        pb.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=cid)
    pb.resetBasePositionAndOrientation(body, [0, 0, 0], [0, 0, 0, 1], physicsClientId=cid)
    lo, hi = _body_aabb(body, cid)
    half, centre = (hi - lo) / 2, (hi + lo) / 2
    surface, normals = surface_samples(body, cid, centre, float(np.linalg.norm(half)))
    if s.kind == "bin":    # rays at the centre meet a bin's floor only there: a cup in it hid the whole bin
        down, up = downward_samples(body, cid, lo, hi)
        surface, normals = np.vstack([surface, down]), np.vstack([normals, up])
    orn = pb.getQuaternionFromEuler([0, 0, yaw])
    pos = [xy[0], xy[1], z_floor - lo[2] + 0.001]
    pb.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=cid)
    return SimObject(body=body, label=s.label, kind=s.kind, set=s.set, half_extents=half, center_offset=centre,
                     surface=surface, normals=normals)


SURFACE_SAMPLES = 96
_ISOLATED = np.array([0.0, 0.0, 60.0])      # far above everything: rays there meet only this body


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5 ** 0.5) * i
    return np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]


def downward_samples(body: int, cid: int, lo: np.ndarray, hi: np.ndarray, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Points (and normals) where a grid of n x n vertical rays over the body's footprint meets it from
    above (an open container's floor and rims), in its local frame, while it is alone."""
    xs, ys = np.linspace(lo[0], hi[0], n + 2)[1:-1], np.linspace(lo[1], hi[1], n + 2)[1:-1]
    tops = [_ISOLATED + np.array([x, y, hi[2] + 0.05]) for x in xs for y in ys]
    bottoms = [t - np.array([0.0, 0.0, hi[2] - lo[2] + 0.1]) for t in tops]
    pb.resetBasePositionAndOrientation(body, _ISOLATED.tolist(), [0, 0, 0, 1], physicsClientId=cid)
    hits = pb.rayTestBatch([t.tolist() for t in tops], [b.tolist() for b in bottoms], physicsClientId=cid)
    pts = [np.array(h[3]) - _ISOLATED for h in hits if h[0] == body]
    nrm = [h[4] for h in hits if h[0] == body]
    return np.array(pts).reshape(-1, 3), np.array(nrm).reshape(-1, 3)


def surface_samples(body: int, cid: int, centre: np.ndarray, radius: float,
                    n: int = SURFACE_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """Points (and normals) on the body's collision surface in its local frame, found by casting
    rays at it from all around while it is alone; used to measure how much of it a camera sees."""
    pb.resetBasePositionAndOrientation(body, _ISOLATED.tolist(), [0, 0, 0, 1], physicsClientId=cid)
    dirs = _fibonacci_sphere(n)
    target = _ISOLATED + centre
    starts = target + dirs * (radius + 0.05)
    hits = pb.rayTestBatch(starts.tolist(), [target.tolist()] * n, physicsClientId=cid)
    pts, nrm = [], []
    for h in hits:
        if h[0] == body:
            pts.append(np.array(h[3]) - _ISOLATED)
            nrm.append(h[4])
    return np.array(pts).reshape(-1, 3), np.array(nrm).reshape(-1, 3)
