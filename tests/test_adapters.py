"""Adapters (baselines/adapters.py): predictions of known answer written here, read back as maps."""
import math

import cv2
import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps import hdrio
from cuboidmaps.baselines import adapters as ad
from cuboidmaps.baselines import cli as bcli
from cuboidmaps.baselines import method as mt
from cuboidmaps.baselines import queries as qs
from cuboidmaps.errors import CuboidmapsError, UsageError

H, W = ad.OUTPUT


@pytest.fixture(scope="module")
def queries(tiny_pairs):
    root, pairs = tiny_pairs
    return qs.to_query_objects(qs.make_queries(root, pairs, split="test"), root, pairs)


def world_dirs():
    return cv.equirect_directions(H, W, dtype=np.float64)


def pattern(d):
    """A smooth positive map of world directions: (2 + x, 2 + y, 2 + z)."""
    return (2.0 + np.asarray(d, dtype=np.float64)).astype(np.float32)


def create(name, **options):
    return mt.get(name).create(options)


# ---------------------------------------------------------------- equirect-folder
def test_equirect_folder_reads_exr_and_hdr_world_aligned(tmp_path, queries):
    q0, q1 = queries[:2]
    hdrio.write_rgb(tmp_path / f"{q0.query_id}.exr", pattern(world_dirs()))
    cv2.imwrite(str(tmp_path / f"{q1.query_id}.hdr"), pattern(world_dirs())[..., ::-1])
    m = create("equirect-folder", root=str(tmp_path))
    np.testing.assert_allclose(m.predict(q0), pattern(world_dirs()), atol=1e-6)
    # Radiance .hdr shares one exponent between channels with 8-bit mantissas: 1/128 of the largest
    np.testing.assert_allclose(m.predict(q1), pattern(world_dirs()), atol=3.0 / 128)


@pytest.mark.parametrize("frame,to_tool", [("structured3d", cv.to_structured3d), ("py360convert", cv.to_py360convert)])
def test_equirect_folder_other_frames_through_the_converters(tmp_path, queries, frame, to_tool):
    # the tool's pixel with our-layout direction d shows its frame's direction to_tool(d), which
    # it took as world coordinates: a map of the world pattern f holds f(to_tool(d)) there
    hdrio.write_rgb(tmp_path / f"{queries[0].query_id}.exr", pattern(to_tool(world_dirs())))
    out = create("equirect-folder", root=str(tmp_path), frame=frame).predict(queries[0])
    np.testing.assert_allclose(out, pattern(world_dirs()), atol=2e-3)
    # Structured3D's image centre is its +y: world +y at our centre column would be wrong
    assert not np.allclose(out, pattern(to_tool(world_dirs())), atol=0.05)


def test_equirect_folder_size_option_and_scale(tmp_path, queries):
    big = np.ones((256, 512, 3), np.float32)
    big[::2, ::2] = 3.0  # a pixel checkerboard: the area filter must give its mean, 1.5
    hdrio.write_rgb(tmp_path / f"{queries[0].query_id}.exr", big)
    out = create("equirect-folder", root=str(tmp_path), size="256x512", scale=2).predict(queries[0])
    np.testing.assert_allclose(out, 3.0, rtol=1e-5)


def test_equirect_folder_missing_and_wrong_sized_files_name_the_file(tmp_path, queries):
    q0, q1 = queries[:2]
    hdrio.write_rgb(tmp_path / f"{q1.query_id}.exr", np.ones((64, 128, 3), np.float32))
    m = create("equirect-folder", root=str(tmp_path))
    with pytest.raises(CuboidmapsError, match=f"{q0.query_id}.exr.*missing"):
        m.predict(q0)
    with pytest.raises(CuboidmapsError, match=f"{q1.query_id}.exr.*wrong size: 64x128, expected 128x256"):
        m.predict(q1)


def test_predict_loop_records_the_bad_query_and_scores_the_others(tmp_path, queries):
    root = tmp_path / "in"
    for q in queries[1:]:
        ad.write_example("equirect-folder", q, root)
    index = bcli.predict_queries("equirect-folder", create("equirect-folder", root=str(root)), queries,
                                 tmp_path / "pred", progress=False)
    bad = index[index.status != "ok"]
    assert list(bad.query_id) == [queries[0].query_id] and "missing" in bad.error.iloc[0]
    assert (index.status == "ok").sum() == len(queries) - 1


def test_adapter_options_are_checked(tmp_path):
    with pytest.raises(UsageError, match="root=FOLDER"):
        create("lighthouse")
    with pytest.raises(UsageError, match="no such folder"):
        create("li2020", root=str(tmp_path / "nope"))
    with pytest.raises(UsageError, match="frame"):
        create("equirect-folder", root=str(tmp_path), frame="opengl")
    with pytest.raises(UsageError, match="unknown option"):
        create("equirect-folder", root=str(tmp_path), colour="red")


# ---------------------------------------------------------------- lighthouse
def spot_map(i, j, value=1.0):
    img = np.zeros((*ad.LIGHTHOUSE_SIZE, 3), np.float32)
    img[i, j] = value
    return img


def world_of_argmax(m):
    i, j = np.unravel_index(int(m.sum(axis=2).argmax()), m.shape[:2])
    return cv.pixel_to_direction(j + 0.5, i + 0.5, *m.shape[:2])


@pytest.mark.parametrize("yaw", [0.0, 1.0])
def test_lighthouse_convention_forward_left_up(tmp_path, queries, yaw):
    """Lighthouse's lattice (projector.py): the centre column looks forward, a quarter of the
    width in looks left, row 0 up, column 0 backward; its env camera looks at world azimuth yaw."""
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    left = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    h, w = ad.LIGHTHOUSE_SIZE
    cases = [((h // 2, (w - 1) // 2), fwd), ((h // 2, round((w - 1) / 4)), left), ((h // 2, 0), -fwd)]
    for (i, j), expect in cases:
        out = ad.lighthouse_to_world_map(spot_map(i, j), yaw, H, W)
        assert world_of_argmax(out) @ expect > math.cos(math.radians(3)), (i, j)
    top = ad.lighthouse_to_world_map(np.tile(np.linspace(1, 0, h)[:, None, None], (1, w, 3)).astype(np.float32),
                                     yaw, H, W)
    assert top[0].mean() > 0.99 and top[-1].mean() < 0.01  # row 0 is up, the last row down


def test_lighthouse_png_is_inverse_tone_mapped_and_exr_is_linear(tmp_path, queries):
    q0, q1 = queries[:2]
    white = ad.white_point(q0.dataset)
    cv2.imwrite(str(tmp_path / f"{q0.query_id}.png"), np.full((*ad.LIGHTHOUSE_SIZE, 3), 128, np.uint8))
    hdrio.write_rgb(tmp_path / f"{q1.query_id}.exr", np.full((*ad.LIGHTHOUSE_SIZE, 3), 7.0, np.float32))
    m = create("lighthouse", root=str(tmp_path))
    np.testing.assert_allclose(m.predict(q0), white * (128 / 255) ** 2.2, rtol=1e-5)
    np.testing.assert_allclose(m.predict(q1), 7.0, rtol=1e-6)
    cv2.imwrite(str(tmp_path / f"{q0.query_id}.png"), np.zeros((128, 256, 3), np.uint8))
    with pytest.raises(CuboidmapsError, match="wrong size: 128x256, expected 120x240"):
        m.predict(q0)


def test_lighthouse_default_yaw_is_the_input_camera(tmp_path, queries):
    q = queries[0]
    h, w = ad.LIGHTHOUSE_SIZE
    hdrio.write_rgb(tmp_path / f"{q.query_id}.exr", spot_map(h // 2, (w - 1) // 2, 5.0))
    out = create("lighthouse", root=str(tmp_path)).predict(q)
    yaw = ad.input_yaw(q)
    # the crop looks through the passageway: the source pose times the crop's view direction
    fwd, _, _ = ad.geometry.view_basis(float(q.pair["yaw"]), float(q.pair["pitch"]))
    wf = q.pose[:3, :3] @ fwd
    assert abs(math.atan2(wf[1], wf[0]) - yaw) < 1e-9
    assert world_of_argmax(out) @ np.array([math.cos(yaw), math.sin(yaw), 0]) > math.cos(math.radians(3))


# ---------------------------------------------------------------- li2020
def li_file(path, lobes_per_cell, normal=(0.0, 0.0, 1.0), grid=(2, 2), c_light=1.0):
    """lobes_per_cell: {(r, c): (axis (3,), raw lamb, raw weight (3,))}, one lobe per cell."""
    sg = np.zeros((ad.LI_CHANNELS, *grid), np.float32)
    for (r, c), (axis, lamb, weight) in lobes_per_cell.items():
        sg[0:3, r, c] = axis
        sg[3 * ad.LI_LOBES, r, c] = lamb
        sg[4 * ad.LI_LOBES:4 * ad.LI_LOBES + 3, r, c] = weight
    nrm = np.tile(np.asarray(normal, np.float32), (6, 6, 1))
    np.savez(path, sg=sg[None], normal=nrm, c_light=np.float32(c_light))


def test_li2020_lobe_along_the_normal_points_back_at_the_camera(tmp_path, queries):
    q = queries[0]
    x, y, inside = ad.project_to_crop(q, q.point)
    assert inside
    cell = (int(y / q.pair["crop_size"] * 2), int(x / q.pair["crop_size"] * 2))
    lobes = {(r, c): ((0.0, 0.0, 1.0), 0.4, (0.5, 0.25, 0.1)) if (r, c) == cell else ((1.0, 0.0, 0.0), 0.9, (0.9,) * 3)
             for r in range(2) for c in range(2)}
    li_file(tmp_path / f"{q.query_id}.npz", lobes, c_light=2.0)
    out = create("li2020", root=str(tmp_path)).predict(q)
    _, basis, _, _ = ad.crop_camera(q)
    lam = math.tan(math.pi / 2 * 0.999 * 0.4)
    rgb = np.tan(np.pi / 2 * 0.999 * np.array([0.5, 0.25, 0.1])) * 2.0
    scale = ad.white_point(q.dataset) * (q.crop_ldr.max() / 255.0) ** 2.2
    # a normal facing the camera (Li's +z) and a lobe along it: towards the camera, -forward
    expect = scale * rgb * np.exp(lam * (world_dirs() @ -basis[2] - 1.0))[..., None]
    np.testing.assert_allclose(out, expect, rtol=1e-4, atol=1e-6 * expect.max())


def test_li2020_local_x_axis_and_the_normal_frame(tmp_path, queries):
    q = queries[0]
    lobes = {(r, c): ((1.0, 0.0, 0.0), 0.95, (0.5,) * 3) for r in range(2) for c in range(2)}
    li_file(tmp_path / f"{q.query_id}.npz", lobes)
    out = create("li2020", root=str(tmp_path)).predict(q)
    _, basis, _, _ = ad.crop_camera(q)
    # normal (0, 0, 1): camy = up, camx = -(camy x n) = -right: the lobe looks to the camera's left
    assert world_of_argmax(out) @ -basis[0] > math.cos(math.radians(3))
    # a normal pointing up in Li's camera (a floor): local z is the camera's up
    li_file(tmp_path / f"{q.query_id}.npz", {(r, c): ((0.0, 0.0, 1.0), 0.95, (0.5,) * 3)
                                             for r in range(2) for c in range(2)}, normal=(0.0, 1.0, 0.0))
    out = create("li2020", root=str(tmp_path)).predict(q)
    assert world_of_argmax(out) @ basis[1] > math.cos(math.radians(3))


def test_li2020_bad_files_name_the_file_and_field(tmp_path, queries):
    q = queries[0]
    m = create("li2020", root=str(tmp_path))
    with pytest.raises(CuboidmapsError, match=f"{q.query_id}.npz.*missing"):
        m.predict(q)
    np.savez(tmp_path / f"{q.query_id}.npz", sg=np.zeros((60, 2, 2), np.float32), normal=np.ones((2, 2, 3)))
    with pytest.raises(CuboidmapsError, match="sg: wrong size"):
        m.predict(q)
    np.savez(tmp_path / f"{q.query_id}.npz", sg=np.zeros((84, 2, 2), np.float32))
    with pytest.raises(CuboidmapsError, match="normal: missing"):
        m.predict(q)


def test_examples_read_back_as_written(tmp_path, queries):
    """write_example's files (the documented layouts) give the pattern they encode."""
    q = queries[0]
    white = ad.white_point(q.dataset)
    expect = ad.example_pattern(world_dirs(), white)
    for name, tol in (("equirect-folder", 1e-6), ("lighthouse", 0.01)):
        root = tmp_path / name
        ad.write_example(name, q, root)
        np.testing.assert_allclose(create(name, root=str(root)).predict(q) / white, expect / white, atol=tol)
