"""Easy / Hard (issue 14): a light shown in the crop, by its own pixels. Analytic panoramas only
(cuboidmaps.testing.box_panorama), no Blender."""
import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import schema
from cuboidmaps.labeling import cuboids as cb
from cuboidmaps.labeling import pair_stage as ps
from cuboidmaps.labeling.model_inputs import view_angles
from cuboidmaps.labeling.pairs import PanoView
from cuboidmaps.testing import box_panorama

ROOM_LO, ROOM_HI = (0.0, 0.0, 0.0), (6.0, 3.0, 2.6)
CEILING = 5  # geometry.ray_box's face index of z = max


def _room(rid="r0", lo=ROOM_LO, hi=ROOM_HI):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    return schema.Room(rid, "room", ((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)), z0, z1)


def _ceiling_labels(room, world_box, ambient=700.0):
    """Labels of a room whose only light is the ceiling box world_box ((x0, y0), (x1, y1))."""
    cub = cb.plan_cuboid(room)
    origin, u, v, _, _ = cub.face_frame("ceiling")
    corners = np.array([[x, y, room.ceiling_z] for x in (world_box[0][0], world_box[1][0])
                        for y in (world_box[0][1], world_box[1][1])]) - origin
    us, vs = corners @ u, corners @ v
    box = [float(us.min()), float(vs.min()), float(us.max()), float(vs.max())]
    return {"cuboid": cub.to_json(), "faces": {"ceiling": {
        "ambient": {"scalar": ambient}, "light": {"present": True, "boxes_m": [box]}, "emitters": []}}}


def _looking_at(pose, point):
    return view_angles(np.asarray(point, float) - pose[:3, 3], pose)


def test_a_crop_showing_only_the_edge_of_a_large_panel_is_easy():
    # a 4 x 2 m ceiling panel over x 0.5..4.5; the camera at x = 5.5 looks at its last 0.3 m
    # through a 20 degree crop: the old 3x3 points at 20, 50 and 80 % of the box (x 1.3, 2.5,
    # 3.7) all lay outside the crop, and the pair was Hard (issue 14: 50 to 300 pixels of panel)
    room = _room()
    labels = _ceiling_labels(room, ((0.5, 0.5), (4.5, 2.5)))
    pose = cv.pose_from_position_yaw((5.5, 1.5, 1.2), 0.0)
    src = PanoView("k", "r0", np.full((128, 256), 100.0, np.float32), pose)  # nothing hides it
    yaw, pitch = _looking_at(pose, (4.35, 1.5, 2.6))
    fov = np.radians(20)
    pts, nrm, areas, _ = ps.light_points(labels)
    assert np.isclose(areas.sum(), 8.0)  # cells cover the whole box
    old = np.array([[x, y, 2.59] for x in (1.3, 2.5, 3.7) for y in (0.9, 1.5, 2.1)])
    assert not ps.is_easy(old, src, yaw, pitch, fov, np.tile([0, 0, -1.0], (9, 1)), np.full(9, 8.0 / 9))
    assert ps.is_easy(pts, src, yaw, pitch, fov, nrm, areas)
    assert not ps.is_easy(pts, src, 0.0, 0.0, fov, nrm, areas)  # looking away from it, along +x


def test_a_label_box_wider_than_its_spot_is_easy_only_where_the_spot_shows():
    # a 0.2 m ceiling spot labelled with a box 0.4 m wider on each side (the rim pixels its
    # detection grows into): a crop on the box's rim, 8 degrees from the spot, shows ceiling only
    room = _room()
    spot = ((4.0, 1.4, 2.6), (4.2, 1.6, 2.6))
    pose = cv.pose_from_position_yaw((1.0, 1.5, 1.5), 0.0)
    rgb, depth = box_panorama(ROOM_LO, ROOM_HI, pose, 128, 256, lights=[(CEILING, *spot, (20000.0,) * 3)])
    src = PanoView("k", "r0", depth, pose)
    labels = _ceiling_labels(room, ((3.6, 1.0), (4.6, 2.0)), ambient=float(np.median(rgb)))
    light = ps.light_points(labels)
    rim = _looking_at(pose, (4.5, 1.9, 2.6))
    fov = np.radians(10)
    # the box alone (no pixels) calls the rim Easy: issue 14's true Hard pairs called Easy
    assert ps.is_easy(light.points, src, *rim, fov, light.normals, light.areas)
    assert not ps.is_easy(light.points, src, *rim, fov, light.normals, light.areas, rgb=rgb, ambient=light.ambient)
    on_spot = _looking_at(pose, (4.1, 1.5, 2.6))
    assert ps.is_easy(light.points, src, *on_spot, fov, light.normals, light.areas, rgb=rgb, ambient=light.ambient)
    # a face with no ambient level (0) does not gate
    assert ps.is_easy(light.points, src, *rim, fov, light.normals, light.areas, rgb=rgb,
                      ambient=np.zeros(len(light.points)))


# the source room r0 (x 0..4) sees r1 (x 4..7) through a door on x = 4 (y 1.0..1.9, z 0..2.1);
# the wall between them has no thickness, as in the tiny home
R0_LO, R0_HI, R1_LO, R1_HI = (0, 0, 0), (4, 3, 2.6), (4, 0, 0), (7, 3, 2.6)
DOOR = (1, (4, 1.0, 0.0), (4, 1.9, 2.1))
WINDOW = schema.Window("w0", "r1", ((7.0, 0.2), (7.0, 0.9)), 1.0, 2.0, 0.1)


def _through_door(beyond_lights=(), own_lights=(), dest_lo=R1_LO, dest_hi=R1_HI):
    """(visible?) of r1's light pixels in a 90 degree crop on the door from r0, r1 unlabelled;
    dest_lo, dest_hi: the destination room the test is asked about."""
    pose = cv.pose_from_position_yaw((2.0, 1.5, 1.2), 0.0)
    rgb, depth = box_panorama(R0_LO, R0_HI, pose, 128, 256, lights=own_lights,
                              openings=[(*DOOR, (R1_LO, R1_HI, list(beyond_lights)))])
    bright = ps.bright_pixels(rgb, depth, pose, 15000.0)
    yaw, pitch = _looking_at(pose, (4.0, 1.45, 1.05))
    crop = ps.crop_pixels(yaw, pitch, np.radians(90), 64, 128, 256)
    r1 = _room("r1", dest_lo, dest_hi)
    return ps.unlabelled_light_visible(bright, crop, r1, cb.plan_cuboid(r1), [WINDOW])


def test_an_unlabelled_light_seen_through_the_door_is_easy():
    # a ceiling spot of r1 no label holds (the far spots of a long room the labels missed)
    assert _through_door([(CEILING, (6.0, 1.3, 2.6), (6.3, 1.6, 2.6), (20000.0,) * 3)])
    assert not _through_door([])  # nothing bright: Hard
    assert not _through_door([(CEILING, (6.0, 1.3, 2.6), (6.3, 1.6, 2.6), (9000.0,) * 3)])  # below light_min
    # the room on the floor above, of the same plan, is not the one the door shows
    assert not _through_door([(CEILING, (6.0, 1.3, 2.6), (6.3, 1.6, 2.6), (20000.0,) * 3)],
                             dest_lo=(4, 0, 2.8), dest_hi=(7, 3, 5.4))


def test_sun_daylight_and_the_source_rooms_own_lamp_are_not_the_destinations_lights():
    sun_floor = (4, (4.5, 1.0, 0.0), (6.9, 2.0, 0.0), (40000.0,) * 3)
    sun_wall = (1, (7.0, 1.0, 0.0), (7.0, 2.0, 0.6), (40000.0,) * 3)  # spilling up from the floor
    assert not _through_door([sun_floor, sun_wall])
    assert not _through_door([sun_wall])  # its region reaches the floor even where the floor is dim
    assert not _through_door([(1, (7.0, 0.3, 1.1), (7.0, 0.8, 1.9), (20000.0,) * 3)])  # the window's sky
    # r0's own lamp beside the door, on r0's face of the shared wall (x = 4, on r1's polygon)
    assert not _through_door(own_lights=[(1, (4.0, 0.2, 1.0), (4.0, 0.8, 1.6), (20000.0,) * 3)])


def test_light_regions_join_across_the_seam():
    rgb = np.full((8, 16, 3), 100.0, np.float32)
    rgb[3:5, 0] = rgb[4:6, 15] = 20000.0  # one lamp split by the seam, touching diagonally
    rgb[0, 7] = 20000.0
    bright = ps.bright_pixels(rgb, np.full((8, 16), 2.0, np.float32), np.eye(4), 15000.0)
    region = dict(zip(bright.flat.tolist(), bright.region.tolist()))
    assert region[3 * 16] == region[4 * 16] == region[4 * 16 + 15] == region[5 * 16 + 15] != region[7]
