"""Image I/O (hairtool.image), UV rasterization (kernels.raster_uv) and scalp maps (hairtool.maps)."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from hairtool import image as himage
from hairtool.curves import Scalp
from hairtool.errors import HairtoolError, InputError, UsageError
from hairtool.image import read_image, read_metadata, write_image
from hairtool.kernels.raster_uv import SUBPIXEL, dilate_step_kernel
from hairtool.maps import (
    face_map_to_image,
    face_values_from_image,
    face_values_from_primvar,
    point_values_from_image,
    point_values_from_primvar,
    rasterize_uv,
    sample_uv,
)


# --------------------------------------------------------------------------- plain-numpy twins
def raster_twin(uvs, corner_values, R):
    """Loop over triangles, vectorized over all texel centres: same snapping, tie and overlap rules.

    uvs (F,3,2); corner_values (F,3,K). Returns image (R,R,K) float64, coverage (R,R) and
    hits (R,R): how many triangles claim each texel centre under the top-left rule.
    """
    K = corner_values.shape[2]
    image = np.zeros((R, R, K))
    coverage = np.zeros((R, R))
    hits = np.zeros((R, R), dtype=np.int64)
    centres = np.arange(R, dtype=np.int64) * SUBPIXEL + SUBPIXEL // 2
    px, py = np.meshgrid(centres, centres)  # px[row, col], py[row, col]
    for f in range(len(uvs)):
        p = np.rint(
            np.stack([uvs[f, :, 0] * R * SUBPIXEL, (1.0 - uvs[f, :, 1]) * R * SUBPIXEL], axis=-1)
        ).astype(np.int64)
        vals = corner_values[f].astype(np.float64)
        (ax, ay), (bx, by), (cx, cy) = p
        area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area2 == 0:
            continue
        if area2 < 0:  # orient so that the edge functions are positive inside
            (bx, by), (cx, cy) = (cx, cy), (bx, by)
            vals = vals[[0, 2, 1]]
            area2 = -area2

        def inside(x0, y0, x1, y1):
            e = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
            dx, dy = x1 - x0, y1 - y0
            owns = dy < 0 or (dy == 0 and dx > 0)
            return e, (e > 0) | ((e == 0) & owns)

        _, in_bc = inside(bx, by, cx, cy)
        e_ca, in_ca = inside(cx, cy, ax, ay)
        e_ab, in_ab = inside(ax, ay, bx, by)
        mask = in_bc & in_ca & in_ab
        hits += mask
        new = mask & (coverage == 0)  # first triangle wins
        wb = e_ca / area2
        wc = e_ab / area2
        interp = vals[0] + wb[..., None] * (vals[1] - vals[0]) + wc[..., None] * (vals[2] - vals[0])
        image[new] = interp[new]
        coverage[new] = 1
    return image, coverage, hits


def dilate_twin(image, filled):
    """One dilation step with numpy shifts: unfilled texels take the mean of filled 8-neighbours."""
    H, W, K = image.shape
    pad_v = np.zeros((H + 2, W + 2, K))
    pad_f = np.zeros((H + 2, W + 2))
    pad_v[1:-1, 1:-1] = image * filled[..., None]
    pad_f[1:-1, 1:-1] = filled
    total = np.zeros((H, W, K))
    count = np.zeros((H, W))
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            total += pad_v[1 + dr : 1 + dr + H, 1 + dc : 1 + dc + W]
            count += pad_f[1 + dr : 1 + dr + H, 1 + dc : 1 + dc + W]
    out = image.astype(np.float64).copy()
    grow = (filled == 0) & (count > 0)
    out[grow] = total[grow] / count[grow][:, None]
    return out, ((filled != 0) | grow).astype(np.uint8)


def grid_layout(rng, R, nu, nv, box=(0.125, 0.125, 0.875, 0.875)):
    """A non-overlapping triangulated grid in UV: outer boundary on the box, interior jittered.

    Every vertex (and so the box) is snapped to a texel centre, and a third of the vertices
    keep their grid position, so that many texel centres fall exactly on shared edges (long
    horizontal, vertical and diagonal ones included) and on vertices. Returns uvs (F,3,2)
    with mixed winding (as mirrored UV shells have).
    """

    def snap(x):
        return (np.floor(x * R) + 0.5) / R

    u0, v0, u1, v1 = (snap(b) for b in box)
    U, V = np.meshgrid(np.linspace(u0, u1, nu + 1), np.linspace(v0, v1, nv + 1), indexing="ij")
    while True:
        jitter = rng.uniform(-0.25, 0.25, size=(nu + 1, nv + 1, 2)) * [(u1 - u0) / nu, (v1 - v0) / nv]
        jitter[rng.random((nu + 1, nv + 1)) < 1 / 3] = 0
        jitter[[0, -1], :, 0] = 0  # boundary vertices slide along the boundary only
        jitter[:, [0, -1], 1] = 0
        P = snap(np.stack([U, V], axis=-1) + jitter)
        tris = []
        for i in range(nu):
            for j in range(nv):
                a, b, c, d = P[i, j], P[i + 1, j], P[i + 1, j + 1], P[i, j + 1]
                tris += [(a, b, c), (a, c, d)] if rng.random() < 0.5 else [(a, b, d), (b, c, d)]
        uvs = np.array(tris)
        e1, e2 = uvs[:, 1] - uvs[:, 0], uvs[:, 2] - uvs[:, 0]
        if (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0).all():  # no fold-over, no sliver
            break
    flip = rng.random(len(uvs)) < 0.5
    uvs[flip] = uvs[flip][:, [0, 2, 1]]
    return uvs


def make_scalp(uvs, primvars=None):
    F = len(uvs)
    vertices = np.zeros((3 * F, 3), dtype=np.float32)
    if uvs is not None:
        vertices[:, :2] = np.asarray(uvs).reshape(-1, 2)
    return Scalp(
        vertices=vertices,
        triangles=np.arange(3 * F, dtype=np.int32).reshape(F, 3),
        uvs=None if uvs is None else np.asarray(uvs, dtype=np.float32),
        normals=np.tile(np.array([0, 0, 1], np.float32), (F, 3, 1)),
        face_ids=np.arange(F, dtype=np.int32),
        mesh_ids=np.zeros(F, dtype=np.int32),
        mesh_names=("/Groom/scalp",),
        primvars=primvars or {},
    )


UNIT_QUAD = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=np.float64)


# --------------------------------------------------------------------------- image I/O
def test_exr_round_trip_exact_with_metadata(tmp_path):
    rng = np.random.default_rng(1)
    pixels = (rng.standard_normal((5, 7, 3)) * 1e3).astype(np.float32)
    pixels[0, 0] = [np.float32(1e-30), -0.0, np.float32(3.4e38)]
    meta = {"hairtool:units": "hairs per cm^2", "hairtool:count": 42, "hairtool:scale": 0.25}
    path = write_image(tmp_path / "d.exr", pixels, metadata=meta)
    back = read_image(path)
    assert back.dtype == np.float32 and back.shape == (5, 7, 3)
    assert np.array_equal(back.view(np.uint32), pixels.view(np.uint32))  # bit exact, -0.0 included
    got = read_metadata(path)
    assert got["hairtool:units"] == "hairs per cm^2"
    assert got["hairtool:count"] == 42
    assert got["hairtool:scale"] == 0.25  # float attributes are float32 in EXR; 0.25 is exact
    assert "DateTime" not in got  # no time stamp: the same image gives the same bytes
    again = write_image(tmp_path / "again.exr", pixels, metadata={**meta, "hairtool:count": np.int64(42)})
    assert again.read_bytes() == path.read_bytes()


def test_exr_single_channel_from_2d_and_many_channels(tmp_path):
    gray = np.arange(12, dtype=np.float32).reshape(3, 4) / 7
    back = read_image(write_image(tmp_path / "g.exr", gray))
    assert back.shape == (3, 4, 1) and np.array_equal(back[:, :, 0], gray)
    many = np.arange(2 * 2 * 6, dtype=np.float32).reshape(2, 2, 6)
    assert np.array_equal(read_image(write_image(tmp_path / "m.exr", many)), many)


def test_png_srgb_encode_and_clamp(tmp_path):
    pixels = np.array([[0.5, 0.0, 1.0, -3.0, 7.0, 0.0031308]], dtype=np.float32)
    path = write_image(tmp_path / "p.png", pixels)
    stored = np.rint(read_image(path)[0, :, 0] * 255).astype(int)
    assert stored.tolist() == [188, 0, 255, 0, 255, 10]  # 0.0031308 * 12.92 * 255 = 10.3
    # linear PNG: no encoding, still clamped and 8-bit
    path = write_image(tmp_path / "lin.png", pixels, srgb=False)
    stored = np.rint(read_image(path)[0, :, 0] * 255).astype(int)
    assert stored.tolist() == [128, 0, 255, 0, 255, 1]
    # reading with srgb_decode undoes the encoding to 8-bit precision
    back = read_image(tmp_path / "p.png", srgb_decode=True)[0, :, 0]
    assert back[0] == pytest.approx(0.5, abs=3e-3)


def test_png_rgba_alpha_not_encoded_nor_premultiplied(tmp_path):
    pixels = np.array([[[0.5, 0.5, 0.5, 0.5], [1.0, 0.0, 0.25, 0.0]]], dtype=np.float32)
    back = np.rint(read_image(write_image(tmp_path / "a.png", pixels)) * 255).astype(int)
    assert back[0, 0].tolist() == [188, 188, 188, 128]
    assert back[0, 1].tolist() == [255, 0, 137, 0]  # colour kept under zero alpha


@pytest.mark.parametrize("srgb", [True, False])
def test_png_thresholds_give_the_png_codes(srgb):
    """The GPU's lookup table (:func:`png_thresholds`: how many entries are at or below a float32
    value) gives :func:`png_codes`' code for every value: random ones, each threshold and its float32
    neighbours, the ends and non-finite values. (Every float32 in [0, 1] was checked once, both tables:
    0 mismatches.)"""
    table = himage.png_thresholds(srgb)
    assert table.shape == (255,) and table.dtype == np.float32 and (np.diff(table) > 0).all()
    rng = np.random.default_rng(3)
    x = np.concatenate(
        [
            rng.uniform(-0.1, 1.1, 200_000).astype(np.float32),
            table,
            np.nextafter(table, np.float32(-1)),
            np.nextafter(table, np.float32(2)),
            np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, 0.0031308], np.float32),
        ]
    )
    got = np.where(np.isnan(x), 0, np.searchsorted(table, x, side="right"))
    np.testing.assert_array_equal(got, himage.png_codes(x.reshape(-1, 1, 1), srgb).reshape(-1))


def test_png_of_codes_equals_png_of_floats(tmp_path):
    """uint8 pixels are written as the codes they are: the same file as the float pixels they encode."""
    rng = np.random.default_rng(4)
    pixels = rng.uniform(-0.2, 1.2, (5, 7, 3)).astype(np.float32)
    a = write_image(tmp_path / "f.png", pixels, metadata={"k": "v"}, srgb=True)
    b = write_image(tmp_path / "c.png", himage.png_codes(pixels), metadata={"k": "v"}, srgb=True)
    assert a.read_bytes() == b.read_bytes()


def test_png_8bit_painted_map_reads_stored_values(tmp_path):
    levels = np.arange(256, dtype=np.float32).reshape(16, 16) / 255
    back = read_image(write_image(tmp_path / "m.png", levels, srgb=False))
    assert np.array_equal(back[:, :, 0], levels)


def test_atomic_write_failure_leaves_nothing(tmp_path, monkeypatch):
    target = tmp_path / "d.exr"
    write_image(target, np.ones((2, 2), np.float32))
    before = target.read_bytes()

    def failing(tmp, spec, buffer):
        tmp.write_bytes(b"half a file")
        raise RuntimeError("disk full")

    monkeypatch.setattr(himage, "_write_oiio", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        write_image(target, np.zeros((2, 2), np.float32))
    assert os.listdir(tmp_path) == ["d.exr"]  # no temporary left
    assert target.read_bytes() == before  # old file untouched
    with pytest.raises(RuntimeError):
        write_image(tmp_path / "new.png", np.zeros((2, 2), np.float32))
    assert os.listdir(tmp_path) == ["d.exr"]


def test_write_error_names_file(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    blocked = tmp_path / "file" / "x.exr"  # the parent is a file: the folder cannot be made
    with pytest.raises(HairtoolError, match=r"x\.exr"):
        write_image(blocked, np.zeros((2, 2), np.float32))
    with pytest.raises(UsageError, match=r"\.jpg"):
        write_image(tmp_path / "x.jpg", np.zeros((2, 2), np.float32))
    assert os.listdir(tmp_path) == ["file"]
    # a missing folder is made, as the USD writer does
    made = write_image(tmp_path / "no" / "such" / "dir" / "x.exr", np.zeros((2, 2), np.float32))
    assert made.exists()


def test_unreadable_file_is_input_error_with_path(tmp_path):
    with pytest.raises(InputError, match=r"nope\.exr"):
        read_image(tmp_path / "nope.exr")
    bad = tmp_path / "bad.png"
    bad.write_text("not a png")
    with pytest.raises(InputError, match=r"bad\.png") as info:
        read_image(bad)
    assert "cannot read image" in str(info.value)
    with pytest.raises(InputError, match=r"bad\.png"):
        read_metadata(bad)


# --------------------------------------------------------------------------- rasterizer
@pytest.mark.parametrize("seed", range(12))
def test_rasterizer_matches_twin_on_grid_layouts(seed):
    rng = np.random.default_rng(seed)
    R = int(rng.choice([16, 23, 32]))
    uvs = grid_layout(rng, R, int(rng.integers(1, 5)), int(rng.integers(1, 5)))
    F = len(uvs)
    corner_values = rng.uniform(-1, 1, size=(F, 3, 2))
    image, coverage = rasterize_uv(uvs, corner_values, R, dilate=0)
    twin_image, twin_cov, hits = raster_twin(uvs, corner_values, R)
    assert image.shape == (R, R, 2) and coverage.shape == (R, R)
    assert image.dtype == np.float32 and coverage.dtype == np.float32
    assert np.array_equal(coverage, twin_cov)
    np.testing.assert_allclose(image, twin_image, rtol=0, atol=1e-6)
    # non-overlapping layout: no texel centre claimed twice, every centre strictly inside the
    # union (the box) claimed once, none outside it (on its border: top and left edges only)
    assert hits.max() <= 1
    # the box in texel indices (its sides run through texel centres): rows top..bottom, cols left..right
    (u0, v0), (u1, v1) = uvs.reshape(-1, 2).min(axis=0), uvs.reshape(-1, 2).max(axis=0)
    left, right = round(u0 * R - 0.5), round(u1 * R - 0.5)
    top, bottom = round((1 - v1) * R - 0.5), round((1 - v0) * R - 0.5)
    expected = np.zeros((R, R), dtype=np.int64)
    expected[top:bottom, left:right] = 1  # interior, plus the top row and left column (top-left rule)
    assert np.array_equal(hits, expected)


def test_rasterizer_shared_edges_through_texel_centres():
    # a fan of 8 triangles around a vertex on a texel centre; every edge runs through centres
    R = 8
    c = np.array([4.5, 3.5]) / R
    ring = np.array(
        [[0.5, 0.5], [4.5, 0.5], [7.5, 0.5], [7.5, 3.5], [7.5, 7.5], [4.5, 7.5], [0.5, 7.5], [0.5, 3.5]]
    )
    ring = ring / R
    uvs = np.array([[c, ring[i], ring[(i + 1) % 8]] for i in range(8)])
    values = np.arange(8, dtype=np.float64)
    image, coverage = rasterize_uv(uvs, values, R, dilate=0)
    twin_image, twin_cov, hits = raster_twin(uvs, np.repeat(values[:, None, None], 3, axis=1), R)
    assert np.array_equal(coverage, twin_cov) and np.array_equal(image[..., 0], twin_image[..., 0])
    # texel centres on the square [0.5, 7.5]^2 (pixel units): the interior and the centre
    # vertex exactly once; of the border, the top row and left column (top-left rule)
    expected = np.zeros((R, R), dtype=np.int64)
    expected[0:7, 0:7] = 1
    assert np.array_equal(hits, expected)
    assert np.array_equal(coverage, expected.astype(np.float32))


def test_rasterizer_overlap_first_triangle_wins():
    tri = np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]])
    uvs = np.array([tri, tri[[0, 2, 1]], tri * 0.5 + 0.1])
    image, coverage = rasterize_uv(uvs, np.array([1.0, 2.0, 3.0]), 16, dilate=0)
    twin_image, twin_cov, _ = raster_twin(uvs, np.repeat(np.array([1.0, 2, 3])[:, None, None], 3, axis=1), 16)
    assert np.array_equal(coverage, twin_cov) and np.array_equal(image[..., 0], twin_image[..., 0])
    assert set(np.unique(image[coverage == 1])) == {1.0}


def test_quad_of_two_triangles_fills_its_uv_square():
    R = 16
    image, coverage = rasterize_uv(UNIT_QUAD, np.array([0.3, 0.3], np.float32), R)
    assert (coverage == 1).all()
    assert (image == np.float32(0.3)).all()
    # a sub-square [0.25, 0.75]^2: exactly the 8 x 8 texels whose centres lie inside it
    image, coverage = rasterize_uv(UNIT_QUAD * 0.5 + 0.25, np.array([[1.0, 2.0]] * 2), R, dilate=0)
    expected = np.zeros((R, R))
    expected[4:12, 4:12] = 1
    assert np.array_equal(coverage, expected)
    assert (image[coverage == 1] == [1.0, 2.0]).all() and (image[coverage == 0] == 0).all()


def test_per_corner_values_interpolate_linearly():
    # value = u + 2 v at the corners: the raster equals it at every covered texel centre
    R = 32
    uvs = grid_layout(np.random.default_rng(3), R, 3, 2)
    values = uvs[:, :, 0] + 2 * uvs[:, :, 1]
    image, coverage = rasterize_uv(uvs, values, R, per_corner=True, dilate=0)
    u = (np.arange(R) + 0.5) / R
    v = 1 - (np.arange(R) + 0.5) / R
    truth = u[None, :] + 2 * v[:, None]
    # corners snapped to 1/256 texel: error at most ~3/256 texel of a slope-3 gradient
    np.testing.assert_allclose(image[..., 0][coverage == 1], truth[coverage == 1], atol=3 * 3 / (256 * R))


def test_degenerate_far_and_empty_triangles():
    uvs = np.array(
        [
            [[0.2, 0.2], [0.4, 0.4], [0.6, 0.6]],  # zero area
            [[3.2, 0.2], [3.8, 0.2], [3.2, 0.8]],  # another UDIM tile
            [[1e12, 0.0], [1e12 + 1, 0], [1e12, 1]],  # far away: ignored, no overflow
        ]
    )
    image, coverage = rasterize_uv(uvs, np.ones(3), 8)
    assert not coverage.any() and not image.any()
    image, coverage = rasterize_uv(np.zeros((0, 3, 2)), np.zeros(0), 4)
    assert image.shape == (4, 4, 1) and not coverage.any()
    with pytest.raises(ValueError, match="triangle 0"):
        rasterize_uv(np.array([[[0.5, 0.5], [1e12, 0.5], [0.5, 0.6]]]), np.ones(1), 8)
    with pytest.raises(ValueError, match="not finite"):
        rasterize_uv(np.array([[[0.5, np.nan], [1, 0.5], [0.5, 0.6]]]), np.ones(1), 8)


@pytest.mark.parametrize("seed", range(3))
def test_dilate_kernel_matches_twin(seed):
    rng = np.random.default_rng(seed)
    image = rng.uniform(size=(9, 11, 2)).astype(np.float32)
    filled = (rng.random((9, 11)) < 0.2).astype(np.uint8)
    image[filled == 0] = 0
    dst = np.empty_like(image)
    dst_filled = np.empty_like(filled)
    dilate_step_kernel(image, filled, dst, dst_filled)
    twin, twin_filled = dilate_twin(image, filled)
    assert np.array_equal(dst_filled, twin_filled)
    np.testing.assert_allclose(dst, twin, rtol=1e-6, atol=1e-7)


def test_dilation_grows_shells_and_keeps_coverage():
    R = 16
    image, coverage = rasterize_uv(UNIT_QUAD * 0.5 + 0.25, np.array([5.0, 5.0]), R, dilate=2)
    assert coverage.sum() == 64
    assert (image[2:14, 2:14, 0] == 5.0).all()  # grown by 2 texels, corners included
    assert (image[:2] == 0).all() and (image[:, 14:] == 0).all()
    # a bilinear lookup just inside the shell border no longer reads the background
    assert sample_uv(image, np.array([[0.25 + 1e-3, 0.5]]))[0, 0] == pytest.approx(5.0)


# --------------------------------------------------------------------------- lookups
def test_sample_uv_at_texel_centres_is_exact():
    rng = np.random.default_rng(5)
    H, W = 7, 12
    image = rng.uniform(-5, 5, size=(H, W, 3)).astype(np.float32)
    rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    uv = np.column_stack([(cols.ravel() + 0.5) / W, 1 - (rows.ravel() + 0.5) / H])
    assert np.array_equal(sample_uv(image, uv), image.reshape(-1, 3))
    # 2-D image gives (Q,)
    assert np.array_equal(sample_uv(image[:, :, 0], uv), image[:, :, 0].ravel())


def test_sample_uv_orientation_bilinear_and_clamp():
    image = np.array([[[0.0], [1.0]], [[2.0], [3.0]]], dtype=np.float32)  # row 0 is the top (v = 1)
    uv = np.array([[0.25, 0.75], [0.75, 0.25], [0.5, 0.5], [-4, 9], [9, -4], [0.5, 0.75]])
    np.testing.assert_allclose(sample_uv(image, uv)[:, 0], [0, 3, 1.5, 0, 3, 0.5])


def test_face_values_from_constant_and_gradient_image():
    rng = np.random.default_rng(7)
    uvs = grid_layout(rng, 64, 3, 3)
    scalp = make_scalp(uvs)
    const = np.full((32, 32, 2), [0.7, -2.0], dtype=np.float32)
    np.testing.assert_array_equal(
        face_values_from_image(scalp, const), np.tile([0.7, -2.0], (len(uvs), 1)).astype(np.float32)
    )
    # gradient g = u + 3 v (linear, so bilinear is exact inside the texel-centre range): the face
    # mean is g at the centroid
    R = 256
    u = (np.arange(R) + 0.5) / R
    v = 1 - (np.arange(R) + 0.5) / R
    grad = (u[None, :] + 3 * v[:, None]).astype(np.float32)
    got = face_values_from_image(scalp, grad, samples_per_face=3)
    centroid = scalp.uvs.astype(np.float64).mean(axis=1)
    np.testing.assert_allclose(got, centroid[:, 0] + 3 * centroid[:, 1], atol=1e-5)


def test_face_values_from_image_is_area_weighted():
    # left half 0, right half 1; a triangle straddling x = 0.5 with 3/4 of its area on the right
    R = 512
    image = np.zeros((R, R), np.float32)
    image[:, R // 2 :] = 1
    tri = np.array([[[0.25, 0.25], [0.75, 0.25], [0.75, 0.75]]])  # right part: area fraction 3/4
    got = face_values_from_image(make_scalp(tri), image, samples_per_face=32)
    assert got[0] == pytest.approx(0.75, abs=0.02)


def test_no_uv_errors():
    scalp = dataclasses.replace(make_scalp(UNIT_QUAD), uvs=None)
    with pytest.raises(
        InputError, match=r"/Groom/scalp has no UVs \(primvars:st\) to look up image dens\.png"
    ):
        face_values_from_image(scalp, np.ones((4, 4)), image_name="dens.png")
    with pytest.raises(InputError, match="no UVs"):
        point_values_from_image(scalp, np.ones((4, 4)), np.array([0]), np.array([[1.0, 0, 0]]))
    with pytest.raises(InputError, match="no UVs"):
        face_map_to_image(scalp, np.ones(2), 8)


def test_primvar_lookups():
    corner = np.array([[1.0, 2.0, 6.0], [0.0, 0.0, 3.0]], dtype=np.float32)
    colour = np.arange(18, dtype=np.float32).reshape(2, 3, 3)
    scalp = make_scalp(UNIT_QUAD, {"density": corner, "colour": colour})
    np.testing.assert_allclose(face_values_from_primvar(scalp, "density"), [3.0, 1.0])
    np.testing.assert_allclose(face_values_from_primvar(scalp, "primvars:colour"), colour.mean(axis=1))
    face = np.array([0, 1, 0])
    bary = np.array([[1.0, 0, 0], [0.25, 0.25, 0.5], [1 / 3, 1 / 3, 1 / 3]])
    np.testing.assert_allclose(point_values_from_primvar(scalp, "density", face, bary), [1.0, 1.5, 3.0])
    got = point_values_from_primvar(scalp, "colour", face, bary)
    np.testing.assert_allclose(got[1], 0.25 * colour[1, 0] + 0.25 * colour[1, 1] + 0.5 * colour[1, 2])
    with pytest.raises(InputError, match=r"no primvar 'width'.*available: colour, density"):
        face_values_from_primvar(scalp, "width")
    with pytest.raises(ValueError, match="face indices"):
        point_values_from_primvar(scalp, "density", np.array([2]), np.array([[1.0, 0, 0]]))


def test_point_values_from_image_matches_uv_lookup():
    R = 64
    u = (np.arange(R) + 0.5) / R
    v = 1 - (np.arange(R) + 0.5) / R
    grad = np.stack([np.broadcast_to(u[None, :], (R, R)), np.broadcast_to(v[:, None], (R, R))], axis=-1)
    uvs = UNIT_QUAD * 0.5 + 0.25
    scalp = make_scalp(uvs)
    rng = np.random.default_rng(2)
    bary = rng.dirichlet([1, 1, 1], size=10)
    face = rng.integers(0, 2, size=10)
    got = point_values_from_image(scalp, grad, face, bary)
    expected = np.einsum("qk,qkd->qd", bary, scalp.uvs[face].astype(np.float64))
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_face_map_round_trip_through_image_file(tmp_path):
    # per-face values -> UV texture -> EXR -> face averages reproduce the values
    rng = np.random.default_rng(11)
    R = 128
    uvs = grid_layout(rng, R, 2, 2, box=(0.0, 0.0, 1.0, 1.0))
    scalp = make_scalp(uvs)
    values = rng.uniform(1, 2, size=len(uvs)).astype(np.float32)
    image, coverage = face_map_to_image(scalp, values, R)
    # the layout's sides run through texel centres: the bottom row lies on a bottom edge (not
    # owned by the top-left rule) and is filled by dilation only
    assert (coverage[:-1] == 1).all() and not coverage[-1].any()
    path = write_image(tmp_path / "density.exr", image, metadata={"hairtool:units": "hairs per cm^2"})
    back = face_values_from_image(scalp, read_image(path), samples_per_face=6)[:, 0]
    # texels straddling a triangle edge carry the neighbour's value: a few percent at R = 128
    np.testing.assert_allclose(back, values, atol=0.1)
