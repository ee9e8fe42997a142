"""One structure for cine sectional images from any reader (ARCHITECTURE §3, §4).

Geometry follows DICOM: pixel (row r, column c) of a slice sits at
``P + c*Δc*X + r*Δr*Y`` in patient coordinates (LPS, mm), with ``P`` the
ImagePositionPatient, ``X`` and ``Y`` the first and second halves of
ImageOrientationPatient, ``Δr`` and ``Δc`` the PixelSpacing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError

#: Pixel spacings (mm) outside this range are refused: no cardiac image has 10 µm or 10 cm pixels,
#: and every mm-based option (ROI, radii, wall widths) would be meaningless on such a grid.
PIXEL_SPACING_RANGE_MM = (0.01, 100.0)


def check_slice_geometry(
    where: str, position: ArrayLike, orientation: ArrayLike, pixel_spacing: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Validate DICOM-style slice geometry; return (position (3,), orientation (6,), spacing (2,)).

    Raises InputError naming ``where`` unless the position is 3 finite numbers, the
    orientation two orthonormal directions and the spacing two numbers in
    :data:`PIXEL_SPACING_RANGE_MM`.
    """
    pos = np.asarray(position, float).reshape(-1)
    ori = np.asarray(orientation, float).reshape(-1)
    sp = np.asarray(pixel_spacing, float).reshape(-1)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)):
        raise InputError(f"{where}: position must be 3 finite numbers, got {pos.tolist()}")
    if ori.shape != (6,) or not np.all(np.isfinite(ori)):
        raise InputError(f"{where}: orientation must be 6 finite numbers, got {ori.tolist()}")
    x, y = ori[:3], ori[3:]
    if abs(np.linalg.norm(x) - 1) > 1e-3 or abs(np.linalg.norm(y) - 1) > 1e-3 or abs(x @ y) > 1e-3:
        raise InputError(f"{where}: orientation {ori.tolist()} is not two orthonormal directions")
    if sp.shape != (2,) or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
        raise InputError(f"{where}: pixel spacing must be two positive numbers, got {sp.tolist()}")
    lo, hi = PIXEL_SPACING_RANGE_MM
    if np.any(sp < lo) or np.any(sp > hi):
        raise InputError(f"{where}: pixel spacing {sp.tolist()} mm is outside the plausible {lo:g} ... {hi:g} mm "
                         f"(wrong units or a corrupt header?)")
    return pos, ori, sp


@dataclass(frozen=True, eq=False)
class Slice:
    """One slice position of a cine series.

    Attributes
    ----------
    slice_id : int
        Identifier written to SliceInfoFile and GP files (``frameID`` column).
    images : ndarray of shape (F, rows, cols), float32
        Intensities over the cardiac cycle.
    position : ndarray of shape (3,), mm
        Patient position (LPS) of the centre of pixel (0, 0).
    orientation : ndarray of shape (6,)
        Unit row direction ``X`` (along increasing column index) then unit
        column direction ``Y`` (along increasing row index).
    pixel_spacing : ndarray of shape (2,), mm
        ``(Δr, Δc)``: spacing between rows, then between columns.
    frame_times : ndarray of shape (F,), s
        Time of each frame after the R wave.
    source : str
        Where the slice came from (file or series), for messages. Never a patient name.
    thickness : float or None
        Slice thickness, mm, when the source gives it.
    meta : dict
        Non-identifying facts about the source, for writers and messages. Keys
        used by the readers: ``image_file`` (the file name written to the first
        column of SliceInfoFile.txt), ``series_number`` (DICOM SeriesNumber),
        ``view`` (``"SAX"`` or ``"LAX"``), ``frame_files`` (source file of each
        frame, relative to the folder read), ``cycle_s`` (the R-R interval of the
        acquisition, s, when the source gives it: :attr:`cycle`). Never header fields that identify
        a person (names, birth dates, patient ids, UIDs, descriptions).
    """

    slice_id: int
    images: NDArray[np.float32]
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    pixel_spacing: NDArray[np.float64]
    frame_times: NDArray[np.float64]
    source: str = ""
    thickness: float | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        images = np.asarray(self.images)
        if images.ndim != 3 or min(images.shape) < 1:
            raise InputError(f"{self._where()}: images must have shape (frames, rows, cols), got {images.shape}")
        pos, ori, sp = check_slice_geometry(self._where(), self.position, self.orientation,
                                            self.pixel_spacing)
        ft = np.asarray(self.frame_times, float).reshape(-1)
        if ft.shape != (images.shape[0],):
            raise InputError(
                f"{self._where()}: {ft.size} frame times for {images.shape[0]} frames"
            )
        object.__setattr__(self, "images", images.astype(np.float32, copy=False))
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "orientation", ori)
        object.__setattr__(self, "pixel_spacing", sp)
        object.__setattr__(self, "frame_times", ft)
        if self.thickness is not None:
            th = float(self.thickness)
            if not np.isfinite(th) or th <= 0:
                raise InputError(f"{self._where()}: slice thickness must be a positive number, got {self.thickness}")
            object.__setattr__(self, "thickness", th)

    def _where(self) -> str:
        return f"slice {self.slice_id}" + (f" ({self.source})" if self.source else "")

    @property
    def n_frames(self) -> int:
        return int(self.images.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of one frame."""
        return int(self.images.shape[1]), int(self.images.shape[2])

    @property
    def cycle(self) -> float | None:
        """The image cycle (s) the frames were acquired over, or None for a single frame.

        The source's own (``meta["cycle_s"]``: DICOM NominalInterval) when it is longer
        than the frames' span; else the frames' count times their median interval, which
        is right for frames spread evenly over one cycle (a study of end-diastole and
        end-systole alone needs the source's).
        """
        t = self.frame_times
        given = self.meta.get("cycle_s")
        if given is not None and np.isfinite(given) and float(given) > t[-1] - t[0]:
            return float(given)
        return float(len(t) * np.median(np.diff(t))) if len(t) > 1 else None

    @property
    def row_direction(self) -> NDArray[np.float64]:
        """Unit vector ``X``: the patient direction of increasing column index."""
        return self.orientation[:3]

    @property
    def col_direction(self) -> NDArray[np.float64]:
        """Unit vector ``Y``: the patient direction of increasing row index."""
        return self.orientation[3:]

    @property
    def normal(self) -> NDArray[np.float64]:
        """Unit slice normal ``X × Y``."""
        n = np.cross(self.row_direction, self.col_direction)
        return n / np.linalg.norm(n)

    def pixel_to_patient(self, rc: ArrayLike) -> NDArray[np.float64]:
        """Map pixel coordinates to patient mm.

        Parameters
        ----------
        rc : array_like of shape (..., 2)
            (row, col) pixel coordinates; fractional values are allowed.

        Returns
        -------
        ndarray of shape (..., 3), mm (LPS)
        """
        rc = np.asarray(rc, float)
        dr, dc = self.pixel_spacing
        return (
            self.position
            + (rc[..., 1:2] * dc) * self.row_direction
            + (rc[..., 0:1] * dr) * self.col_direction
        )

    def patient_to_pixel(self, xyz: ArrayLike) -> NDArray[np.float64]:
        """Project patient points onto the slice plane; return (row, col), shape (..., 2)."""
        d = np.asarray(xyz, float) - self.position
        dr, dc = self.pixel_spacing
        col = d @ self.row_direction / dc
        row = d @ self.col_direction / dr
        return np.stack([row, col], axis=-1)

    def distance_to_plane(self, xyz: ArrayLike) -> NDArray[np.float64]:
        """Signed distance (mm) of patient points from the slice plane along :attr:`normal`."""
        return (np.asarray(xyz, float) - self.position) @ self.normal


@dataclass(frozen=True, eq=False)
class SliceStack:
    """The short-axis cine stack of one patient.

    Attributes
    ----------
    slices : list of Slice
        Ordered from base to apex (decreasing position along the long axis
        toward the apex); every slice has the same number of frames.
    patient_id : str
        The configured id; identifying header fields never enter this structure.
    ed_frame, es_frame : int or None
        0-based end-diastolic and end-systolic frames when the source says so.
    """

    slices: list[Slice]
    patient_id: str = "patient"
    ed_frame: int | None = 0
    es_frame: int | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.slices:
            raise InputError(f"patient {self.patient_id}: no short-axis slices")
        frames = {s.n_frames for s in self.slices}
        if len(frames) != 1:
            raise InputError(
                f"patient {self.patient_id}: slices have different frame counts {sorted(frames)}"
            )

    @property
    def n_frames(self) -> int:
        return self.slices[0].n_frames

    def __len__(self) -> int:
        return len(self.slices)

    def __iter__(self):
        return iter(self.slices)

    def by_id(self, slice_id: int) -> Slice:
        for s in self.slices:
            if s.slice_id == slice_id:
                return s
        raise KeyError(slice_id)


#: Patient direction (LPS) from the base of a normally placed heart toward its
#: apex: to the patient's left, anterior and inferior. Only its sign against a
#: stack normal is used, so any short-axis prescription decides it clearly
#: (the real study's in ``../shared/data`` lies nearly along it).
APEX_HINT_LPS = np.array([1.0, -1.0, -1.0]) / np.sqrt(3.0)


def mean_normal(slices: list[Slice]) -> NDArray[np.float64]:
    """Mean unit normal of nearly parallel slices, signs aligned to the first.

    Parameters
    ----------
    slices : list of Slice

    Returns
    -------
    ndarray of shape (3,)
    """
    normals = np.array([s.normal for s in slices], float)
    signs = np.where(normals @ normals[0] < 0, -1.0, 1.0)
    n = (normals * signs[:, None]).sum(axis=0)
    return n / np.linalg.norm(n)


def apex_direction(slices: list[Slice]) -> NDArray[np.float64] | None:
    """Unit stack axis pointing from base toward apex, or None if undecidable.

    The sign comes from :data:`APEX_HINT_LPS`; a stack whose normal is almost
    perpendicular to it (|cos| < 0.1, e.g. a sagittal stack) gives None.
    """
    n = mean_normal(slices)
    c = float(n @ APEX_HINT_LPS)
    if abs(c) < 0.1:
        return None
    return n if c > 0 else -n


def order_base_to_apex(slices: list[Slice]) -> list[Slice]:
    """Return parallel slices sorted from base to apex.

    Slices are sorted by their position along :func:`apex_direction`. When the
    direction cannot be decided the given order is kept.
    """
    slices = list(slices)
    if len(slices) < 2:
        return slices
    a = apex_direction(slices)
    if a is None:
        return slices
    depth = [float(s.position @ a) for s in slices]
    order = sorted(range(len(slices)), key=lambda i: (depth[i], i))
    return [slices[i] for i in order]


#: Contour types of the short-axis guide points (ARCHITECTURE §5).
SAX_CONTOUR_TYPES = (
    "SAX_LV_ENDOCARDIAL",
    "SAX_LV_EPICARDIAL",
    "SAX_RV_FREEWALL",
    "SAX_RV_SEPTUM",
    "SAX_RV_EPICARDIAL",
)
#: Their long-axis equivalents.
LAX_CONTOUR_TYPES = tuple(t.replace("SAX_", "LAX_") for t in SAX_CONTOUR_TYPES)


@dataclass(frozen=True, eq=False)
class SliceContour:
    """Ordered points of one contour type on one slice at one frame.

    This is one record of a biv-me guide-point file (ARCHITECTURE §5); the
    readers and writers of :mod:`heartsteer.io.gpfile` use it, and so do the
    segmentation and the phantom.

    Attributes
    ----------
    frame : int
        0-based frame index (the NNN of ``GPFile_NNN.txt``).
    slice_id : int
        Slice id of SliceInfoFile.txt (the ``frameID`` column).
    kind : str
        Contour type, e.g. ``"SAX_LV_ENDOCARDIAL"`` or a landmark such as
        ``"RV_INSERT"``; no whitespace.
    points : ndarray of shape (k, 3), float64, mm
        Patient coordinates (LPS), ordered along the contour. A closed contour
        does not repeat its first point.
    weights : ndarray of shape (k,), float64
        Fitting weight of each point (1.0 unless the source says otherwise).
    """

    frame: int
    slice_id: int
    kind: str
    points: NDArray[np.float64]
    weights: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, float)
        if pts.ndim == 1 and pts.size == 3:
            pts = pts.reshape(1, 3)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(
                f"contour {self.kind} of slice {self.slice_id}, frame {self.frame}: "
                f"points must have shape (k, 3), got {pts.shape}"
            )
        if not np.all(np.isfinite(pts)):
            raise InputError(
                f"contour {self.kind} of slice {self.slice_id}, frame {self.frame}: non-finite points"
            )
        w = np.ones(len(pts)) if self.weights is None else np.asarray(self.weights, float).reshape(-1)
        if w.shape != (len(pts),):
            raise InputError(
                f"contour {self.kind} of slice {self.slice_id}, frame {self.frame}: "
                f"{w.size} weights for {len(pts)} points"
            )
        kind = str(self.kind)
        if not kind or any(ch.isspace() for ch in kind):
            raise InputError(f"contour type {kind!r} must be a non-empty word without whitespace")
        object.__setattr__(self, "frame", int(self.frame))
        object.__setattr__(self, "slice_id", int(self.slice_id))
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "weights", w)

    def __len__(self) -> int:
        return int(self.points.shape[0])
