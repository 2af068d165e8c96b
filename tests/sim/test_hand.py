"""The user's room: articulated hand, the D435 model, visibility, and hand extraction."""

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from sim.hand import HandModel
from sim.hand_camera import HandCameraConfig, depth_noise_sd_m, depth_to_d435_mm, render_hand_camera
from sim.hand_extraction import extract_hand, extract_hand_skin, extraction_iou, iou
from sim.trial_maker import RecordConfig, TrialMaker
from sim.user import user_style


@pytest.fixture(scope="module")
def maker():
    m = TrialMaker(RecordConfig(out=Path("unused"), trials=1))
    yield m
    m.close()


@pytest.fixture(scope="module")
def trials(maker):
    return [maker.make(21, i) for i in range(3)]


def test_camera_geometry_is_a_scaled_d435():
    cam = HandCameraConfig()
    assert (cam.width, cam.height) == (80, 60)
    assert cam.focal_px == pytest.approx(48.0)
    assert cam.pinhole.fov_h_deg == pytest.approx(79.6, abs=0.2)
    assert cam.pinhole.fov_v_deg == pytest.approx(64.0, abs=0.2)
    with pytest.raises(ValueError):
        HandCameraConfig(80, 80).validate()


def test_depth_noise_invalid_band_and_range():
    cfg = HandCameraConfig()
    rng = np.random.default_rng(0)
    hit = np.ones((60, 80), bool)
    for z in (0.5, 1.0):
        mm = depth_to_d435_mm(np.full((60, 80), z), hit, cfg, rng)
        band = int(np.ceil(cfg.focal_px * 0.05 / z))
        assert np.all(mm[:, : band - 1] == 0) and np.mean(mm[:, band + 1:] > 0) > 0.99
        valid = mm[:, band + 1:][mm[:, band + 1:] > 0].astype(float) / 1000
        assert np.mean(valid) == pytest.approx(z, abs=0.002)
        assert np.std(valid) == pytest.approx(depth_noise_sd_m(z), rel=0.3, abs=0.0004)  # + 1 mm quantisation
    assert np.all(depth_to_d435_mm(np.full((60, 80), 0.1), hit, cfg, rng) == 0)  # too close
    assert np.all(depth_to_d435_mm(np.full((60, 80), 3.5), hit, cfg, rng) == 0)  # too far
    assert np.all(depth_to_d435_mm(np.full((60, 80), 0.5), ~hit, cfg, rng) == 0)  # no return
    step = np.full((60, 80), 0.5)
    step[:, 40:] = 0.9
    mm = depth_to_d435_mm(step, hit, cfg, rng)
    assert np.mean(mm[:, 39:41] == 0) > 0.3 and np.mean(mm[:, 20:30] == 0) < 0.02  # edges drop out


def test_hand_aperture_follows_the_request():
    c = p.connect(p.DIRECT)
    try:
        hand = HandModel(c, user_style("ana"))
        lo, hi = hand.aperture_range_m
        assert lo < 0.02 and hi > 0.11
        R = np.eye(3)
        for a in np.linspace(0.02, 0.11, 6):
            hand.set_pose(np.array([0.3, 0.0, 0.9]), R, a, 0.0)
            assert hand.measured_aperture_m() == pytest.approx(a, abs=0.004)
    finally:
        p.disconnect(c)


def test_hand_visible_for_the_whole_reach(trials):
    for t in trials:
        skin = t["hand_mask"].reshape(len(t["t_s"]), -1).sum(1)
        assert skin.min() >= 15, skin.min()
    # the hand moves through the view and its image differs between start and end
    for t in trials:
        a, b = t["hand_mask"][0], t["hand_mask"][-1]
        assert iou(a, b) < 0.5


def _hand_image_u(t, point_room):
    cam_T_room = np.linalg.inv(t["room_T_hand_camera"])
    pc = cam_T_room[:3, :3] @ point_room + cam_T_room[:3, 3]
    uvw = t["hand_intrinsics"] @ pc
    return uvw[0] / uvw[2]


def test_reach_direction_separates_the_cups(trials):
    """Cups keep their left-right order from the robot image to the user's space, and the reach
    ends closest (in the hand image) to where the target cup is perceived."""
    from sim.user import UserStyle, perceived_target_m

    separated = 0
    for t in trials:
        style = UserStyle.from_json(t["user_style"])
        us = np.array([_hand_image_u(t, perceived_target_m(c + [0, 0, 0.05], t["robot_world_T_camera"], style))
                       for c in t["cup_positions_m"]])
        robot_x = np.array([(b[0] + b[2]) / 2 for b in t["cup_bboxes_px"]])
        assert list(np.argsort(us)) == list(np.argsort(robot_x))
        end_u = _hand_image_u(t, t["grip_center_m"][-1])
        others = np.delete(us, t["target_index"])
        if np.min(np.abs(others - us[t["target_index"]])) > 10:  # clearly separated cups
            assert np.argmin(np.abs(us - end_u)) == t["target_index"]
            separated += 1
    assert separated >= 1  # (the end-point check above ran)


def test_no_cups_in_the_users_room_and_no_hand_in_the_robots_world(maker):
    scene = maker.scene(2)
    before = scene.reset(4)
    room = maker.room
    style = user_style("emil")
    from sim.user import room_T_hand_camera, rotation_from_ypr

    room.reset(style, 9, room_T_hand_camera(style))
    f = room.render(np.array([0.35, -0.05, 0.9]), rotation_from_ypr(0.2, 0.0, 0.5), 0.07, 0.0)
    assert f["hand_mask"].sum() > 0
    after = scene.observe()
    for k in ("rgb", "depth_mm", "affordance", "cup_instance"):
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)
    assert room.client != scene.client
    # cups are meshes (what the shape test below tells apart) ...
    for cup in scene.cups:
        assert p.GEOM_MESH in {s[2] for s in p.getVisualShapeData(cup.body_id, physicsClientId=scene.client)}
    # ... and the room has none: boxes, spheres and capsules only (no cylinders either)
    allowed = {p.GEOM_BOX, p.GEOM_SPHERE, p.GEOM_CAPSULE}
    room_bodies = {p.getBodyUniqueId(i, physicsClientId=room.client)
                   for i in range(p.getNumBodies(physicsClientId=room.client))}
    for body in room_bodies:
        for shape in p.getVisualShapeData(body, physicsClientId=room.client):
            assert shape[2] in allowed, (body, shape[2])
    # the hand view's segmentation: room bodies only (the hand and more), and the hand mask is
    # exactly the hand's skin bodies in it
    seg = render_hand_camera(room.client, room.camera, room.room_T_camera, room.lighting, room.sensor,
                             np.random.default_rng(0))["segmentation"]
    body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
    visible = {int(b) for b in np.unique(body) if b >= 0}
    assert visible <= room_bodies and visible & set(room.hand.skin_bodies) and visible - set(room.hand.arm_bodies)
    np.testing.assert_array_equal(f["hand_mask"], np.isin(body, room.hand.skin_bodies))


def test_hand_extraction_is_from_rgb_and_overlaps_ground_truth(trials):
    t = trials[0]
    learned = extraction_iou(t["hand_rgb"], t["hand_mask"])
    skin = extraction_iou(t["hand_rgb"], t["hand_mask"], method="skin")
    assert learned.mean() > 0.5, learned.mean()
    assert learned.mean() > skin.mean()
    blank = np.zeros((60, 80, 3), np.uint8)
    assert not extract_hand(blank).any() and not extract_hand_skin(blank).any()
    with pytest.raises(ValueError):
        extract_hand(np.zeros((60, 80), np.uint8))
