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


def _lv_radii(k: int, f: int, n_frames: int, *, r_ed: float, r_es: float, wall: float) -> tuple[float, float]:
    apex = 1.0 - 0.12 * k  # smaller toward the apex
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
    sub = (np.arange(s) + 0.5) / s - 0.5
    rr = (np.arange(rows)[:, None] + sub[None, :]).reshape(-1)
    cc = (np.arange(cols)[:, None] + sub[None, :]).reshape(-1)
    R, C = np.meshgrid(rr, cc, indexing="ij")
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
