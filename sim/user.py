"""The simulated user: style parameters, the robot-view -> perceived-target mapping, the
grasp-type rule and the reach/preshape generator.

Frames. The user's room has its own world frame ("room"): x forward (away from the user),
y to the user's left, z up, metres; the floor is z = 0 and the user sits at the origin.
The HMD eye frame and the D435 frame use the optical convention (x right, y down, z forward).

Nothing here touches PyBullet: the reach is a set of time series (grip centre, grip
aperture, wrist roll, ...) that ``sim.hand`` turns into an articulated hand pose per frame.
See docs/user-model.md for the model and its calibration against human data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.config_groups import from_settings, settings, settings_of

# ----------------------------------------------------------------------------- room geometry
EYE_HEIGHT_M = 1.20  # HMD eye centre above the floor (seated adult)
DESK_HEIGHT_M = 0.74  # the user's own desk, which the hand rests on between reaches
ARM_UPPER_M = 0.29  # shoulder -> elbow for hand_scale 1
ARM_FOREARM_M = 0.26  # elbow -> wrist for hand_scale 1


@dataclass(frozen=True)
class ReachTiming:
    """When the reach happens and how long it takes: minimum jerk (Flash & Hogan) in two
    overlapping parts, see reach_trajectory."""

    movement_time_s: float = 1.60  # onset -> end (speed < 5 % of peak) for a 0.45 m reach
    # from the start of the recording to movement onset: the recording is motion-triggered (it
    # starts when the hand starts moving), so this is only the recorder's small pre-trigger lead
    onset_delay_s: float = 0.025
    speed_variation: float = 0.08  # trial-to-trial sd of log movement time
    tail_exponent: float = 5.1  # time warp of the long homing component (1 = plain minimum jerk)
    tail_share: float = 0.79  # share of the distance covered by the homing component


@dataclass(frozen=True)
class ReachPath:
    """Where the grip centre goes: the bow off the straight line and where it ends."""

    path_curvature: float = 0.22  # max deviation from the straight line / reach length
    curvature_angle_rad: float = 0.0  # bow direction, rotated about the reach axis from "up"
    endpoint_scatter_m: float = 0.010  # sd of the endpoint per axis
    handedness_offset_m: float = 0.0  # lateral bias of the endpoint (room y, + = left)
    tremor_m: float = 0.0007  # physiological tremor amplitude (8-12 Hz)


@dataclass(frozen=True)
class Preshape:
    """The hand's shape on the way: grip aperture (its maximum, MGA, and when) and wrist roll."""

    mga_time_fraction: float = 0.55  # time of maximum grip aperture / movement time
    mga_time_sd: float = 0.12  # trial-to-trial sd of that fraction
    aperture_intercept_m: float = 0.063  # MGA = intercept + slope * size of the part to grasp
    aperture_slope: float = 0.5
    handle_roll_rad: float = math.radians(35)  # wrist roll at a handle pinch (0 = palm down)
    wrap_roll_rad: float = math.radians(80)  # wrist roll at a wrap grasp (90 = thumb up)


@dataclass(frozen=True)
class Body:
    """The seated person: where the head looks, how far away the robot's cups seem, where the
    hand rests and how big it is."""

    head_pitch_rad: float = math.radians(45)  # HMD eye axis below the horizontal
    reach_gain: float = 0.92  # perceived distance / robot-camera distance (see perceived_target_m)
    rest_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # start posture offset (room)
    hand_scale: float = 1.0


@dataclass(frozen=True)
class Appearance:
    """What the hand camera sees of the person: skin and sleeve (sRGB in [0, 1])."""

    skin_rgb: tuple[float, float, float] = (0.80, 0.60, 0.47)
    sleeve_rgb: tuple[float, float, float] = (0.20, 0.25, 0.45)
    sleeve_fraction: float = 0.5  # share of the forearm covered by the sleeve


@dataclass(frozen=True)
class UserStyle:
    """One simulated person, in groups (``sim.config_groups``): ``style.timing.movement_time_s``.
    Recordings store it flat, one key per setting (``to_json``). Distances in metres, times in
    seconds, angles in radians."""

    name: str = "default"
    timing: ReachTiming = field(default_factory=ReachTiming)
    path: ReachPath = field(default_factory=ReachPath)
    preshape: Preshape = field(default_factory=Preshape)
    body: Body = field(default_factory=Body)
    appearance: Appearance = field(default_factory=Appearance)

    def to_json(self) -> dict:
        """The flat dict a recording's ``user_style`` holds (tuples as lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings(self).items()}

    @staticmethod
    def from_json(d: dict) -> UserStyle:
        names = {s.name for s in settings_of(UserStyle)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"user_style has unknown fields {sorted(unknown)}")
        return from_settings(UserStyle, {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


SKIN_TONES = (  # sRGB in [0, 1], light to dark
    (0.93, 0.78, 0.67), (0.87, 0.68, 0.55), (0.78, 0.58, 0.44), (0.66, 0.46, 0.33),
    (0.52, 0.35, 0.24), (0.40, 0.27, 0.19),
)


def sample_user_style(seed: int, name: str | None = None) -> UserStyle:
    """A random person from the population prior (ranges bracket the human data's spread)."""
    rng = np.random.default_rng([int(seed), 0x05E2])
    sleeve_hue = rng.uniform(0, 1)
    import colorsys

    # sleeves are never skin-coloured (hue 0.02-0.11 with mid saturation is skipped)
    if 0.0 <= sleeve_hue <= 0.12:
        sleeve_hue += 0.2
    sleeve = colorsys.hsv_to_rgb(sleeve_hue, rng.uniform(0.3, 0.9), rng.uniform(0.15, 0.85))
    skin = np.array(SKIN_TONES[int(rng.integers(len(SKIN_TONES)))]) * rng.uniform(0.95, 1.05, 3)
    # the draws in this order (the named users are these numbers), given by flat name
    return from_settings(UserStyle, dict(
        name=name or f"user-seed-{seed}",
        movement_time_s=float(rng.uniform(1.35, 1.95)),
        tail_exponent=float(rng.uniform(4.4, 5.8)),
        tail_share=float(rng.uniform(0.75, 0.83)),
        path_curvature=float(rng.uniform(0.14, 0.30)),
        curvature_angle_rad=float(rng.uniform(-0.6, 0.6)),
        onset_delay_s=float(rng.uniform(0.0, 0.05)),  # pre-trigger lead, 0-1.5 frames at 30 fps
        speed_variation=float(rng.uniform(0.05, 0.12)),
        endpoint_scatter_m=float(rng.uniform(0.005, 0.015)),
        tremor_m=float(rng.uniform(0.0003, 0.0015)),
        mga_time_fraction=float(rng.uniform(0.45, 0.68)),
        mga_time_sd=float(rng.uniform(0.06, 0.14)),
        aperture_intercept_m=float(rng.uniform(0.057, 0.070)),
        aperture_slope=float(rng.uniform(0.40, 0.60)),
        handle_roll_rad=float(math.radians(rng.uniform(25, 45))),
        wrap_roll_rad=float(math.radians(rng.uniform(70, 90))),
        head_pitch_rad=float(math.radians(rng.uniform(42, 48))),
        reach_gain=float(rng.uniform(0.86, 0.98)),
        rest_offset_m=tuple(float(v) for v in rng.uniform([-0.03, -0.04, 0.0], [0.03, 0.04, 0.02])),
        handedness_offset_m=float(rng.uniform(-0.02, 0.02)),
        hand_scale=float(rng.uniform(0.9, 1.1)),
        skin_rgb=tuple(float(v) for v in np.clip(skin, 0, 1)),
        sleeve_rgb=tuple(float(v) for v in sleeve),
        sleeve_fraction=float(rng.uniform(0.2, 0.8)),
    ))


# Named people. Training data is drawn from TRAIN_USERS; HELD_OUT_USERS never appear in it.
TRAIN_USERS = ("ana", "ben", "chen", "dara", "emil", "fatou")
HELD_OUT_USERS = ("gus", "hana")
NAMED_USERS: dict[str, UserStyle] = {
    name: sample_user_style(1000 + k, name) for k, name in enumerate(TRAIN_USERS + HELD_OUT_USERS)
}


def user_style(name: str) -> UserStyle:
    if name == "default":
        return UserStyle()
    if name not in NAMED_USERS:
        raise ValueError(f"unknown user {name!r}; known: default, {', '.join(NAMED_USERS)}")
    return NAMED_USERS[name]


# ----------------------------------------------------------------------------- room poses
def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def room_T_eye(style: UserStyle) -> np.ndarray:
    """Pose of the HMD eye (optical frame) in the room: looking along +x, pitched down."""
    # optical axes for a level, forward-looking eye: x_opt = -y_room, y_opt = -z_room, z_opt = +x_room
    level = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    T = np.eye(4)
    T[:3, :3] = level @ _rot_x(-style.body.head_pitch_rad)  # pitch down about the optical x axis
    T[:3, 3] = [0.0, 0.0, EYE_HEIGHT_M]
    return T


EYE_T_D435 = np.eye(4)
EYE_T_D435[:3, :3] = _rot_x(-math.radians(8))  # the D435 sits 8 deg further down than the eye axis
EYE_T_D435[:3, 3] = [0.0, -0.035, 0.06]  # 3.5 cm above, 6 cm in front of the eyes


def room_T_hand_camera(style: UserStyle) -> np.ndarray:
    return room_T_eye(style) @ EYE_T_D435


def shoulder_m(style: UserStyle) -> np.ndarray:
    """Right shoulder in the room."""
    return np.array([-0.02, -0.18, EYE_HEIGHT_M - 0.24])


def rest_grip_m(style: UserStyle) -> np.ndarray:
    """Grip centre (thumb-index midpoint) at rest: right hand resting on the desk."""
    return np.array([0.22, -0.13, DESK_HEIGHT_M + 0.035]) + np.array(style.body.rest_offset_m)


# ----------------------------------------------------------------------------- the mapping
def perceived_target_m(point_world: np.ndarray, world_T_camera: np.ndarray, style: UserStyle) -> np.ndarray:
    """Where in the user's room the user perceives a point of the robot's world.

    Assumptions (the HMD registration): the HMD shows the robot head camera's image with the
    camera's own field of view, and the user's eye sits where the camera is, looking along its
    optical axis. So a point keeps its *ray*: its direction in the HMD eye frame equals its
    direction in the robot camera's optical frame (bearing and elevation, i.e. its pixel).
    Depth is perceived from the HMD's stereo pair but rescaled into the user's own arm space:
    distance_user = reach_gain * distance_robot (reach_gain ~0.86-0.98 per user), then capped
    at 95 % of the arm's length from the shoulder. Eye pose in the room: ``room_T_eye(style)``.
    Returns the point in the room frame (metres).
    """
    camera_T_world = np.linalg.inv(world_T_camera)
    pc = camera_T_world[:3, :3] @ np.asarray(point_world, float) + camera_T_world[:3, 3]
    dist = float(np.linalg.norm(pc))
    if pc[2] <= 0 or dist < 1e-6:
        raise ValueError("the point is behind the robot camera; the user cannot see it")
    ray = pc / dist
    T = room_T_eye(style)
    p_room = T[:3, :3] @ (style.body.reach_gain * dist * ray) + T[:3, 3]
    # keep it within the arm's reach (grip centre ~8 cm beyond the wrist)
    s = shoulder_m(style)
    reach = 0.95 * (ARM_UPPER_M + ARM_FOREARM_M + 0.08) * style.body.hand_scale
    v = p_room - s
    if np.linalg.norm(v) > reach:
        p_room = s + v * (reach / np.linalg.norm(v))
    return p_room


def room_direction_from_camera(direction_world: np.ndarray, world_T_camera: np.ndarray, style: UserStyle) -> np.ndarray:
    """A world direction as the user perceives it in the room (same rotation as the mapping)."""
    d_cam = world_T_camera[:3, :3].T @ np.asarray(direction_world, float)
    return room_T_eye(style)[:3, :3] @ d_cam


# ----------------------------------------------------------------------------- grasp rule
HANDLE_FACING_MAX_RAD = math.radians(90)
MIN_HANDLE_PIXELS = 4


def handle_angle_to_user_rad(cup, world_T_camera: np.ndarray) -> float:
    """Angle between the handle's direction and the direction from the cup to the viewer
    (0: the handle points straight at the user; pi: straight away), signed + when the handle
    points to the viewer's right (the image's right), - to the left."""
    to_cam = world_T_camera[:2, 3] - np.asarray(cup.position_m)[:2]
    a_view = math.atan2(to_cam[1], to_cam[0])
    return float((cup.handle_yaw_rad - a_view + math.pi) % (2 * math.pi) - math.pi)


def grasp_type_for(cup, world_T_camera: np.ndarray, affordance: np.ndarray, cup_instance: np.ndarray) -> str:
    """The grasp the user intends for ``cup``.

    Rule: "handle" when the handle is presented to the user, i.e. it points to the user's half
    (|angle between handle direction and cup->viewer direction| <= 90 deg) AND at least
    MIN_HANDLE_PIXELS handle-grasp pixels of this cup are visible in the robot view;
    otherwise "wrap" (the handle is behind the cup or hidden, so the body is grasped).
    """
    n_handle = int(np.count_nonzero((cup_instance == cup.index) & (affordance == 3)))
    facing = abs(handle_angle_to_user_rad(cup, world_T_camera)) <= HANDLE_FACING_MAX_RAD
    return "handle" if (facing and n_handle >= MIN_HANDLE_PIXELS) else "wrap"


def grasp_point_world(cup, grasp_type: str, world_T_camera: np.ndarray) -> np.ndarray:
    """Where the fingers close: the handle's middle, or the near side of the body."""
    if grasp_type == "handle":
        return np.asarray(cup.handle_center_m(), float)
    to_cam = world_T_camera[:3, 3] - np.asarray(cup.position_m, float)
    to_cam[2] = 0
    to_cam /= max(np.linalg.norm(to_cam), 1e-9)
    return np.asarray(cup.position_m, float) + 0.5 * cup.radius_m * to_cam + np.array([0, 0, 0.5 * cup.height_m])


def grasp_part_size_m(cup, grasp_type: str) -> float:
    """Size of what the hand must enclose: the handle tube (pinch) or the cup's diameter."""
    return 2.0 * cup.handle_tube_m if grasp_type == "handle" else 2.0 * cup.radius_m


# ----------------------------------------------------------------------------- the reach
def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """Flash & Hogan position profile 10 t^3 - 15 t^4 + 6 t^5, clipped to [0, 1]."""
    t = np.clip(tau, 0.0, 1.0)
    return t**3 * (10 - 15 * t + 6 * t * t)


@dataclass(frozen=True)
class ReachGoal:
    """What the reach is for, in the room frame."""

    target_m: np.ndarray  # grip centre at the end of the reach
    grasp_type: str  # "handle" | "wrap"
    part_size_m: float  # what the hand must enclose
    handle_angle_rad: float = 0.0  # handle_angle_to_user_rad of the target (handle grasps)


@dataclass(frozen=True)
class ReachSample:
    """Per-trial random draws (so that a trial can be regenerated exactly)."""

    onset_s: float
    movement_time_s: float
    mga_time_fraction: float
    mga_offset_m: float  # trial-to-trial variation of the maximum grip aperture
    curvature: float  # this trial's path curvature
    endpoint_m: np.ndarray
    tremor_phase: np.ndarray  # (3, 2)
    tremor_hz: np.ndarray  # (2,)


def sample_reach(style: UserStyle, goal: ReachGoal, start_m: np.ndarray, rng: np.random.Generator) -> ReachSample:
    dist = float(np.linalg.norm(goal.target_m - start_m))
    mt = style.timing.movement_time_s * (max(dist, 0.05) / 0.45) ** 0.25 * math.exp(rng.normal(0, style.timing.speed_variation))
    endpoint = goal.target_m + rng.normal(0, style.path.endpoint_scatter_m, 3) + np.array([0, style.path.handedness_offset_m, 0])
    return ReachSample(
        onset_s=float(max(0.0, style.timing.onset_delay_s * math.exp(rng.normal(0, 0.25)))),
        movement_time_s=float(mt),
        mga_time_fraction=float(np.clip(style.preshape.mga_time_fraction + rng.normal(0, style.preshape.mga_time_sd), 0.3, 0.85)),
        mga_offset_m=float(rng.normal(0, 0.009)),
        curvature=float(max(0.0, style.path.path_curvature + rng.normal(0, 0.04))),
        endpoint_m=endpoint,
        tremor_phase=rng.uniform(0, 2 * math.pi, (3, 2)),
        tremor_hz=rng.uniform(8.0, 12.0, 2),
    )


def reach_trajectory(style: UserStyle, goal: ReachGoal, start_m: np.ndarray, sample: ReachSample,
                     t_s: np.ndarray, rest_aperture_m: float = 0.015) -> dict[str, np.ndarray]:
    """The reach sampled at times ``t_s`` (seconds from the start of the recording).

    Returns ``grip_center_m`` (T,3) room frame, ``aperture_m`` (T,), ``progress`` (T,) transport
    progress 0..1, ``shape_progress`` (T,) how far wrist orientation/finger shape have moved from
    rest to the grasp (0..1), ``onset_s``, ``movement_time_s``.
    """
    t = np.asarray(t_s, float)
    t0, mt = sample.onset_s, sample.movement_time_s
    # A fast minimum-jerk stroke (duration 1.04 mt, starting 0.16 mt after onset) overlaps a
    # homing component: minimum jerk on warped time 1 - (1 - tau)^k over 1.87 mt, which starts
    # at once and decelerates slowly. Fitted to the mean normalised speed and progress profiles
    # of the human data (peak speed early, long low-speed approach); scaled so the 5 %-of-peak
    # speed rule measures a duration of ~mt.
    tau1 = np.clip((t - t0) / (1.87 * mt), 0.0, 1.0)
    a1 = style.timing.tail_share
    s = a1 * minimum_jerk(1 - (1 - tau1) ** style.timing.tail_exponent) + (1 - a1) * minimum_jerk((t - t0 - 0.16 * mt) / (1.04 * mt))
    p0, p1 = np.asarray(start_m, float), sample.endpoint_m
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    u = axis / max(length, 1e-9)
    up = np.array([0.0, 0.0, 1.0])
    n = up - (up @ u) * u
    n = n / max(np.linalg.norm(n), 1e-9)
    b = np.cross(u, n)
    ca = style.path.curvature_angle_rad
    bow_dir = math.cos(ca) * n + math.sin(ca) * b
    bow = sample.curvature * length * 4 * s * (1 - s)
    pos = p0[None] + s[:, None] * axis[None] + bow[:, None] * bow_dir[None]
    tremor = np.zeros_like(pos)
    for k in range(2):
        tremor += np.sin(2 * math.pi * sample.tremor_hz[k] * t[:, None] + sample.tremor_phase[None, :, k])
    pos += 0.5 * style.path.tremor_m * tremor

    # grip aperture: opens from rest to the maximum (MGA) at mga_time_fraction, closes onto the part
    mga = style.preshape.aperture_intercept_m + style.preshape.aperture_slope * goal.part_size_m + sample.mga_offset_m
    mga = float(min(mga, 0.125 * style.body.hand_scale))
    final = goal.part_size_m + 0.010
    t_mga = t0 + sample.mga_time_fraction * mt
    open_phase = minimum_jerk((t - t0) / max(t_mga - t0, 1e-3))
    close_phase = minimum_jerk((t - t_mga) / max(t0 + mt - t_mga, 1e-3))
    aperture = rest_aperture_m + (mga - rest_aperture_m) * open_phase - (mga - final) * close_phase
    shape = minimum_jerk((t - t0) / (0.7 * mt))
    return {"grip_center_m": pos, "aperture_m": aperture, "progress": s, "shape_progress": shape,
            "onset_s": t0, "movement_time_s": mt}


def hand_orientation_params(style: UserStyle, goal: ReachGoal, start_m: np.ndarray,
                            shape_progress: np.ndarray, roll_override_rad: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Wrist yaw/pitch/roll (room frame, radians) and the curl of the non-pinching fingers.

    Rest: palm down on the desk, pointing forward-left. Handle grasp: the wrist turns toward the
    handle (yaw follows the handle's direction relative to the user), palm half pronated
    (``handle_roll_rad``), middle/ring/little curled, index-thumb pinch. Wrap grasp: thumb up,
    palm toward the cup body (``wrap_roll_rad``), all fingers extended around the body.
    """
    sh = shoulder_m(style)
    to_target = goal.target_m - sh
    bearing = math.atan2(to_target[1], to_target[0])
    if goal.grasp_type == "handle":
        yaw_goal = bearing - 0.6 * float(np.clip(goal.handle_angle_rad, -math.radians(80), math.radians(80)))
        roll_goal = style.preshape.handle_roll_rad + 0.25 * goal.handle_angle_rad
        pitch_goal = math.radians(-15)
        curl_goal = 1.0
    else:
        yaw_goal = bearing + math.radians(15)
        roll_goal = style.preshape.wrap_roll_rad
        pitch_goal = math.radians(-5)
        curl_goal = 0.0
    yaw_rest, pitch_rest, roll_rest = math.radians(20), math.radians(0), math.radians(10)
    k = np.asarray(shape_progress, float)
    yaw = yaw_rest + (yaw_goal - yaw_rest) * k
    pitch = pitch_rest + (pitch_goal - pitch_rest) * k
    roll = roll_rest + (roll_goal - roll_rest) * k if roll_override_rad is None else np.asarray(roll_override_rad, float)
    curl = 0.25 + (curl_goal - 0.25) * k
    return {"yaw_rad": yaw, "pitch_rad": pitch, "roll_rad": roll, "curl": curl}


def rotation_from_ypr(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Hand frame in the room: x along the fingers, y toward the thumb side, z dorsal."""
    return _rot_z(yaw) @ _rot_y(-pitch) @ _rot_x(roll)


def generate_reach(style: UserStyle, goal: ReachGoal, rng: np.random.Generator, n_frames: int = 60,
                   fps: float = 30.0) -> dict[str, np.ndarray]:
    """Per-frame hand kinematics of one reach (room frame): what ``sim.hand`` renders."""
    start = rest_grip_m(style)
    sample = sample_reach(style, goal, start, rng)
    t_s = np.arange(n_frames) / fps
    traj = reach_trajectory(style, goal, start, sample, t_s)
    ori = hand_orientation_params(style, goal, start, traj["shape_progress"])
    return {"t_s": t_s, **traj, **ori}


def kinematics_reach(style: UserStyle, goal: ReachGoal, csv_t_s: np.ndarray, csv_xyz_m: np.ndarray,
                     csv_aperture_m: np.ndarray, csv_roll_rad: np.ndarray | None, n_frames: int,
                     fps: float) -> dict[str, np.ndarray]:
    """A recorded wrist path replayed instead of the generator.

    Mapping: the CSV path is in its own frame and starts at the origin; its start->end chord is
    mapped onto the reach chord from the user's rest grip position to the perceived target by a
    similarity transform (uniform scale |chord_room| / |chord_csv|, then the rotation that takes
    the CSV chord onto the room chord while keeping the CSV's +z axis as close to room up as
    possible). Time is kept (the CSV is resampled at ``fps``; frames after its last sample hold
    the last pose). Wrist roll comes from the CSV when given, else from the grasp rule.
    """
    t_csv = np.asarray(csv_t_s, float) - float(csv_t_s[0])
    xyz = np.asarray(csv_xyz_m, float) - np.asarray(csv_xyz_m[0], float)
    start = rest_grip_m(style)
    chord_room = goal.target_m - start
    chord_csv = xyz[-1]
    lc, lr = float(np.linalg.norm(chord_csv)), float(np.linalg.norm(chord_room))
    if lc < 1e-3:
        raise ValueError("the CSV path ends where it starts (chord < 1 mm); cannot map it onto a reach")
    R = _frame_aligning(chord_csv, chord_room)
    path = start[None] + (lr / lc) * xyz @ R.T
    t_s = np.arange(n_frames) / fps
    pos = np.stack([np.interp(t_s, t_csv, path[:, j]) for j in range(3)], 1)
    aperture = np.interp(t_s, t_csv, np.asarray(csv_aperture_m, float))
    progress = np.clip(((pos - start) @ chord_room) / (lr * lr), 0, 1)
    roll = None if csv_roll_rad is None else np.interp(t_s, t_csv, np.asarray(csv_roll_rad, float))
    ori = hand_orientation_params(style, goal, start, progress, roll_override_rad=roll)
    return {"t_s": t_s, "grip_center_m": pos, "aperture_m": aperture, "progress": progress,
            "shape_progress": progress, **ori}


def _frame_aligning(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R with R a || b that maps the +z axis as close to +z as possible."""
    def frame(v):
        x = v / np.linalg.norm(v)
        z = np.array([0.0, 0.0, 1.0]) - x[2] * x
        if np.linalg.norm(z) < 1e-6:
            z = np.array([1.0, 0.0, 0.0]) - x[0] * x
        z /= np.linalg.norm(z)
        return np.stack([x, np.cross(z, x), z], 1)

    return frame(b) @ frame(a).T


def with_overrides(style: UserStyle, **kw) -> UserStyle:
    """``style`` with some settings changed, given by flat name (``tremor_m=0.0``)."""
    return from_settings(UserStyle, {**settings(style), **kw})
