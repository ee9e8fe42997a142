"""A beating disc-and-ring cine stack with exact ground truth, built in code.

Each slice shows an LV (bright disc of blood inside a dark ring of
myocardium) and an RV (a bright crescent on the LV's right-anterior side,
bounded by the LV epicardium and a thin dark free wall) in grey tissue.
Pixel values are exact area fractions (8 × 8 samples per pixel), so the
tissue boundaries lie where the intensity is halfway between the two sides;
Gaussian noise from a fixed seed is added. The cavity radius follows a
cosine beat and the wall keeps its area (it thickens in systole).
"""

from __future__ import annotations

import numpy as np

from heartsteer.imaging.stack import Slice, SliceStack

BLOOD, MYO, TISSUE = 1.0, 0.25, 0.5


def _fine_grid(shape: tuple[int, int], supersample: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column coordinates of ``supersample`` × ``supersample`` samples per pixel."""
    rows, cols = shape
    sub = (np.arange(supersample) + 0.5) / supersample - 0.5
    rr = (np.arange(rows)[:, None] + sub[None, :]).reshape(-1)
    cc = (np.arange(cols)[:, None] + sub[None, :]).reshape(-1)
    return np.meshgrid(rr, cc, indexing="ij")


def _lv_radii(k: int, f: int, n_frames: int, *, r_ed: float, r_es: float, wall: float,
              taper: float = 0.12) -> tuple[float, float]:
    apex = 1.0 - taper * k  # smaller toward the apex
    phase = 0.5 * (1 - np.cos(2 * np.pi * f / n_frames))  # 0 at ED (frame 0), 1 at mid-cycle
    r_endo = apex * (r_ed - (r_ed - r_es) * phase)
    r0 = apex * r_ed
    r_epi = float(np.sqrt(r_endo**2 + (r0 + wall) ** 2 - r0**2))
    return float(r_endo), r_epi


def ring_stack(
    *,
    n_slices: int = 4,
    n_frames: int = 8,
    shape: tuple[int, int] = (96, 96),
    spacing: float = 1.5,
    r_ed: float = 16.0,
    r_es: float = 10.0,
    wall: float = 8.0,
    rv: bool = True,
    noise: float = 0.03,
    seed: int = 0,
    supersample: int = 8,
) -> tuple[SliceStack, np.ndarray, dict]:
    """The stack, its labels (slices, frames, rows, cols) and exact radii.

    Returns
    -------
    stack : SliceStack
        Axial-like geometry (X = +x, Y = +y in LPS); slice k at z = -10 k mm.
    labels : ndarray (slices, frames, rows, cols), uint8
        ACDC codes at pixel centres.
    truth : dict
        ``{(slice_id, frame): {"centre": (row, col), "endo": r, "epi": r}}``, pixels.
    """
    rng = np.random.default_rng(seed)
    rows, cols = shape
    centre = np.array([rows / 2 + 4.3, cols / 2 + 6.7])
    u = np.array([-1.0, -1.0]) / np.sqrt(2)  # RV side: patient right-anterior in this geometry
    s = supersample
    R, C = _fine_grid(shape, s)
    Rc, Cc = np.meshgrid(np.arange(rows, dtype=float), np.arange(cols, dtype=float), indexing="ij")
    slices, labels, truth = [], np.zeros((n_slices, n_frames, rows, cols), np.uint8), {}

    def tissue_map(Rg, Cg, r_endo, r_epi, k):
        d = np.hypot(Rg - centre[0], Cg - centre[1])
        img = np.full(Rg.shape, TISSUE)
        lab = np.zeros(Rg.shape, np.uint8)
        if rv:
            rv_c = centre + u * (r_epi * 0.55)
            rv_r = r_epi * 1.05 * (1.0 - 0.1 * k)
            drv = np.hypot(Rg - rv_c[0], Cg - rv_c[1])
            wall_px = 3.0 / spacing
            outer = (drv < rv_r + wall_px) & (d >= r_epi)
            img[outer] = MYO
            cav = (drv < rv_r) & (d >= r_epi)
            img[cav] = BLOOD
            lab[cav] = 1
        img[d < r_epi] = MYO
        lab[d < r_epi] = 2
        img[d < r_endo] = BLOOD
        lab[d < r_endo] = 3
        return img, lab

    for k in range(n_slices):
        images = np.empty((n_frames, rows, cols), np.float32)
        for f in range(n_frames):
            r_endo, r_epi = _lv_radii(k, f, n_frames, r_ed=r_ed / spacing, r_es=r_es / spacing, wall=wall / spacing)
            fine, _ = tissue_map(R, C, r_endo, r_epi, k)
            img = fine.reshape(rows, s, cols, s).mean(axis=(1, 3))
            images[f] = (img + rng.normal(0, noise, img.shape)) * 400.0
            _, labels[k, f] = tissue_map(Rc, Cc, r_endo, r_epi, k)
            truth[(k + 1, f)] = {"centre": centre.copy(), "endo": r_endo, "epi": r_epi}
        slices.append(
            Slice(
                slice_id=k + 1,
                images=images,
                position=np.array([-cols / 2 * spacing, -rows / 2 * spacing, -10.0 * k]),
                orientation=np.array([1.0, 0, 0, 0, 1.0, 0]),
                pixel_spacing=np.array([spacing, spacing]),
                frame_times=np.arange(n_frames) * (0.8 / n_frames),
                source=f"synthetic slice {k + 1}",
            )
        )
    return SliceStack(slices, patient_id="synthetic", ed_frame=0), labels, truth


def circle(centre, radius, n: int = 256) -> np.ndarray:
    """Points (row, col) of a circle."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([centre[0] + radius * np.sin(t), centre[1] + radius * np.cos(t)], axis=1)


def _ellipsoid_lv(f: int, n_frames: int, *, a: float, c: float, wall: float) -> tuple[float, float, float, float]:
    """Cavity and epicardial semi-axes (radial, along the axis) of the beating ellipsoid, mm."""
    phase = 0.5 * (1 - np.cos(2 * np.pi * f / n_frames))
    a_f, c_f = a * (1 - 0.3 * phase), c * (1 - 0.1 * phase)
    w_f = wall * (1 + 0.4 * phase)
    return a_f, c_f, a_f + w_f, c_f + w_f


def ellipsoid_study(
    *,
    sax_z: tuple[float, ...] = (-4.0, -14.0, -24.0, -34.0),
    lax_y: tuple[float, ...] = (0.0,),
    n_frames: int = 8,
    spacing: float = 1.5,
    a: float = 20.0,
    c: float = 50.0,
    wall: float = 8.0,
    atrial_wall: float = 1.5,
    noise: float = 0.03,
    seed: int = 0,
    supersample: int = 4,
) -> tuple[SliceStack, list[Slice], callable]:
    """A beating half-ellipsoid LV (axis along -z, base at z = 0) cut by short- and long-axis planes.

    The cavity is ``(x² + y²)/a² + z²/c² < 1`` (z < 0), the epicardium the same with
    the wall added to both semi-axes; above the base (the valves' annulus, z = 0) a
    blood-filled cylinder of the cavity's radius with an ``atrial_wall`` mm wall (an atrium)
    sits in grey tissue, so a long-axis view's cavity is open toward it. Short-axis slices lie
    at ``z = sax_z`` (base to apex), long-axis views in the planes ``y = lax_y`` (rows run
    toward the apex). Pixel values are area fractions.

    Returns
    -------
    stack, views, axes : SliceStack, list of Slice, callable
        ``axes(f)`` gives ``(a_f, c_f, a_epi, c_epi)`` mm, the semi-axes at frame ``f``.
    """
    rng = np.random.default_rng(seed)
    s = supersample
    sub = (np.arange(s) + 0.5) / s - 0.5
    times = np.arange(n_frames) * (0.8 / n_frames)

    def render(position, x_dir, y_dir, shape):
        rows, cols = shape
        rr = (np.arange(rows)[:, None] + sub[None, :]).reshape(-1)
        cc = (np.arange(cols)[:, None] + sub[None, :]).reshape(-1)
        R, C = np.meshgrid(rr, cc, indexing="ij")
        xyz = position + (C[..., None] * spacing) * x_dir + (R[..., None] * spacing) * y_dir
        x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
        rho2 = x**2 + y**2
        images = np.empty((n_frames, rows, cols), np.float32)
        for f in range(n_frames):
            a_f, c_f, a_e, c_e = _ellipsoid_lv(f, n_frames, a=a, c=c, wall=wall)
            img = np.full(R.shape, TISSUE)
            below = z < 0
            img[below & (rho2 / a_e**2 + z**2 / c_e**2 < 1)] = MYO
            img[below & (rho2 / a_f**2 + z**2 / c_f**2 < 1)] = BLOOD
            atrium = (z >= 0) & (z < 30)  # its wall is thin: the myocardium ends at the annulus, z = 0
            img[atrium & (rho2 < (a_f + atrial_wall) ** 2)] = MYO
            img[atrium & (rho2 < a_f**2)] = BLOOD
            img = img.reshape(rows, s, cols, s).mean(axis=(1, 3))
            images[f] = (img + rng.normal(0, noise, img.shape)) * 400.0
        return images

    n = 96
    half = n / 2 * spacing
    sax = []
    for k, z in enumerate(sax_z):
        pos = np.array([-half + 3.1, -half + 4.7, z])
        x_dir, y_dir = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
        sax.append(Slice(k + 1, render(pos, x_dir, y_dir, (n, n)), pos, np.r_[x_dir, y_dir],
                         np.array([spacing, spacing]), times, source=f"synthetic SAX {k + 1}"))
    views = []
    for j, y in enumerate(lax_y):
        pos = np.array([-half + 2.3, y, 30.0])
        x_dir, y_dir = np.array([1.0, 0, 0]), np.array([0, 0, -1.0])
        views.append(Slice(len(sax_z) + j + 1, render(pos, x_dir, y_dir, (64, n)), pos, np.r_[x_dir, y_dir],
                           np.array([spacing, spacing]), times, source=f"synthetic LAX {j + 1}",
                           meta={"view": "LAX"}))
    stack = SliceStack(sax, patient_id="synthetic", ed_frame=0)
    return stack, views, lambda f: _ellipsoid_lv(f, n_frames, a=a, c=c, wall=wall)


def open_base_stack(
    *,
    n_slices: int = 4,
    n_frames: int = 8,
    shape: tuple[int, int] = (96, 96),
    spacing: float = 1.5,
    r_ed: float = 16.0,
    r_es: float = 11.0,
    wall: float = 8.0,
    gap_deg: float = 80.0,
    gap_frames: tuple[int, ...] | None = None,
    gap_level: float = BLOOD,
    base_shift: float = 0.0,
    taper: float = 0.03,
    noise: float = 0.02,
    seed: int = 1,
    supersample: int = 4,
) -> tuple[SliceStack, dict]:
    """A disc-and-ring stack whose basal slice (id 1) the valve plane cuts: over ``gap_deg``
    about the direction (row -1, col +1) its myocardium is missing and tissue of intensity
    ``gap_level`` runs on outward to the image edge (blood: an outflow tract; greyer: the valve
    leaflets' partial volume), in the frames ``gap_frames`` (default all). ``base_shift``
    moves the basal slice's ring off the others' (a fraction of its end-diastolic cavity radius);
    ``taper``: how much smaller each slice is than the one above it (fraction).

    Returns the stack and ``{(slice_id, frame): {"centre", "endo", "epi", "gap"}}`` (pixels;
    ``gap``: whether the ring is open in that frame).
    """
    rng = np.random.default_rng(seed)
    rows, cols = shape
    centre = np.array([rows / 2 + 2.3, cols / 2 + 1.7])
    s = supersample
    R, C = _fine_grid(shape, s)
    gap_dir = np.arctan2(-1.0, 1.0)
    slices, truth = [], {}
    for k in range(n_slices):
        c = centre + (np.array([0.0, base_shift * r_ed / spacing]) if k == 0 else 0.0)
        images = np.empty((n_frames, rows, cols), np.float32)
        for f in range(n_frames):
            r_endo, r_epi = _lv_radii(k, f, n_frames, r_ed=r_ed / spacing, r_es=r_es / spacing, wall=wall / spacing,
                                      taper=taper)
            open_here = k == 0 and (gap_frames is None or f in gap_frames)
            d = np.hypot(R - c[0], C - c[1])
            th = np.arctan2(R - c[0], C - c[1])
            in_gap = np.abs(np.angle(np.exp(1j * (th - gap_dir)))) < np.radians(gap_deg) / 2
            img = np.full(R.shape, TISSUE)
            img[d < r_epi] = MYO
            if open_here:
                img[in_gap & (d >= r_endo)] = gap_level
            img[d < r_endo] = BLOOD
            img = img.reshape(rows, s, cols, s).mean(axis=(1, 3))
            images[f] = (img + rng.normal(0, noise, img.shape)) * 400.0
            truth[(k + 1, f)] = {"centre": c.copy(), "endo": r_endo, "epi": r_epi, "gap": open_here}
        slices.append(Slice(slice_id=k + 1, images=images,
                            position=np.array([-cols / 2 * spacing, -rows / 2 * spacing, -10.0 * k]),
                            orientation=np.array([1.0, 0, 0, 0, 1.0, 0]), pixel_spacing=np.array([spacing, spacing]),
                            frame_times=np.arange(n_frames) * (0.8 / n_frames), source=f"synthetic slice {k + 1}"))
    return SliceStack(slices, patient_id="synthetic", ed_frame=0), truth
