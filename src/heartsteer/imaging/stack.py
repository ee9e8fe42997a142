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
    """

    slice_id: int
    images: NDArray[np.float32]
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    pixel_spacing: NDArray[np.float64]
    frame_times: NDArray[np.float64]
    source: str = ""

    def __post_init__(self) -> None:
        images = np.asarray(self.images)
        if images.ndim != 3 or min(images.shape) < 1:
            raise InputError(f"{self._where()}: images must have shape (frames, rows, cols), got {images.shape}")
        pos = np.asarray(self.position, float).reshape(-1)
        ori = np.asarray(self.orientation, float).reshape(-1)
        sp = np.asarray(self.pixel_spacing, float).reshape(-1)
        ft = np.asarray(self.frame_times, float).reshape(-1)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise InputError(f"{self._where()}: position must be 3 finite numbers, got {pos.tolist()}")
        if ori.shape != (6,) or not np.all(np.isfinite(ori)):
            raise InputError(f"{self._where()}: orientation must be 6 finite numbers, got {ori.tolist()}")
        x, y = ori[:3], ori[3:]
        if abs(np.linalg.norm(x) - 1) > 1e-3 or abs(np.linalg.norm(y) - 1) > 1e-3 or abs(x @ y) > 1e-3:
            raise InputError(f"{self._where()}: orientation {ori.tolist()} is not two orthonormal directions")
        if sp.shape != (2,) or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
            raise InputError(f"{self._where()}: pixel spacing must be two positive numbers, got {sp.tolist()}")
        if ft.shape != (images.shape[0],):
            raise InputError(
                f"{self._where()}: {ft.size} frame times for {images.shape[0]} frames"
            )
        object.__setattr__(self, "images", images.astype(np.float32, copy=False))
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "orientation", ori)
        object.__setattr__(self, "pixel_spacing", sp)
        object.__setattr__(self, "frame_times", ft)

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
