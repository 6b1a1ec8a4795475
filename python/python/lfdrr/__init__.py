"""lfdrr: fast, accurate digitally reconstructed radiographs (DRRs) from light fields.

Conventions (the same as the ``lfdrr`` CLI; DESIGN §2):

* CT coordinates are DICOM patient coordinates, LPS millimetres. A ``Volume`` built with
  ``Volume.from_numpy(hu, spacing_mm, origin_mm, direction, order)`` places voxel ``(i, j, k)``
  at ``origin_mm + direction @ (spacing_mm * (i, j, k))``; ``origin_mm`` is the centre of voxel
  (0, 0, 0) and the columns of ``direction`` are the LPS unit vectors of the voxel axes i, j, k
  (ITK's convention). ``order="zyx"`` reads ``hu[k, j, i]`` (SimpleITK's ``GetArrayFromImage``),
  ``order="xyz"`` reads ``hu[i, j, k]`` (nibabel). nibabel's affines are RAS: flip the signs of
  their first two rows to get LPS (see ``examples/python/render_ct.py``).
* The beam frame is IEC 61217: origin at the isocenter, ``z`` toward the source, ``x`` to the
  image's right, ``y`` up. At gantry 0 with a head-first-supine patient the source is anterior.
* A pose is ``(rx, ry, rz, tx, ty, tz)``: degrees about the beam axes (x first, then y, then z)
  and millimetres along them, the patient's motion in the beam frame (the CLI's ``--pose``).
* Images are float32 ``[n, rows, cols]``, row 0 at the top of the detector, the quantity asked
  for: ``"line-integral"`` (``mu_water * WEPL``, default), ``"wepl"`` (mm) or ``"intensity"``
  (``exp(-mu_water * WEPL)``), ``mu_water`` in 1/mm.
* One GPU device per process, created on first use and shared by every object (``adapter()``
  names it). Renders, bakes and registrations release the GIL.

Errors: ``OutOfSpaceError`` (a pose a light field does not cover; a ``ValueError``),
``FormatError`` (a file that cannot be read; a ``ValueError``), ``GpuError`` (no adapter; a
``RuntimeError``), ``FileNotFoundError``/``OSError``, ``ValueError`` for bad arguments.
"""

from ._lfdrr import (  # noqa: F401
    FormatError,
    Geometry,
    GpuError,
    LightField,
    OutOfSpaceError,
    Volume,
    __build_profile__,
    __version__,
    adapter,
    attenuation_table,
    bake,
    checkerboard,
    finish_bake,
    mass_attenuation,
    read_ct,
    register,
    render,
    simulate_radiograph,
    simulate_xray,
)
from . import cameras  # noqa: F401  (lfdrr.cameras: pinhole cameras of nanodrr and others)
from . import experiments  # noqa: F401  (lfdrr.experiments: the reports' experiments)

__all__ = [
    "FormatError",
    "Geometry",
    "GpuError",
    "LightField",
    "OutOfSpaceError",
    "Volume",
    "__build_profile__",
    "__version__",
    "adapter",
    "attenuation_table",
    "bake",
    "checkerboard",
    "finish_bake",
    "mass_attenuation",
    "read_ct",
    "register",
    "render",
    "simulate_radiograph",
    "simulate_xray",
]
