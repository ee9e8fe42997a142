"""3D snapshots of the heart rendered off screen (pyvista), for the report.

One picture per chosen frame: the pilot (left) and the controlled run (right, coloured
by its distance from the pilot, mm), the outer surface of the heart, the frame's image
contours as white lines and one mid-ventricular image slice in place (patient mm).

Off-screen rendering needs an OpenGL that works without a display: when no
``DISPLAY`` is set, ``VTK_DEFAULT_OPENGL_WINDOW`` defaults to OSMesa
(``vtkOSOpenGLRenderWindow``; Debian package ``libosmesa6``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from heartsteer.report.figures import Picture, encode_photo

__all__ = ["heart_snapshot", "surface_polydata"]


def _pyvista():
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def surface_polydata(points: NDArray[np.float64], triangles: NDArray[np.int64]):
    """A pyvista PolyData of triangles over node positions (all nodes kept, so point data lines up)."""
    pv = _pyvista()
    tri = np.asarray(triangles, np.int64)
    faces = np.hstack([np.full((len(tri), 1), 3, np.int64), tri]).reshape(-1)
    return pv.PolyData(np.asarray(points, float), faces)


def _image_plane_actor(pv, plane, frame: int, *, label: bool, around: NDArray[np.float64] | None = None,
                       margin_mm: float = 25.0):
    """A textured quad of one slice image, cropped to ``around`` (patient points) plus a margin."""
    img = plane.images[min(frame, plane.n_frames - 1)]
    rows, cols = img.shape
    r0, r1, c0, c1 = 0, rows, 0, cols
    if around is not None and len(around):
        rc = plane_pixels(plane, around)
        dr, dc = plane.pixel_spacing
        r0 = int(np.clip(np.floor(rc[:, 0].min() - margin_mm / dr), 0, rows - 1))
        r1 = int(np.clip(np.ceil(rc[:, 0].max() + margin_mm / dr), r0 + 1, rows))
        c0 = int(np.clip(np.floor(rc[:, 1].min() - margin_mm / dc), 0, cols - 1))
        c1 = int(np.clip(np.ceil(rc[:, 1].max() + margin_mm / dc), c0 + 1, cols))
    img = img[r0:r1, c0:c1]
    lo, hi = (0.0, 3.0) if label else np.percentile(img, [0.5, 99.5])
    grey = np.clip((img - lo) / (hi - lo if hi > lo else 1.0) * 255, 0, 255).astype(np.uint8)
    rc = np.array([[r0 - 0.5, c0 - 0.5], [r0 - 0.5, c1 - 0.5], [r1 - 0.5, c1 - 0.5], [r1 - 0.5, c0 - 0.5]])
    dr, dc = plane.pixel_spacing
    x, y = plane.orientation[:3], plane.orientation[3:]
    corners = plane.position + (rc[:, 1:2] * dc) * x + (rc[:, 0:1] * dr) * y
    quad = pv.PolyData(corners, np.array([4, 0, 1, 2, 3]))
    # pyvista puts an array's row 0 at the top of the texture (t = 1); corner 0 is the
    # outer corner of the crop's pixel (0, 0)
    quad.active_texture_coordinates = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)
    return quad, pv.Texture(np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2)))


def plane_pixels(plane, xyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """(row, col) of the projection of patient points onto an image plane."""
    d = np.asarray(xyz, float) - plane.position
    dr, dc = plane.pixel_spacing
    return np.stack([d @ plane.orientation[3:] / dr, d @ plane.orientation[:3] / dc], axis=-1)


def heart_snapshot(
    runs: Mapping[str, NDArray[np.float64]],
    triangles: NDArray[np.int64],
    *,
    deviation: NDArray[np.float64] | None = None,
    contour_lines: Sequence[NDArray[np.float64]] = (),
    plane=None,
    frame: int = 0,
    label_image: bool = False,
    title: str = "",
    window_size: tuple[int, int] = (1300, 620),
    view: NDArray[np.float64] | None = None,
    up: NDArray[np.float64] | None = None,
    opacity: float = 0.8,
) -> Picture:
    """Render runs side by side.

    Parameters
    ----------
    runs : mapping of name to (n, 3) node positions, mm (e.g. pilot, controlled)
    triangles : (k, 3) the surface drawn
    deviation : (n,) mm, optional
        Colours the last run (the controlled one); the colour bar spans 0 … its max.
    contour_lines : sequence of (m, 3) polylines, mm
        Image contours of the frame, drawn white in every view.
    plane : ImagePlane, optional
        An image slice drawn in place (frame ``frame``).
    view, up : (3,) optional
        Camera direction (from the focal point toward the camera) and view-up.
    opacity : float
        Of the heart surface, so that the contours inside it show.
    """
    pv = _pyvista()
    names = list(runs)
    pl = pv.Plotter(off_screen=True, window_size=list(window_size), shape=(1, len(names)), border=False)
    pl.set_background("white")
    allpts = np.vstack([np.asarray(q)[np.unique(triangles)] for q in runs.values()])
    centre = allpts.mean(axis=0)
    radius = float(np.linalg.norm(allpts - centre, axis=1).max())
    lines = None
    if contour_lines:
        pts, cells, off = [], [], 0
        for p in contour_lines:
            p = np.asarray(p, float)
            if len(p) < 2:
                continue
            pts.append(p)
            cells.append(np.r_[len(p), np.arange(off, off + len(p))])
            off += len(p)
        if pts:
            lines = pv.PolyData(np.vstack(pts), lines=np.concatenate(cells))
    for k, name in enumerate(names):
        pl.subplot(0, k)
        surf = surface_polydata(runs[name], triangles)
        if deviation is not None and k == len(names) - 1:
            surf.point_data["deviation from pilot (mm)"] = np.asarray(deviation, float)
            vmax = float(np.max(deviation)) if np.max(deviation) > 0 else 1.0
            pl.add_mesh(surf, scalars="deviation from pilot (mm)", cmap="magma_r", clim=(0, vmax),
                        smooth_shading=True, opacity=opacity,
                        scalar_bar_args={"title": "deviation (mm)", "color": "black", "vertical": True,
                                         "position_x": 0.84, "position_y": 0.2, "height": 0.6, "width": 0.06,
                                         "title_font_size": 14, "label_font_size": 12})
        else:
            pl.add_mesh(surf, color="#e7b8a8", smooth_shading=True, specular=0.2, opacity=opacity)
        if lines is not None:
            pl.add_mesh(lines, color="#1c7ed6", line_width=2.5)
        if plane is not None:
            quad, tex = _image_plane_actor(pv, plane, frame, label=label_image, around=allpts)
            pl.add_mesh(quad, texture=tex, opacity=0.9)
        pl.add_text(f"{name}", font_size=11, color="black", position="upper_left")
        d = np.asarray(view if view is not None else (1.0, 0.6, 0.4), float)
        d = d / np.linalg.norm(d)
        pl.camera.focal_point = tuple(centre)
        pl.camera.position = tuple(centre + 4.2 * radius * d)
        if up is not None:
            pl.camera.up = tuple(np.asarray(up, float))
        pl.camera.view_angle = 30.0
    if len(names) > 1:
        pl.link_views()
    png = pl.screenshot(return_img=True, transparent_background=False)
    pl.close()
    import cv2

    # a rendered surface is a photograph for the encoder: WebP (issue #19)
    return encode_photo(cv2.cvtColor(np.asarray(png, np.uint8)[..., :3], cv2.COLOR_RGB2BGR), title or "3D snapshot")
