"""dmap.geometry.silhouette: distance of 3D points outside the garment masks, with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dmap.geometry.camera import OrthographicCamera, PerspectiveCamera
from dmap.geometry.silhouette import SilhouetteDistance


def _block_mask(h=40, w=40):
    m = np.zeros((h, w), bool)
    m[10:30, 10:30] = True  # rows 10-29, columns 10-29
    return m


def _ortho():
    return OrthographicCamera(height=40, width=40, extent=0.4)  # 1 cm per pixel, image centre at 0


def _point_at_pixel(col: float, row: float, z: float = 0.0) -> torch.Tensor:
    # orthographic: x = X / s + W / 2, y = -Y / s + H / 2 (s = 0.01 m)
    return torch.tensor([[(col - 20.0) * 0.01, -(row - 20.0) * 0.01, z]], dtype=torch.float64)


def test_zero_inside_and_euclidean_distance_outside():
    sil = SilhouetteDistance(_ortho(), {"front": _block_mask()})
    assert float(sil(_point_at_pixel(20.5, 20.5))[0]) == 0.0
    # on the border of the outermost garment pixel (column 29 ends at x = 30): still inside
    assert float(sil(_point_at_pixel(30.0, 20.5))[0]) == pytest.approx(0.0, abs=1e-9)
    # the centre of pixel (row 20, column 35) is 6 pixel centres right of column 29, 5.5 pixels
    # from that pixel's square: 5.5 cm
    assert float(sil(_point_at_pixel(35.5, 20.5))[0]) == pytest.approx(0.055, abs=1e-6)
    # diagonal: pixel (row 35, column 35) is (6, 6) pixels from the corner pixel (29, 29)
    assert float(sil(_point_at_pixel(35.5, 35.5))[0]) == pytest.approx(0.01 * (np.hypot(6, 6) - 0.5), abs=1e-4)


def test_beyond_the_image_the_distance_keeps_growing():
    # a block touching the bottom border: below the image the distance is the border's plus the
    # distance to the image, so a garment hanging out of the frame is still pulled back
    m = np.zeros((40, 40), bool)
    m[20:, 10:30] = True  # rows 20-39 reach the bottom edge
    sil = SilhouetteDistance(_ortho(), {"front": m})
    assert float(sil(_point_at_pixel(20.5, 39.5))[0]) == 0.0
    assert float(sil(_point_at_pixel(20.5, 45.0))[0]) == pytest.approx(0.05, abs=1e-6)  # 5 px below
    far = float(sil(_point_at_pixel(35.5, 45.0))[0])  # beside the block and below the image
    assert far == pytest.approx(0.01 * (5.5 + 5.0), abs=1e-4)


def test_views_add_and_gradient_points_back_inside():
    # orthographic: the mirrored back view sees the same (x, y), so two views double the distance
    both = SilhouetteDistance(_ortho(), {"front": _block_mask(), "back": _block_mask()})
    p = _point_at_pixel(35.5, 20.5).requires_grad_(True)
    d = both(p)
    assert float(d.detach()[0]) == pytest.approx(0.11, abs=1e-6)
    d.sum().backward()
    gx, gy = p.grad[0, 0].item(), p.grad[0, 1].item()
    assert gx == pytest.approx(2.0, rel=1e-3) and abs(gy) < 1e-6  # +x moves away from the block
    # an empty view is no constraint; no view at all is refused
    front = SilhouetteDistance(_ortho(), {"front": _block_mask(), "back": np.zeros((40, 40), bool)})
    assert front.views == ["front"]
    with pytest.raises(ValueError, match="empty"):
        SilhouetteDistance(_ortho(), {"front": np.zeros((40, 40), bool)})
    with pytest.raises(ValueError, match="camera renders"):
        SilhouetteDistance(_ortho(), {"front": np.ones((20, 40), bool)})


def test_perspective_distance_in_metres_at_the_points_depth():
    cam = PerspectiveCamera(height=40, width=40, focal=50.0, center=(0.0, 0.0), z_front=2.0, z_back=-2.0)
    sil = SilhouetteDistance(cam, {"front": _block_mask()})
    # a point at depth 1.5 m that projects to the centre of pixel (row 20, column 35)
    depth = 1.5
    x = (35.5 - 20.0) * depth / cam.focal
    y = -(20.5 - 20.0) * depth / cam.focal
    p = torch.tensor([[x, y, cam.z_front - depth]], dtype=torch.float64)
    pix, dep = cam.project(p, "front")
    assert float(pix[0, 0]) == pytest.approx(35.5) and float(dep[0]) == pytest.approx(depth)
    assert float(sil(p)[0]) == pytest.approx(5.5 * depth / cam.focal, abs=1e-6)


def test_min_over_views_keeps_points_that_one_view_covers():
    # the front mask has a hole (as where an arm hides the garment); the back mask covers it
    front = _block_mask()
    front[15:25, 15:25] = False
    sil = SilhouetteDistance(_ortho(), {"front": front, "back": _block_mask()})
    hole = _point_at_pixel(20.5, 20.5)
    assert float(sil(hole)[0]) > 0.01                       # summed: the front view counts it
    assert float(sil(hole, reduce="min")[0]) == 0.0         # the back view sees garment there
    out = _point_at_pixel(35.5, 20.5)                       # free space in both views
    assert float(sil(out, reduce="min")[0]) == pytest.approx(0.055, abs=1e-6)
    assert float(sil(out, reduce="max")[0]) == pytest.approx(0.055, abs=1e-6)
    with pytest.raises(ValueError, match="reduce"):
        sil(out, reduce="median")


def test_the_body_hides_what_lies_behind_it():
    # the front view shows an arm (the body) over the hole in the garment mask; the back view sees
    # no garment there (as behind a back hem that only the front view could have seen)
    cam = _ortho()
    front = _block_mask()
    front[15:25, 15:25] = False
    back = _block_mask()
    back[15:25, 15:25] = False
    body_depth = np.zeros((40, 40), np.float32)
    hole = _point_at_pixel(20.5, 20.5, z=0.0)
    d_point = float(cam.depth_of(hole, "front")[0])
    body_depth[14:26, 14:26] = d_point - 0.05          # the arm is 5 cm in front of the point
    plain = SilhouetteDistance(cam, {"front": front, "back": back})
    occluded = SilhouetteDistance(cam, {"front": front, "back": back}, occluders={"front": body_depth})
    front_only = SilhouetteDistance(cam, {"front": front}, occluders={"front": body_depth})
    assert float(plain(hole)[0]) > 0.02                # both views count the hole as free space
    assert float(front_only(hole)[0]) == 0.0           # hidden behind the arm: the front says nothing
    # the back view still sees free space there: counted by sum and max, not by min
    assert float(occluded(hole)[0]) == pytest.approx(float(plain(hole)[0]) / 2, abs=1e-6)
    assert float(occluded(hole, reduce="max")[0]) > 0.0
    assert float(occluded(hole, reduce="min")[0]) == 0.0
    # a point in front of the arm would have been seen: the front view counts it
    before = _point_at_pixel(20.5, 20.5, z=0.1)        # 10 cm nearer the front camera
    assert float(front_only(before)[0]) > 0.02
    # within the tolerance behind the body's surface is not hidden either
    assert float(front_only(_point_at_pixel(20.5, 20.5, z=0.05 - 0.003))[0]) > 0.02
    with pytest.raises(ValueError, match="occluder depth"):
        SilhouetteDistance(cam, {"front": front}, occluders={"front": np.zeros((20, 40))})
    with pytest.raises(ValueError, match="NaN"):
        SilhouetteDistance(cam, {"front": front}, occluders={"front": np.full((40, 40), np.nan)})
