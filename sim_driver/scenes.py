"""Seeded scenes for the simulated HSR: what is where, the floor's texture and the light.

Every scene has a placement target (`bin`, or colour bins `bin_<colour>` in `cups`) and varies
floor texture and lighting with the seed. Object positions are in the world (= odom at reset)
frame; the robot starts at the origin facing +x in the `find_floor` pose, whose hand camera
sees the floor about x in [-0.4, 1.3] m, y in [-1.1, 1.2] m.

- `vosvs`: three objects of one set on supports 0.0 / 0.125 / 0.25 m high, in view.
- `clutter`: the paper's trials "in a cluttered environment": three objects of one set (as in
  `vosvs`, the targets), face to face with 1-3 objects of the other sets, plus 3 more of the other
  sets scattered (the clutter: role `distractor`).
- `cups`: scattered cups and colour-matched bins.
- `empty`: only a bin.
- `person`: three scattered cups, a bin and a person sitting on the floor holding out open hands
  (the hands are their own body, placement target `hands` of the person placement variant; the
  person is no task object and no target).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from sim_driver import objects as ob

SCENES = ("vosvs", "clutter", "cups", "empty", "person")
VOSVS_HEIGHTS = (0.0, 0.125, 0.25)


@dataclass(frozen=True)
class Lighting:
    """getCameraImage lighting (TinyRenderer)."""

    direction: tuple[float, float, float]
    colour: tuple[float, float, float]
    ambient: float
    diffuse: float
    specular: float

    def camera_kwargs(self) -> dict:
        return dict(lightDirection=list(self.direction), lightColor=list(self.colour),
                    lightAmbientCoeff=self.ambient, lightDiffuseCoeff=self.diffuse,
                    lightSpecularCoeff=self.specular, shadow=0)


@dataclass
class Scene:
    name: str
    seed: int
    objects: list[ob.SimObject] = field(default_factory=list)
    lighting: Lighting | None = None
    floor: int = -1
    roles: dict[int, str] = field(default_factory=dict)       # body -> target | distractor | placement | support
    support_of: dict[int, int] = field(default_factory=dict)  # object body -> support body (vosvs)

    def by_body(self) -> dict[int, ob.SimObject]:
        return {o.body: o for o in self.objects}


def _lighting(rng: np.random.Generator) -> Lighting:
    az, el = rng.uniform(0, 2 * math.pi), rng.uniform(math.radians(35), math.radians(80))
    direction = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    colour = tuple(float(v) for v in np.clip(1.0 - rng.uniform(0, 0.15, 3), 0, 1))
    return Lighting(direction=tuple(float(v) for v in direction), colour=colour,
                    ambient=float(rng.uniform(0.45, 0.7)), diffuse=float(rng.uniform(0.3, 0.5)),
                    specular=float(rng.uniform(0.0, 0.1)))


def _floor_texture(rng: np.random.Generator) -> ob.Texture:
    base = rng.uniform(0.35, 0.8, 3)
    other = np.clip(base + rng.uniform(-0.2, 0.2, 3), 0, 1)
    pattern = ["checker", "noise", "stripes", "dots"][int(rng.integers(4))]
    return ob.Texture(pattern, tuple(float(v) for v in base), tuple(float(v) for v in other),
                      int(rng.integers(8, 40)))


def _free(xy, r, placed, margin=0.02) -> bool:
    return all(math.hypot(xy[0] - x, xy[1] - y) >= r + rr + margin for (x, y, rr) in placed)


def _radius(o: ob.SimObject) -> float:
    return float(math.hypot(o.half_extents[0], o.half_extents[1]))


def _scatter(specs, cid, rng, region, placed, role, scene: Scene, tries: int = 200):
    (x0, x1), (y0, y1) = region
    for s in specs:
        obj = ob.spawn(s, cid, (50.0, 50.0), texture_seed=int(rng.integers(1 << 16)))
        r = _radius(obj)
        for _ in range(tries):
            xy = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
            if _free(xy, r, placed):
                break
        _place(obj, xy, float(rng.uniform(-math.pi, math.pi)), 0.0, cid)
        placed.append((xy[0], xy[1], r))
        scene.objects.append(obj)
        scene.roles[obj.body] = role


def _place(obj: ob.SimObject, xy, yaw: float, z_floor: float, cid: int) -> None:
    """Put an object resting on `z_floor` at xy with yaw (its local AABB bottom on the surface)."""
    bottom = obj.center_offset[2] - obj.half_extents[2]
    pb.resetBasePositionAndOrientation(obj.body, [xy[0], xy[1], z_floor - bottom + 0.001],
                                       pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=cid)


def _spawn_at(s, cid, rng, xy, yaw, z, scene: Scene, role: str) -> ob.SimObject:
    obj = ob.spawn(s, cid, xy, yaw=yaw, z_floor=z, texture_seed=int(rng.integers(1 << 16)))
    scene.objects.append(obj)
    scene.roles[obj.body] = role
    return obj


def hands_position(person_xy, yaw: float) -> tuple[float, float, float]:
    """Where the open hands' bottom centre is for a person sitting at `person_xy` facing `yaw`."""
    fx, fy, z = ob.HANDS_AT
    c, s = math.cos(yaw), math.sin(yaw)
    return (person_xy[0] + c * fx - s * fy, person_xy[1] + s * fx + c * fy, z)


def _scene_start(name: str, seed: int) -> tuple[np.random.Generator, Lighting, ob.Texture]:
    """The scene's generator and its first draws, the light and the floor texture: `build` and
    `task_labels` both start here, so the objects they draw next are the same."""
    rng = np.random.default_rng([seed, SCENES.index(name)])
    return rng, _lighting(rng), _floor_texture(rng)


def trial_set(seed: int) -> str:
    """The object set of a `vosvs` or `clutter` seed's trial: tool, food, kitchen, shape in turn."""
    return ob.SETS[seed % len(ob.SETS)]


def _trial_picks(rng: np.random.Generator, seed: int) -> list[ob.ObjectSpec]:
    """A trial's three objects: of the seed's set, those that stand stably and fit a support top."""
    pool = ob.scene_objects((trial_set(seed),))
    pool = [s for s in pool if max(s.size[:2]) <= 0.2] or pool
    return [pool[i] for i in rng.choice(len(pool), size=3, replace=False)]


def _clutter_picks(rng: np.random.Generator, seed: int) -> tuple[list[ob.ObjectSpec], ...]:
    """The `clutter` scene's objects: the trial's three (`_trial_picks`), 1-3 of the other sets to
    place face to face with them, and 3 more of the other sets to scatter."""
    trial = _trial_picks(rng, seed)
    others = ob.scene_objects(tuple(s for s in ob.SETS if s != trial_set(seed)))
    n = int(rng.integers(1, 4))
    idx = rng.choice(len(others), size=n + 3, replace=False)
    return trial, [others[k] for k in idx[:n]], [others[k] for k in idx[n:]]


def task_labels(name: str, seed: int) -> list[str]:
    """The labels of the trial objects scene `name` (`vosvs` or `clutter`) holds for `seed` (role
    `target`; not the clutter), without building it: the task a benchmark gives the robot ("for each
    trial object")."""
    if name not in ("vosvs", "clutter"):
        raise ValueError(f"task_labels: scene {name!r} has no fixed object list; known: vosvs, clutter")
    rng, _, _ = _scene_start(name, seed)
    return [s.label for s in _trial_picks(rng, seed)]      # both scenes draw the trial's objects first


def build(name: str, seed: int, cid: int) -> Scene:
    """Create scene `name` with `seed` in the (empty but for nothing) pybullet world `cid`."""
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; known: {list(SCENES)}")
    rng, lighting, floor_texture = _scene_start(name, seed)
    scene = Scene(name=name, seed=seed, lighting=lighting)
    scene.floor = pb.loadURDF("plane.urdf", physicsClientId=cid)
    tex = pb.loadTexture(ob.texture_file(floor_texture, seed), physicsClientId=cid)
    pb.changeVisualShape(scene.floor, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
    # the floor needs rolling and spinning friction of its own: with Bullet's default 0 a nudged
    # apple rolled 52 m away in a clutter run and no Find view showed it again
    pb.changeDynamics(scene.floor, -1, lateralFriction=0.9, rollingFriction=0.001, spinningFriction=0.003,
                      physicsClientId=cid)
    placed: list[tuple[float, float, float]] = [(0.0, 0.0, 0.32)]    # the robot's base
    if name == "vosvs":
        picks = _trial_picks(rng, seed)
        heights = list(VOSVS_HEIGHTS)
        rng.shuffle(heights)
        for i, (s, h) in enumerate(zip(picks, heights)):
            xy = (0.75 + float(rng.uniform(-0.05, 0.05)), -0.45 + 0.45 * i + float(rng.uniform(-0.04, 0.04)))
            z = 0.0
            if h > 0:
                sup = _spawn_at(ob.support_spec(h), cid, rng, xy, float(rng.uniform(-0.3, 0.3)), 0.0, scene, "support")
                z = h
            obj = _spawn_at(s, cid, rng, xy, float(rng.uniform(-math.pi, math.pi)), z, scene, "target")
            if h > 0:
                scene.support_of[obj.body] = sup.body
            placed.append((xy[0], xy[1], 0.2))
        _spawn_at(ob.bin_spec(), cid, rng, (0.35, -0.85), 0.0, 0.0, scene, "placement")
    elif name == "clutter":
        trial, near, distractors = _clutter_picks(rng, seed)
        pool = trial + near
        cluster_specs = [pool[k] for k in rng.permutation(len(pool))]
        centre = (0.75 + float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.15, 0.15)))
        cluster: list[tuple[float, float, float, float]] = []       # AABB centre x, y and half extents
        for spec in cluster_specs:
            obj = _spawn_at(spec, cid, rng, (50.0, 50.0), 0.0, 0.0, scene, "target" if spec in trial else "distractor")
            hx, hy = float(obj.half_extents[0]), float(obj.half_extents[1])
            c = centre
            for _ in range(300 if cluster else 0):
                ax, ay, ahx, ahy = cluster[int(rng.integers(len(cluster)))]
                side = int(rng.integers(4))                            # touch a neighbour face to face
                along = float(rng.uniform(-0.5, 0.5))
                if side < 2:
                    sign = 1 if side == 0 else -1
                    c = (ax + sign * (ahx + hx), ay + along * min(ahy, hy))
                else:
                    sign = 1 if side == 2 else -1
                    c = (ax + along * min(ahx, hx), ay + sign * (ahy + hy))
                if all(abs(c[0] - bx) >= hx + bhx - 1e-6 or abs(c[1] - by) >= hy + bhy - 1e-6
                       for bx, by, bhx, bhy in cluster):
                    break
            _place(obj, (c[0] - obj.center_offset[0], c[1] - obj.center_offset[1]), 0.0, 0.0, cid)
            cluster.append((c[0], c[1], hx, hy))
        cluster = [(x, y, math.hypot(hx, hy)) for x, y, hx, hy in cluster]
        placed.extend((x, y, r + 0.05) for x, y, r in cluster)
        _scatter(distractors, cid, rng, ((0.45, 1.15), (-0.9, 0.9)), placed, "distractor", scene)
        _spawn_at(ob.bin_spec(), cid, rng, (0.35, -0.85), 0.0, 0.0, scene, "placement")
        placed.append((0.35, -0.85, 0.25))
    elif name == "cups":
        colours = list(ob.COLOURS)[: int(rng.integers(3, 5))]
        spots = [(0.3, -0.9), (0.3, 0.95), (1.25, -0.75), (1.25, 0.8)]
        for c, xy in zip(colours, spots):
            _spawn_at(ob.bin_spec(c), cid, rng, xy, 0.0, 0.0, scene, "placement")
            placed.append((xy[0], xy[1], 0.25))
        n = int(rng.integers(6, 10))
        cups = [ob.cup_spec(colours[i % len(colours)]) for i in range(n)]
        _scatter(cups, cid, rng, ((0.5, 1.1), (-0.65, 0.65)), placed, "target", scene)
    elif name == "person":
        xy = (1.05 + float(rng.uniform(-0.05, 0.05)), 0.55 + float(rng.uniform(-0.1, 0.1)))
        yaw = float(np.pi + rng.uniform(-0.4, 0.4))
        _spawn_at(ob.person_spec(), cid, rng, xy, yaw, 0.0, scene, "person")
        hands = hands_position(xy, yaw)
        _spawn_at(ob.hands_spec(), cid, rng, hands[:2], yaw, hands[2], scene, "placement")
        placed.append((xy[0], xy[1], 0.4))
        _spawn_at(ob.bin_spec(), cid, rng, (0.35, -0.85), 0.0, 0.0, scene, "placement")
        placed.append((0.35, -0.85, 0.25))
        cups = [ob.cup_spec(c) for c in list(ob.COLOURS)[:3]]
        _scatter(cups, cid, rng, ((0.5, 0.95), (-0.5, 0.15)), placed, "target", scene)
    else:   # empty
        _spawn_at(ob.bin_spec(), cid, rng, (0.8, 0.0), 0.0, 0.0, scene, "placement")
    return scene
