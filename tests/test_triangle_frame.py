"""The frame of a marker triangle against numbers worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qtm_live.triangle_frame import apply, triangle_axes, waist_frame, world_to_frame

# Apex at the origin, waists at x = 30 mm, 60 mm apart, the left one 10 mm further from the
# x axis: y = +y; the waist midpoint (30, 10, 0) less its 10 mm along y leaves x = +x; z = +z.
APEX, LEFT, RIGHT = np.array([0.0, 0, 0]), np.array([30.0, 40, 0]), np.array([30.0, -20, 0])


def rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_triangle_in_the_xy_plane_has_the_world_axes():
    np.testing.assert_allclose(triangle_axes(APEX, LEFT, RIGHT), np.eye(3), atol=1e-15)


def test_the_waist_frame_puts_the_waist_midpoint_at_the_origin():
    t = waist_frame(APEX, LEFT, RIGHT)
    want = np.eye(4)
    want[:3, 3] = [-30.0, -10.0, 0.0]
    np.testing.assert_allclose(t, want, atol=1e-12)
    local = apply(t, np.stack([APEX, LEFT, RIGHT]))
    np.testing.assert_allclose(local, [[-30, -10, 0], [0, 30, 0], [0, -30, 0]], atol=1e-12)


def test_a_rotated_and_moved_copy_has_the_rotated_axes():
    # 30 degrees about z, then a quarter turn about x (exact integers), then a shift
    rot = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]) @ rot_z(30.0)
    shift = np.array([500.0, -200, 1000])
    corners = [p @ rot.T + shift for p in (APEX, LEFT, RIGHT)]
    axes = triangle_axes(*corners)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    # columns: x = rot @ (1,0,0), y = rot @ (0,1,0), z = rot @ (0,0,1), written out
    want = np.array([[c, -s, 0.0], [0.0, 0.0, -1.0], [s, c, 0.0]])
    np.testing.assert_allclose(axes, want, atol=1e-12)
    # the frame travels with the body: the corners' frame coordinates are unchanged
    local = apply(waist_frame(*corners), np.stack(corners))
    np.testing.assert_allclose(local, [[-30, -10, 0], [0, 30, 0], [0, -30, 0]], atol=1e-9)


def test_x_is_the_apex_direction_made_perpendicular_to_the_waist_line():
    # waist line along (1, 1, 0)/sqrt2; the apex 10 mm below the midpoint in z and 7 mm along
    # the waist line: x keeps only the part across it, straight up
    r, left = np.array([0.0, 0, 0]), np.array([20.0, 20, 0])
    apex = np.array([10.0, 10, 0]) + 7.0 * np.array([1.0, 1, 0]) / math.sqrt(2) - [0, 0, 10]
    axes = triangle_axes(apex, left, r)
    h = 1 / math.sqrt(2)
    np.testing.assert_allclose(axes[:, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(axes[:, 1], [h, h, 0], atol=1e-12)
    np.testing.assert_allclose(axes[:, 2], [-h, h, 0], atol=1e-12)  # x cross y


def test_random_triangles_give_right_handed_orthonormal_axes_against_the_plane_normal():
    rng = np.random.default_rng(3)
    s, lw, rw = rng.normal(0, 300, (3, 500, 3))
    axes = triangle_axes(s, lw, rw)
    assert axes.shape == (500, 3, 3)
    np.testing.assert_allclose(
        axes.transpose(0, 2, 1) @ axes, np.broadcast_to(np.eye(3), axes.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(axes), 1.0, atol=1e-12)
    normal = np.cross(lw - s, rw - s)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    np.testing.assert_allclose(axes[..., 2], -normal, atol=1e-9)


@pytest.mark.parametrize(
    "apex, left, right",
    [
        ([0.0, 0, 0], [0.0, 10, 0], [0.0, -10, 0]),  # apex on the waist line
        ([0.0, 5, 0], [0.0, 10, 0], [0.0, -10, 0]),  # between the waists
        ([-50.0, 0, 0], [0.0, 10, 0], [0.0, 10, 0]),  # coincident waists
        ([np.nan, 0, 0], [0.0, 10, 0], [0.0, -10, 0]),  # a corner unknown
    ],
)
def test_a_degenerate_triangle_has_no_frame(apex, left, right):
    assert np.isnan(triangle_axes(apex, left, right)).all()
    t = waist_frame(apex, left, right)
    assert np.isnan(t[:3]).all()


def test_a_small_triangle_still_has_a_frame():
    axes = triangle_axes([0.0, 0, 0], [1e-3, 1e-3, 0], [1e-3, -1e-3, 0])
    np.testing.assert_allclose(axes, np.eye(3), atol=1e-9)


def test_shapes_broadcast_and_stack():
    one = triangle_axes(APEX, LEFT, RIGHT)
    assert one.shape == (3, 3)
    stacked = triangle_axes(np.tile(APEX, (2, 4, 1)), LEFT, RIGHT.astype(np.float32))
    assert stacked.shape == (2, 4, 3, 3)
    np.testing.assert_array_equal(stacked, np.broadcast_to(one, stacked.shape))
    frames = waist_frame(np.stack([APEX, APEX + 1.0]), LEFT, RIGHT)
    assert frames.shape == (2, 4, 4)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        triangle_axes(np.zeros(2), np.zeros(2), np.zeros(2))


def test_world_to_frame_and_back():
    axes = rot_z(90.0)  # x along world +y, y along world -x
    t = world_to_frame(axes, [100.0, 0, 5])
    # world (100, 50, 5) is 50 mm along world +y from the origin: local (50, 0, 0)
    np.testing.assert_allclose(apply(t, [[100.0, 50, 5]]), [[50, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(t[3], [0, 0, 0, 1])
    p = np.array([[1.0, 2, 3], [-40, 7, 0.5]])
    np.testing.assert_allclose(apply(t, p) @ axes.T + [100.0, 0, 5], p, atol=1e-12)
    many = world_to_frame(np.stack([axes, np.eye(3)]), [[100.0, 0, 5], [1, 2, 3]])
    np.testing.assert_array_equal(many[0], t)
    np.testing.assert_allclose(many[1, :3, 3], [-1, -2, -3])


def test_waist_frame_is_the_axes_at_the_waist_midpoint():
    rng = np.random.default_rng(4)
    s, lw, rw = rng.normal(0, 300, (3, 50, 3))
    want = world_to_frame(triangle_axes(s, lw, rw), 0.5 * (lw + rw))
    np.testing.assert_allclose(waist_frame(s, lw, rw), want, atol=1e-9)
