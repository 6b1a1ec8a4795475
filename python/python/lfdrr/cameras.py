"""Pinhole cameras as the neighbouring packages hold them (nanodrr, and computer vision at
large): an intrinsic matrix in pixels and a camera-to-world placement, as an lfdrr
``Geometry`` and pose, and back; and a C-arm's DICOM positioner angles (``from_positioner``,
``to_positioner``, ``from_xa``).

The camera frame is nanodrr's: the source at the origin, ``+z`` toward the detector (the plane
``z = sdd``), ``+x`` along the image's columns and ``+y`` down its rows, pixel ``(u, v)``'s centre
at ``K^-1 (u + 0.5, v + 0.5, 1) * sdd``. Its world is RAS millimetres (nibabel and TorchIO's,
so nanodrr's) unless ``world="LPS"`` (DICOM's, ITK's and lfdrr's). ``near_mm`` is a point of
interest in that world (the CT's centre): the isocenter is the point of the camera's axis
nearest it. Tested against nanodrr's own DRRs of the same CT (``python/tests/test_cameras.py``).

    import lfdrr, torch
    K = torch.linalg.inv(drr.k_inv[0]).numpy()          # a nanodrr DRR module
    geometry, pose = lfdrr.cameras.from_pinhole(K, drr.sdd.item(), drr.width, drr.height,
                                                rt_inv[0].numpy(), near_mm=subject.isocenter.numpy())
    image = lfdrr.render(ct, pose, geometry)[0]         # nanodrr's image, as lfdrr renders it
"""

from typing import Any, Dict, Tuple

import numpy as np

from ._lfdrr import Geometry

_FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])  # RAS <-> LPS (its own inverse)


def _world(world: str) -> np.ndarray:
    if world == "RAS":
        return _FLIP
    if world == "LPS":
        return np.eye(4)
    raise ValueError(f'world: `{world}` is not "RAS" or "LPS"')


def _placement(world_from_camera: Any) -> np.ndarray:
    m = np.asarray(world_from_camera, dtype=np.float64)
    if m.shape == (1, 4, 4):
        m = m[0]
    if m.shape != (4, 4):
        raise ValueError(f"world_from_camera: expected a 4x4 matrix, got shape {m.shape}")
    return m


def from_pinhole(
    intrinsic: Any,
    sdd_mm: float,
    width: int,
    height: int,
    world_from_camera: Any,
    near_mm: Any,
    world: str = "RAS",
    gantry_deg: float = 0.0,
) -> Tuple[Geometry, np.ndarray]:
    """The ``Geometry`` and pose ``[6]`` of a pinhole X-ray camera: ``intrinsic`` the 3x3 matrix
    ``K`` in pixels (no skew), ``sdd_mm`` the source-to-detector distance, ``width`` x
    ``height`` pixels, ``world_from_camera`` the camera's 4x4 placement (nanodrr's ``rt_inv``)
    in ``world`` ("RAS" or "LPS") millimetres, ``near_mm`` a point in that world near the
    isocenter (the CT's centre). Raises ``ValueError`` for a skewed or non-pinhole ``K``, a
    placement that is not rigid, or a ``near_mm`` not between the source and the detector."""
    k = np.asarray(intrinsic, dtype=np.float64)
    if k.shape == (1, 3, 3):
        k = k[0]
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise ValueError(f"intrinsic: expected a finite 3x3 matrix, got shape {k.shape}")
    if abs(k[0, 1]) > 1e-9 or abs(k[1, 0]) > 1e-9 or not np.allclose(k[2], [0, 0, 1]):
        raise ValueError(f"intrinsic: not a pinhole matrix without skew: {k.tolist()}")
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    if fx <= 0 or fy <= 0:
        raise ValueError(f"intrinsic: focal lengths {fx}, {fy} px must be > 0")
    pitch = (sdd_mm / fx, sdd_mm / fy)
    principal = ((cx - width / 2.0) * pitch[0], (cy - height / 2.0) * pitch[1])
    flip = _world(world)
    lps_from_camera = flip @ _placement(world_from_camera)
    near = (flip[:3, :3] @ np.asarray(near_mm, dtype=np.float64).reshape(3)).tolist()
    return Geometry.from_camera(
        lps_from_camera, sdd_mm, (width, height), pitch, near, principal, gantry_deg
    )


def to_pinhole(geometry: Geometry, pose: Any = None, world: str = "RAS") -> Dict[str, Any]:
    """The pinhole camera of ``geometry`` with the patient moved by ``pose``: a dict of
    ``intrinsic`` (3x3, pixels), ``sdd_mm``, ``width``, ``height`` and ``world_from_camera``
    (4x4 in ``world`` millimetres), the arguments ``from_pinhole`` takes."""
    c = geometry.to_camera(pose)
    (cols, rows), (px, py), (x0, y0) = c["pixels"], c["pitch_mm"], c["principal_point_mm"]
    sdd = c["sdd_mm"]
    intrinsic = np.array(
        [[sdd / px, 0.0, x0 / px + cols / 2.0], [0.0, sdd / py, y0 / py + rows / 2.0], [0.0, 0.0, 1.0]]
    )
    return dict(
        intrinsic=intrinsic,
        sdd_mm=sdd,
        width=cols,
        height=rows,
        world_from_camera=_world(world) @ c["lps_from_camera"],
    )


# C-arm positioner angles (DICOM PS3.3 C.8.7.5, XA and XRF): the Positioner Primary Angle is
# the detector's direction from the isocenter in the transverse plane, 0 deg at the patient's
# anterior, +90 at the patient's left (LAO) and -90 at the right (RAO); the Positioner
# Secondary Angle tilts it in the sagittal plane, +90 cranial, -90 caudal. The source is
# opposite, DistanceSourceToPatient from the isocenter; the detector DistanceSourceToDetector
# from the source. The image is the one a pinhole camera at the source sees (lfdrr's and
# nanodrr's convention): at 0/0 (source posterior) the patient's head at the top and the
# patient's right on the image's right; its columns stay in the transverse plane at every angle
# (the C turns about the patient's long axis, then angulates about its own horizontal axis:
# the rows tilt). A display that mirrors it (the patient seen from the front) is
# ``np.fliplr`` of it.

# The camera's axes (columns, rows down, beam) at primary = secondary = 0, in LPS.
_POSITIONER_ZERO = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]]).T


def _positioner_axes(primary_deg: float, secondary_deg: float) -> np.ndarray:
    """The camera's axes (3x3, columns: image columns, rows down, source-to-detector) in LPS."""
    a, b = np.radians(primary_deg), np.radians(secondary_deg)
    # The primary angle about the patient's long axis (anterior toward left), after the
    # secondary tilt about the left-right axis (anterior toward head).
    rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(b), np.sin(b)], [0.0, -np.sin(b), np.cos(b)]])
    return rz @ rx @ _POSITIONER_ZERO


def _finite(name: str, value: Any, lo: float, hi: float) -> float:
    v = float(value)
    if not (np.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{name}: {value} must be within [{lo}, {hi}]")
    return v


def from_positioner(
    primary_deg: float,
    secondary_deg: float,
    sid_mm: float,
    sod_mm: float,
    isocenter_mm: Any,
    pixels: Any,
    pitch_mm: Any,
    principal_point_mm: Any = None,
    gantry_deg: float = 0.0,
) -> Tuple[Geometry, np.ndarray]:
    """The ``Geometry`` and pose ``[6]`` of a C-arm at DICOM positioner angles: ``primary_deg``
    (PositionerPrimaryAngle, LAO positive, -180 to 180), ``secondary_deg``
    (PositionerSecondaryAngle, cranial positive, -90 to 90), ``sid_mm``
    (DistanceSourceToDetector), ``sod_mm`` (DistanceSourceToPatient: source to isocenter),
    ``isocenter_mm`` (the CT's LPS point the C-arm turns about), ``pixels`` ``(cols, rows)``
    and ``pitch_mm`` at the detector (ImagerPixelSpacing's column then row spacing). The image is
    seen from the source (the module's notes). Raises ``ValueError`` naming an angle or
    distance out of range."""
    primary = _finite("primary_deg", primary_deg, -180.0, 180.0)
    secondary = _finite("secondary_deg", secondary_deg, -90.0, 90.0)
    sid = _finite("sid_mm", sid_mm, 0.0, 1e5)
    sod = _finite("sod_mm", sod_mm, 0.0, 1e5)
    if not 0.0 < sod < sid:
        raise ValueError(f"sod_mm: {sod_mm} must lie between 0 and sid_mm ({sid_mm})")
    iso = np.asarray(isocenter_mm, dtype=np.float64).reshape(3)
    axes = _positioner_axes(primary, secondary)
    lps_from_camera = np.eye(4)
    lps_from_camera[:3, :3] = axes
    lps_from_camera[:3, 3] = iso - sod * axes[:, 2]
    return Geometry.from_camera(
        lps_from_camera,
        sid,
        pixels,
        pitch_mm,
        tuple(iso),
        principal_point_mm=principal_point_mm,
        gantry_deg=gantry_deg,
    )


def to_positioner(geometry: Geometry, pose: Any = None) -> Dict[str, Any]:
    """The positioner angles of ``geometry`` with the patient moved by ``pose``: a dict of
    ``primary_deg``, ``secondary_deg``, ``sid_mm``, ``sod_mm`` (the geometry's SAD),
    ``isocenter_mm`` (on the beam, ``sod_mm`` from the source), ``pixels``, ``pitch_mm`` and
    ``principal_point_mm``, as ``from_positioner`` takes them. Raises ``ValueError`` when the
    detector is rotated about the beam (positioner angles have no such roll) or the beam is
    vertical in the sagittal plane (secondary +-90: the primary angle is undefined)."""
    c = geometry.to_camera(pose)
    m = np.asarray(c["lps_from_camera"], dtype=np.float64)
    beam = m[:3, 2]
    if abs(beam[2]) > 1.0 - 1e-12:
        raise ValueError("the beam runs along the patient's long axis: no primary angle")
    secondary = float(np.degrees(np.arcsin(np.clip(beam[2], -1.0, 1.0))))
    primary = float(np.degrees(np.arctan2(beam[0], -beam[1])))
    axes = _positioner_axes(primary, secondary)
    cols = axes[:, 0]
    roll = np.degrees(np.arctan2(np.dot(np.cross(cols, m[:3, 0]), beam), np.dot(cols, m[:3, 0])))
    if abs(roll) > 1e-6:
        raise ValueError(
            f"the detector is rotated {roll:.4f} deg about the beam: positioner angles have no "
            "such roll"
        )
    sod = geometry.sad_mm if geometry.sad_mm is not None else 1000.0
    return dict(
        primary_deg=primary,
        secondary_deg=secondary,
        sid_mm=c["sdd_mm"],
        sod_mm=sod,
        isocenter_mm=m[:3, 3] + sod * beam,
        pixels=c["pixels"],
        pitch_mm=c["pitch_mm"],
        principal_point_mm=c["principal_point_mm"],
    )


def from_xa(dataset: Any, isocenter_mm: Any, gantry_deg: float = 0.0) -> Tuple[Geometry, np.ndarray]:
    """``from_positioner`` of a DICOM X-ray (XA, XRF, or any image with the attributes): a
    pydicom ``Dataset`` or a path, read for PositionerPrimaryAngle, PositionerSecondaryAngle,
    DistanceSourceToDetector, DistanceSourceToPatient, ImagerPixelSpacing, Rows and Columns;
    ``isocenter_mm`` is the CT's point the C-arm turned about (DICOM does not record it in the
    CT's frame). Raises ``ValueError`` naming a missing attribute."""
    if not hasattr(dataset, "get"):
        import pydicom

        dataset = pydicom.dcmread(dataset, stop_before_pixels=True)

    def need(keyword: str) -> Any:
        value = dataset.get(keyword)
        if value is None or value == "":
            raise ValueError(f"{keyword}: missing from the DICOM X-ray")
        return value

    spacing = [float(v) for v in need("ImagerPixelSpacing")]
    if len(spacing) != 2:
        raise ValueError(f"ImagerPixelSpacing: {spacing}: expected a row and a column spacing")
    return from_positioner(
        float(need("PositionerPrimaryAngle")),
        float(need("PositionerSecondaryAngle")),
        float(need("DistanceSourceToDetector")),
        float(need("DistanceSourceToPatient")),
        isocenter_mm,
        (int(need("Columns")), int(need("Rows"))),
        (spacing[1], spacing[0]),
        gantry_deg=gantry_deg,
    )
