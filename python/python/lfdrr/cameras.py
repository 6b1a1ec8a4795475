"""Pinhole cameras as the neighbouring packages hold them (nanodrr, and computer vision at
large): an intrinsic matrix in pixels and a camera-to-world placement, as an lfdrr
``Geometry`` and pose, and back.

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
