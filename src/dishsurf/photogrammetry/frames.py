"""Where a camera's pixels come from: a whole frame, a TIFF on disk, or readout windows.

Measurement reads only the windows around its targets (DESIGN.md s6: ~4 MB for a
whole epoch), so every source answers one question, :meth:`FrameSource.window`.
Each holds all the exposures of one camera in one epoch, shape ``(n, height,
width)``; image arrays are indexed ``[v, u]`` (DESIGN.md s3).

* :class:`ArrayFrames`: frames in memory;
* :class:`TiffFrames`: an uncompressed TIFF, memory-mapped, so only the windows asked
  for are read from disk;
* :class:`RoiFrames`: the regions of interest a multi-ROI camera reads out (or a
  simulator writes for sensors too large to store whole).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError

__all__ = ["ArrayFrames", "FrameSource", "MeanFrames", "MissingWindow", "RoiFrames", "TiffFrames"]


# Exposures of 16-bit pixels whose sum a uint32 holds: 65537 * 65535 < 2**32.
_MAX_EXACT_SUM = 65537


class MissingWindow(LookupError):
    """The source holds no pixels for the window asked for (an ROI source)."""


class FrameSource:
    """All exposures of one camera in one epoch.

    Attributes
    ----------
    camera_id : str
    shape : tuple of int
        ``(n_exposures, height_px, width_px)``.
    """

    camera_id: str
    shape: tuple

    @property
    def n_exposures(self):
        """Number of exposures."""
        return self.shape[0]

    def window(self, u0, v0, width, height):
        """Pixels ``[v0:v0+height, u0:u0+width]`` of every exposure, ``(n, h, w)`` uint16.

        The window must lie inside the sensor (callers clip and flag edges).
        """
        raise NotImplementedError

    def _check(self, u0, v0, width, height):
        _, h, w = self.shape
        if u0 < 0 or v0 < 0 or u0 + width > w or v0 + height > h or width < 1 or height < 1:
            raise InputError(
                f"window u {u0}..{u0 + width}, v {v0}..{v0 + height} is outside the "
                f"{w} x {h} px sensor of camera {self.camera_id}"
            )


@dataclass(frozen=True)
class ArrayFrames(FrameSource):
    """Frames in memory, ``(n, height, width)`` (a 2-D array is one exposure)."""

    camera_id: str
    data: np.ndarray

    def __post_init__(self):
        data = np.asarray(self.data)
        if data.ndim == 2:
            data = data[None]
        if data.ndim != 3:
            raise InputError(
                f"frames of {self.camera_id} must be 2-D or 3-D, got shape {data.shape}"
            )
        object.__setattr__(self, "data", data)

    @property
    def shape(self):
        """``(n_exposures, height_px, width_px)``."""
        return self.data.shape

    def window(self, u0, v0, width, height):
        """See :meth:`FrameSource.window`."""
        self._check(u0, v0, width, height)
        return self.data[:, v0 : v0 + height, u0 : u0 + width]


@dataclass(frozen=True)
class TiffFrames(FrameSource):
    """An uncompressed (multi-page) TIFF, memory-mapped.

    Raises InputError on open when the file is missing, unreadable, compressed,
    truncated, or not of ``expected_shape`` ``(height, width)`` when given.
    """

    camera_id: str
    path: str
    expected_shape: tuple | None = None

    def __post_init__(self):
        import tifffile

        try:
            data = tifffile.memmap(self.path, mode="r")
        except FileNotFoundError:
            raise InputError(f"camera {self.camera_id}: no frame file {self.path}") from None
        except (ValueError, OSError, tifffile.TiffFileError) as exc:
            raise InputError(
                f"camera {self.camera_id}: cannot read {self.path} as an uncompressed TIFF ({exc})"
            ) from None
        if data.ndim == 2:
            data = data[None]
        if data.ndim != 3 or data.dtype != np.uint16:
            raise InputError(
                f"camera {self.camera_id}: {self.path} holds {data.dtype} of shape {data.shape}, "
                "expected 16-bit frames"
            )
        if self.expected_shape is not None and tuple(data.shape[1:]) != tuple(self.expected_shape):
            raise InputError(
                f"camera {self.camera_id}: {self.path} is {data.shape[2]} x {data.shape[1]} px, "
                f"the camera's sensor is {self.expected_shape[1]} x {self.expected_shape[0]}"
            )
        object.__setattr__(self, "_data", data)

    @property
    def shape(self):
        """``(n_exposures, height_px, width_px)``."""
        return self._data.shape

    def window(self, u0, v0, width, height):
        """See :meth:`FrameSource.window`; reads only these pixels from disk."""
        self._check(u0, v0, width, height)
        return np.array(self._data[:, v0 : v0 + height, u0 : u0 + width])


@dataclass(frozen=True)
class RoiFrames(FrameSource):
    """Readout windows of a sensor of ``width_px`` x ``height_px``.

    Attributes
    ----------
    origins : (K, 2) int ndarray
        ``(u0, v0)`` of each ROI.
    windows : (K, n, h, w) uint16 ndarray
        The ROIs' pixels, every exposure.
    """

    camera_id: str
    origins: np.ndarray
    windows: np.ndarray
    width_px: int
    height_px: int

    @property
    def shape(self):
        """``(n_exposures, height_px, width_px)``."""
        return (self.windows.shape[1], self.height_px, self.width_px)

    def window(self, u0, v0, width, height):
        """See :meth:`FrameSource.window`; the window must lie inside one ROI."""
        self._check(u0, v0, width, height)
        o = np.asarray(self.origins)
        h, w = self.windows.shape[2:]
        inside = (
            (o[:, 0] <= u0)
            & (o[:, 1] <= v0)
            & (o[:, 0] + w >= u0 + width)
            & (o[:, 1] + h >= v0 + height)
        )
        if not inside.any():
            raise MissingWindow(f"camera {self.camera_id}: no ROI holds u {u0}, v {v0}")
        k = int(np.flatnonzero(inside)[0])
        du, dv = u0 - o[k, 0], v0 - o[k, 1]
        return self.windows[k, :, dv : dv + height, du : du + width]


@dataclass(frozen=True)
class MeanFrames(FrameSource):
    """The mean of another source's exposures, as one exposure (float).

    Averaging the pixels before centroiding costs one centroid instead of ``n``; its
    noise is that of one exposure taken with ``n`` times the gain (e-/DN) and
    ``sqrt(n)`` times the read noise (e-), which is how callers should describe it.
    """

    camera_id: str
    source: FrameSource

    @property
    def shape(self):
        """``(1, height_px, width_px)``."""
        return (1, *self.source.shape[1:])

    def window(self, u0, v0, width, height):
        """See :meth:`FrameSource.window`: the exposures' mean, ``(1, h, w)`` float."""
        pixels = self.source.window(u0, v0, width, height)
        n = pixels.shape[0]
        if pixels.dtype.kind == "u" and pixels.dtype.itemsize <= 2 and n <= _MAX_EXACT_SUM:
            # Camera pixels: an integer sum, then one division. Equal to the float64
            # mean bit for bit (every partial sum of either is an integer below
            # 2**53) and about twice as fast: no conversion of every pixel to float.
            return (pixels.sum(axis=0, dtype=np.uint32) / n)[None]
        return pixels.mean(axis=0, dtype=np.float64)[None]
