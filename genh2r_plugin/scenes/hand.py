"""A procedural human hand (palm, five fingers of three phalanges, left or right) and its grasp on an object.

MANO is not available here. The hand is an articulated proxy: flexion joints per phalanx, forward
kinematics to capsules, posed on the object by (1) bringing the palm along an approach direction until
it nearly touches the surface and (2) curling each finger until it touches without deep penetration.
Signed distances come from Open3D's RaycastingScene. During a scene the posed hand is rigid (the
grasp is fixed per scene), so the simulator builds it as one kinematic body of capsules and a box.

Hand frame: origin at the palm centre on its inner surface, +z the palm normal (towards the object),
+x towards the fingers, +y towards the thumb of a right hand (a left hand mirrors y).
"""

from __future__ import annotations

import functools
import json
import logging
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np
import trimesh

from ..geometry import axis_angle_to_matrix, make_pose, transform_points, unit_vector
from .grasps import (
    GRASP_VERSION,
    NUM_SAMPLED,
    closing_region_points,
    gripper_collision_points,
    gripper_points,
    object_grasps,
)
from .sdf import SignedDistance

log = logging.getLogger(__name__)

PALM_LENGTH, PALM_WIDTH, PALM_THICKNESS = 0.095, 0.085, 0.028
FINGER_RADIUS = 0.009
# (base x, base y) on the palm edge, phalanx lengths, for index..little; the thumb is separate.
FINGERS = {
    "index": ((0.0475, 0.030), (0.045, 0.026, 0.022)),
    "middle": ((0.0475, 0.010), (0.049, 0.030, 0.024)),
    "ring": ((0.0475, -0.010), (0.046, 0.028, 0.023)),
    "little": ((0.0475, -0.030), (0.036, 0.022, 0.020)),
    "thumb": ((-0.010, 0.045), (0.040, 0.032, 0.028)),
}
FINGER_NAMES = tuple(FINGERS)
CURL_MAX = np.array([1.45, 1.6, 1.2])  # max flexion (rad) of the three joints at curl = 1
CURL_STEPS = np.linspace(0.0, 1.0, 33)
CONTACT_TOL = 0.006  # a finger "touches" when it comes within 6 mm of the surface
PENETRATION_TOL = 0.003  # and may not sink more than 3 mm into it
SLIDE_STOP = 0.004  # the open hand slides in until palm or straight fingers come this close (metres)
MAX_COVERAGE = 0.35  # share of the object's surface within 2 cm of the hand
MIN_FREE_GRASPS = 20  # robot grasps of the object's candidate set that must stay clear of the hand
FREE_BONUS = 4.0  # score of a hand pose that leaves MIN_FREE_GRASPS (as much as 4 fingers touching)
APPROACH_ATTEMPTS = 48
HAND_GRASP_VERSION = 4  # bump when the solver changes: cached hand grasps are keyed by it


@dataclass(frozen=True)
class HandGrasp:
    """A posed hand on an object: which hand, its size, its joint curls and its pose in the object frame."""

    side: str  # "right" or "left"
    scale: float
    curls: tuple[float, ...]  # one curl in [0, 1] per finger, FINGER_NAMES order
    pose_in_object: tuple[tuple[float, ...], ...]  # 4x4 T_obj^hand
    fingers_in_contact: int
    covered_fraction: float  # share of the object's surface within 2 cm of the hand
    free_grasps: int = -1  # robot grasps left clear of this hand (-1: not counted)

    @property
    def T_obj_hand(self) -> np.ndarray:
        return np.array(self.pose_in_object)


def finger_segments(side: str, scale: float, curls: np.ndarray) -> np.ndarray:
    """(5, 3, 2, 3) capsule end points (finger, phalanx, start/end, xyz) in the hand frame."""
    mirror = 1.0 if side == "right" else -1.0
    segs = np.zeros((5, 3, 2, 3))
    for i, (name, ((bx, by), lengths)) in enumerate(FINGERS.items()):
        angles = curls[i] * CURL_MAX
        if name == "thumb":
            # The thumb leaves the palm side, pointing forward-in, and flexes towards the palm centre.
            direction = np.array([0.55, 0.5, 0.35])
            bend_axis = np.array([0.5, -0.6, 0.6])
        else:
            direction = np.array([1.0, 0.0, 0.0])
            bend_axis = np.array([0.0, -1.0, 0.0])  # flex towards +z (the palm side)
        direction = direction / np.linalg.norm(direction)
        bend_axis = bend_axis / np.linalg.norm(bend_axis)
        point = np.array([bx, by, PALM_THICKNESS * 0.2]) * scale
        rot = np.eye(3)
        for j, length in enumerate(lengths):
            rot = rot @ axis_angle_to_matrix(bend_axis * angles[j])
            end = point + rot @ direction * length * scale
            segs[i, j] = point, end
            point = end
    segs[..., 1] *= mirror
    return segs


def sample_segments(segs: np.ndarray, n: int = 5) -> np.ndarray:
    """Points along each capsule axis: (..., n, 3)."""
    t = np.linspace(0, 1, n)[:, None]
    return segs[..., 0, None, :] * (1 - t) + segs[..., 1, None, :] * t


def palm_points(scale: float) -> np.ndarray:
    """Points on the palm's inner face (z = 0), in the hand frame."""
    xs = np.linspace(-PALM_LENGTH / 2, PALM_LENGTH / 2, 6) * scale
    ys = np.linspace(-PALM_WIDTH / 2, PALM_WIDTH / 2, 5) * scale
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)


def hand_primitives(grasp: HandGrasp) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The hand as primitives in the hand frame: ('box', half_sizes, pose), ('capsule', (r, half_len), pose).

    Capsules follow SAPIEN's convention (axis along local x).
    """
    s = grasp.scale
    prims = [
        (
            "box",
            np.array([PALM_LENGTH / 2, PALM_WIDTH / 2, PALM_THICKNESS / 2]) * s,
            make_pose(translation=[0, 0, -PALM_THICKNESS / 2 * s]),
        )
    ]
    for a, b in finger_segments(grasp.side, s, np.array(grasp.curls)).reshape(-1, 2, 3):
        axis = b - a
        length = float(np.linalg.norm(axis))
        x = axis / length
        helper = np.array([0, 0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0, 0])
        y = np.cross(helper, x)
        y /= np.linalg.norm(y)
        rot = np.stack([x, y, np.cross(x, y)], axis=1)
        prims.append(("capsule", np.array([FINGER_RADIUS * s, length / 2]), make_pose(rot, (a + b) / 2)))
    return prims


def hand_distance(grasp: HandGrasp, points: np.ndarray, primitives: list | None = None) -> np.ndarray:
    """Signed distance of points (..., 3, hand frame) to the hand as the simulator builds it: the minimum
    over its box and capsules (exact outside the hand, negative inside), with no mesh to query."""
    from ..geometry import box_distance

    flat = np.asarray(points, np.float64).reshape(-1, 3)
    best = np.full(len(flat), np.inf)
    for kind, size, pose in primitives or hand_primitives(grasp):
        local = (flat - pose[:3, 3]) @ pose[:3, :3]
        if kind == "box":
            d = box_distance(local, size)
        else:  # a capsule along local x: distance to its segment minus the radius
            along = np.clip(local[:, 0], -size[1], size[1])
            d = np.sqrt((local[:, 0] - along) ** 2 + local[:, 1] ** 2 + local[:, 2] ** 2) - size[0]
        np.minimum(best, d, out=best)
    return best.reshape(np.shape(points)[:-1])


def hand_mesh(grasp: HandGrasp) -> trimesh.Trimesh:
    """The posed hand as one triangle mesh in the hand frame (for the ray-cast camera and pictures)."""
    parts = []
    for kind, size, pose in hand_primitives(grasp):
        if kind == "box":
            m = trimesh.creation.box(extents=2 * size)
        else:
            m = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[8, 8])
            m.apply_transform(make_pose(axis_angle_to_matrix([0, np.pi / 2, 0])))  # trimesh: along z -> x
        m.apply_transform(pose)
        parts.append(m)
    return trimesh.util.concatenate(parts)


def _frame_from_normal(normal: np.ndarray, roll: float) -> np.ndarray:
    """A rotation whose z axis is ``normal`` and whose x axis is rolled by ``roll`` about it."""
    z = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    return np.stack([c * x + s * y, -s * x + c * y, z], axis=1)


def solve_grasp(
    mesh: trimesh.Trimesh,
    rng: np.random.Generator,
    sdf: SignedDistance | None = None,
    attempts: int = APPROACH_ATTEMPTS,
    free_grasps: Callable[[HandGrasp], int] | None = None,
) -> HandGrasp:
    """Pose the hand on ``mesh``: try several approach directions, keep the best plausible grasp.

    Plausible = at least three fingers (thumb included) touch, nothing penetrates more than 3 mm, and
    the hand leaves the object free for a gripper: with ``free_grasps`` (the count of the robot's
    candidate grasps this hand leaves clear), at least ``MIN_FREE_GRASPS`` robot grasps remain (a hand
    that blocks every grasp makes a scene no robot can solve); without it, the hand covers at most 35 %
    of the surface. Coverage above 35 % lowers the score either way.
    """
    sdf = sdf or SignedDistance(mesh)
    surface = mesh.sample(400, seed=int(rng.integers(2**31)))
    side = "right" if rng.random() < 0.5 else "left"
    scale = float(rng.uniform(0.85, 1.15))
    palm = palm_points(scale)
    radius = float(np.linalg.norm(mesh.extents)) / 2 + 0.05
    bonus = FREE_BONUS if free_grasps is not None else 0.0
    open_fingers = sample_segments(finger_segments(side, scale, np.zeros(5))).reshape(-1, 3)
    # the fingers at every curl step, in the hand frame (the same for every approach)
    segs = np.stack([finger_segments(side, scale, np.full(5, c)) for c in CURL_STEPS])  # (C,5,3,2,3)
    curled = sample_segments(segs).reshape(-1, 3)
    best, best_score = None, -np.inf
    for _ in range(attempts):
        approach = unit_vector(rng.random(2))  # from the object centre towards the palm
        rot = _frame_from_normal(-approach, float(rng.uniform(0, 2 * np.pi)))
        # (1) slide the open hand in along -approach until palm or straight fingers come within 4 mm.
        offsets = np.linspace(radius, 0.0, 80)
        pts = (np.concatenate([palm, open_fingers]) @ rot.T)[None] + offsets[:, None, None] * approach
        margin = np.concatenate([np.zeros(len(palm)), np.full(len(open_fingers), FINGER_RADIUS * scale)])
        dmin = (sdf.within(pts, SLIDE_STOP + margin.max()) - margin).min(axis=1)
        hit = np.nonzero(dmin <= SLIDE_STOP)[0]
        if len(hit) == 0:
            continue
        T = make_pose(rot, offsets[hit[0]] * approach)
        # (2) curl each finger until it touches, never past the penetration tolerance.
        curled_world = transform_points(T, curled).reshape(len(CURL_STEPS), 5, -1, 3)
        d = sdf.within(curled_world, CONTACT_TOL + FINGER_RADIUS * scale) - FINGER_RADIUS * scale
        curls, touches, rejected = np.zeros(5), np.zeros(5, bool), False
        for f in range(5):
            # curl as far as possible before the first curl that sinks in deeper than the tolerance
            bad = d[:, f].min(axis=1) < -PENETRATION_TOL
            limit = int(np.argmax(bad)) if bad.any() else len(CURL_STEPS)
            if limit == 0:
                rejected = True  # this finger penetrates even when straight: reject the approach
                break
            curls[f] = CURL_STEPS[limit - 1]
            touches[f] = d[limit - 1, f].min() <= CONTACT_TOL
        if rejected:
            continue
        touching, thumb_touch = int(touches.sum()), bool(touches[FINGER_NAMES.index("thumb")])
        grasp_pts = np.concatenate(
            [palm, sample_segments(finger_segments(side, scale, curls)).reshape(-1, 3)]
        )
        world_hand = transform_points(T, grasp_pts)
        near = np.linalg.norm(surface[:, None] - world_hand[None], axis=-1).min(axis=1) < 0.02
        covered = float(near.mean())
        score = touching + 2 * thumb_touch - 10 * max(0.0, covered - MAX_COVERAGE)
        # the count of free robot grasps, when given, says directly what the coverage cap stands for
        plausible = touching >= 3 and thumb_touch and (free_grasps is not None or covered <= MAX_COVERAGE)
        if score + bonus * plausible <= best_score:
            continue  # cannot beat the best even if it leaves every robot grasp free
        curl_tuple = tuple(float(c) for c in curls)
        grasp = HandGrasp(side, scale, curl_tuple, tuple(map(tuple, T)), touching, covered)
        if free_grasps is not None and plausible:  # the count is the costly part: plausible poses only
            free = free_grasps(grasp)
            grasp = replace(grasp, free_grasps=free)
            score += bonus * min(free, MIN_FREE_GRASPS) / MIN_FREE_GRASPS
            plausible = free >= MIN_FREE_GRASPS
        if score > best_score:
            best, best_score = grasp, score
        if plausible:
            break
    if best is None:
        raise RuntimeError("no approach direction gives a hand pose without deep penetration")
    return best


def _hand_grasp_from_json(text: str) -> HandGrasp:
    fields = json.loads(text)
    fields["curls"] = tuple(float(c) for c in fields["curls"])
    fields["pose_in_object"] = tuple(tuple(float(x) for x in row) for row in fields["pose_in_object"])
    return HandGrasp(**fields)


def _count_free_robot_grasps(object_id: int) -> Callable[[HandGrasp], int]:
    grasps = object_grasps(object_id)  # the robot's grasps, cached per object
    return lambda hand: len(filter_against_hand(grasps, hand))


@functools.lru_cache(maxsize=4096)
def object_hand_grasp(object_id: int, grasp_index: int) -> HandGrasp:
    """Grasp ``grasp_index`` of the object's hand-grasp set (as DexGraspNet gives a set per object),
    solved once and cached on disk by mesh content, since it counts the robot grasps it leaves free."""
    from .objects.collision import HAND_GRASPS_DIR, cache_dir, mesh_hash
    from .objects.library import object_mesh, object_rng

    mesh = object_mesh(object_id)
    # the solver's version and that of the robot grasps it counts (their sampler and number)
    versions = f"v{HAND_GRASP_VERSION}_g{GRASP_VERSION}x{NUM_SAMPLED}"
    path = cache_dir() / HAND_GRASPS_DIR / f"{mesh_hash(mesh)}_{versions}_{grasp_index}.json"
    if path.exists():
        try:
            return _hand_grasp_from_json(path.read_text())
        except (ValueError, TypeError, KeyError) as exc:  # a damaged cache file: solve it again
            log.warning("%s is not a cached hand grasp (%s); solving it again", path, exc)
    rng = object_rng(object_id, f"hand-grasp-{grasp_index}")
    grasp = solve_grasp(mesh, rng, free_grasps=_count_free_robot_grasps(object_id))
    if grasp.free_grasps < MIN_FREE_GRASPS:  # make_scene moves on to the next hand grasp
        log.info(
            "object %d, hand grasp %d: the best hand pose leaves %d robot grasps free (< %d)",
            object_id,
            grasp_index,
            grasp.free_grasps,
            MIN_FREE_GRASPS,
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(asdict(grasp)))
    os.replace(tmp, path)
    return grasp


HAND_CLEARANCE = 0.006  # metres every scene's candidate grasp keeps from the person's hand


def filter_against_hand(
    grasps: np.ndarray, hand_grasp, clearance: float = HAND_CLEARANCE, gripper: np.ndarray | None = None
) -> np.ndarray:
    """Grasps whose open gripper (``gripper``, TCP-frame points; default ``gripper_points``, what the
    scenes and the hand's solver use), and the region its fingers sweep when closing, keep ``clearance``
    from the person's hand (grasps and hand both in the object frame; the hand's exact distance, from
    the box and capsules the simulator collides with)."""
    return grasps[clear_of_hand(grasps, hand_grasp, clearance, gripper)]


def clear_of_hand(
    grasps: np.ndarray, hand_grasp, clearance: float = HAND_CLEARANCE, gripper: np.ndarray | None = None
) -> np.ndarray:
    """(N,) whether each grasp keeps ``clearance`` from the hand: ``filter_against_hand``'s test, as a mask
    (``hand_margins(g, h, p) > clearance``, without measuring the grasps already found too close whole)."""
    keep = np.zeros(len(grasps), bool)
    if len(grasps) == 0:
        return keep
    T = hand_grasp.T_obj_hand
    # the closing region first: it is where a hand holding the object usually is, so most blocked
    # grasps are found after a few points and the rest are only checked for the grasps still clear
    gpts = np.concatenate([closing_region_points(), gripper_points() if gripper is None else gripper])
    alive, prims = np.arange(len(grasps)), hand_primitives(hand_grasp)
    for chunk in np.array_split(gpts, max(8, len(gpts) // 128)):
        g = grasps[alive]
        world = np.einsum("nij,pj->npi", g[:, :3, :3], chunk) + g[:, None, :3, 3]
        local = (world - T[:3, 3]) @ T[:3, :3]  # into the hand frame
        alive = alive[hand_distance(hand_grasp, local, prims).min(axis=1) > clearance]
        if len(alive) == 0:
            break
    keep[alive] = True
    return keep


def hand_margins(grasps: np.ndarray, hand_grasp, gripper: np.ndarray | None = None) -> np.ndarray:
    """(N,) metres each grasp's open gripper (``gripper``, as in ``filter_against_hand``) and the region its
    fingers sweep when closing keep from the person's hand (grasps and hand in the object frame): what
    ``filter_against_hand`` tests, measured whole, so ``filter_against_hand(g, h, c, p)`` is
    ``g[hand_margins(g, h, p) > c]``."""
    if len(grasps) == 0:
        return np.zeros(0)
    T = hand_grasp.T_obj_hand
    gpts = np.concatenate([closing_region_points(), gripper_points() if gripper is None else gripper])
    prims, margins = hand_primitives(hand_grasp), []
    for chunk in np.array_split(grasps, max(1, len(grasps) * len(gpts) // 200_000)):  # bounded memory
        world = np.einsum("nij,pj->npi", chunk[:, :3, :3], gpts) + chunk[:, None, :3, 3]
        local = (world - T[:3, 3]) @ T[:3, :3]
        d = hand_distance(hand_grasp, local.reshape(-1, 3), prims)
        margins.append(d.reshape(len(chunk), -1).min(axis=1))
    return np.concatenate(margins)


@functools.lru_cache(maxsize=1024)
def scene_grasps(object_id: int, hand_grasp) -> np.ndarray:
    """Candidate grasps for one scene: the object's grasps that stay clear of the person's hand."""
    return filter_against_hand(object_grasps(object_id), hand_grasp)


def scene_grasps_clear_of_collision(object_id: int, hand_grasp) -> np.ndarray:
    """``scene_grasps`` less those whose gripper, as the simulator collides with it
    (``gripper_collision_points``: the palm's front and the whole fingers too), comes within the same 6 mm
    of the hand: the experts' stricter candidate set (``PlannerConfig.hand_check`` "collision"). The
    scene itself, and the hand's solver, keep ``scene_grasps``."""
    return scene_grasps(object_id, hand_grasp)[scene_grasps_collision_clear(object_id, hand_grasp)]


@functools.lru_cache(maxsize=256)
def scene_grasps_collision_clear(object_id: int, hand_grasp) -> np.ndarray:
    """(N,) which of ``scene_grasps`` keep the 6 mm with the gripper's collision shapes too (once a scene:
    the experts ask every step)."""
    return clear_of_hand(scene_grasps(object_id, hand_grasp), hand_grasp, gripper=gripper_collision_points())
