"""Top-down camera: the one pixel <-> table mapping shared by env, dataset and policy.

Every part of the project converts between image pixels and table metres through this module,
so the convention lives in one place (see docs/design.md, "Contracts between the parts"):

* Table frame: metres, z up, table top at z = 0, robot base at the origin.
* The image covers exactly ``WORKSPACE_BOUNDS`` (a 0.48 m square in front of the robot) with
  ``IMAGE_SIZE`` x ``IMAGE_SIZE`` pixels, i.e. ``METERS_PER_PIXEL`` = 3.75 mm per pixel.
* Pixel coordinates are float ``(row, col)``; row grows with table x (away from the robot), col
  grows with table y. Pixel ``(i, j)`` covers ``[i, i+1) x [j, j+1)``, so its centre is at
  ``(i + 0.5, j + 0.5)``.
* The camera is orthographic (no perspective), so a point's pixel does not depend on its height
  and the mapping is exact for beads lying on the table.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

IMAGE_SIZE: int = 128
"""Image height and width in pixels."""

WORKSPACE_BOUNDS: np.ndarray = np.array([[0.16, 0.64], [-0.24, 0.24]], dtype=np.float64)
"""``[[x_min, x_max], [y_min, y_max]]`` in metres: the square the camera sees and actions use."""

METERS_PER_PIXEL: float = float(WORKSPACE_BOUNDS[0, 1] - WORKSPACE_BOUNDS[0, 0]) / IMAGE_SIZE
"""3.75 mm per pixel at 128 px (0.48 m / 128)."""

SUCCESS_THRESHOLD_M: float = 0.01644
"""Mean corresponding-bead distance below which a task is solved: the paper's 10 px at 1.644
mm/px, kept in metres so it is the same physical tolerance at our coarser pixel grid."""

PAPER_METERS_PER_PIXEL: float = 0.001644
"""The paper's camera resolution, used to report distances in its pixel units."""

CAMERA_HEIGHT: float = 1.0
"""Height of the orthographic camera above the table (metres); only clipping depends on it."""

_NEAR: float = 0.5
_FAR: float = 1.1


def heights_above_table(depth: np.ndarray) -> np.ndarray:
    """``render_top_down``'s depth (metres from the camera) as heights above the table top
    (metres, float32, >= 0): a bead lying alone reads about 10 mm, one lying on another about 20."""
    return np.clip(CAMERA_HEIGHT - np.asarray(depth, dtype=np.float32), 0.0, CAMERA_HEIGHT)


def table_to_pixel(xy: np.ndarray, image_size: int = IMAGE_SIZE) -> np.ndarray:
    """Map table ``(..., 2)`` xy metres to float ``(..., 2)`` (row, col) pixels.

    One pixel is ``METERS_PER_PIXEL`` metres (for the default 128 px); the workspace corner
    ``(x_min, y_min)`` maps to ``(0, 0)``, the far corner to ``(image_size, image_size)``.
    """
    xy = np.asarray(xy, dtype=np.float64)
    mpp = _mpp(image_size)
    rc = np.empty_like(xy)
    rc[..., 0] = (xy[..., 0] - WORKSPACE_BOUNDS[0, 0]) / mpp
    rc[..., 1] = (xy[..., 1] - WORKSPACE_BOUNDS[1, 0]) / mpp
    return rc


def pixel_to_table(rc: np.ndarray, image_size: int = IMAGE_SIZE) -> np.ndarray:
    """Map float ``(..., 2)`` (row, col) pixels to table xy metres; exact inverse of
    :func:`table_to_pixel`. Use ``index + 0.5`` to get the centre of an integer pixel."""
    rc = np.asarray(rc, dtype=np.float64)
    mpp = _mpp(image_size)
    xy = np.empty_like(rc)
    xy[..., 0] = rc[..., 0] * mpp + WORKSPACE_BOUNDS[0, 0]
    xy[..., 1] = rc[..., 1] * mpp + WORKSPACE_BOUNDS[1, 0]
    return xy


def _mpp(image_size: int) -> float:
    return float(WORKSPACE_BOUNDS[0, 1] - WORKSPACE_BOUNDS[0, 0]) / image_size


def view_matrix() -> list[float]:
    """Camera above the workspace centre looking straight down; image "up" is table -x so that
    rows grow with x and columns with y (a proper, non-mirrored top view)."""
    cx, cy = WORKSPACE_BOUNDS.mean(axis=1)
    return list(
        p.computeViewMatrix(
            cameraEyePosition=[cx, cy, CAMERA_HEIGHT],
            cameraTargetPosition=[cx, cy, 0.0],
            cameraUpVector=[-1.0, 0.0, 0.0],
        )
    )


def projection_matrix() -> list[float]:
    """Orthographic projection (OpenGL ``glOrtho``, column-major) whose frustum is exactly the
    workspace square, so the image has no perspective and no margin."""
    half = 0.5 * float(WORKSPACE_BOUNDS[0, 1] - WORKSPACE_BOUNDS[0, 0])
    left, right, bottom, top = -half, half, -half, half
    n, f = _NEAR, _FAR
    m = np.zeros((4, 4))
    m[0, 0] = 2.0 / (right - left)
    m[1, 1] = 2.0 / (top - bottom)
    m[2, 2] = -2.0 / (f - n)
    m[0, 3] = -(right + left) / (right - left)
    m[1, 3] = -(top + bottom) / (top - bottom)
    m[2, 3] = -(f + n) / (f - n)
    m[3, 3] = 1.0
    return list(m.T.reshape(-1))  # column-major, as pybullet expects


_VIEW: list[float] | None = None
_PROJ: list[float] | None = None


def render_top_down(
    client: int,
    image_size: int = IMAGE_SIZE,
    with_depth: bool = False,
    with_segmentation: bool = False,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Render the top-down view with pybullet's CPU TinyRenderer (fast, deterministic, no GPU).

    Returns ``(rgb uint8 (H, W, 3), depth float32 (H, W) metres from the camera or None,
    segmentation int32 (H, W) body ids or None)``. One pixel is ``METERS_PER_PIXEL`` metres at
    the default size. Shadows are off: they cost time and carry no task information.
    """
    global _VIEW, _PROJ
    if _VIEW is None or _PROJ is None:
        _VIEW, _PROJ = view_matrix(), projection_matrix()
    flags = 0 if with_segmentation else p.ER_NO_SEGMENTATION_MASK
    _, _, rgba, depth_buf, seg = p.getCameraImage(
        width=image_size,
        height=image_size,
        viewMatrix=_VIEW,
        projectionMatrix=_PROJ,
        shadow=0,
        lightDirection=[0.3, 0.2, 1.0],
        renderer=p.ER_TINY_RENDERER,
        flags=flags,
        physicsClientId=client,
    )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(image_size, image_size, 4)
    rgb = np.ascontiguousarray(rgba[..., :3])
    depth = None
    if with_depth:
        # Orthographic depth buffer is linear in distance: d in [0, 1] spans [near, far].
        d = np.asarray(depth_buf, dtype=np.float32).reshape(image_size, image_size)
        depth = (_NEAR + d * (_FAR - _NEAR)).astype(np.float32)
    segmentation = None
    if with_segmentation:
        segmentation = np.asarray(seg, dtype=np.int32).reshape(image_size, image_size)
    return rgb, depth, segmentation
