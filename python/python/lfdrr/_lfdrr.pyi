"""Type stubs of lfdrr's extension module (frames and units: see ``lfdrr.__doc__``).

Every docstring here is the extension's own (``help()`` shows the same text), and every
signature matches the module at run time (both checked by ``python/tests/test_stubs.py``).
"""

import os
import pathlib
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple, Union, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "OutOfSpaceError",
    "FormatError",
    "GpuError",
    "Volume",
    "Geometry",
    "LightField",
    "adapter",
    "read_ct",
    "render",
    "mass_attenuation",
    "attenuation_table",
    "bake",
    "finish_bake",
    "register",
    "simulate_radiograph",
    "simulate_xray",
    "checkerboard",
    "run_experiment",
    "__version__",
    "__build_profile__",
]

__version__: str
# "release" or "debug": how the extension was compiled (benchmarks need "release").
__build_profile__: str

PathLike = Union[str, "os.PathLike[str]"]
# Type aliases (stubtest's allowlist names them: they exist for type checkers only).
# One pose (rx, ry, rz deg, tx, ty, tz mm) or n of them: [6] or [n, 6], any real dtype.
Poses = npt.ArrayLike
# One number (both axes) or a pair (x, y).
Pair = Union[float, Tuple[float, float], npt.ArrayLike]
Order = Literal["zyx", "xyz"]
Quantity = Literal["line-integral", "wepl", "intensity"]
# An HU calibration: a built-in name ("water", "bilinear"), a CSV path, or [n, 2] points.
HuTable = Union[str, "os.PathLike[str]", npt.ArrayLike]
# A bone-fraction curve: "default", a CSV path, or [n, 2] (hu, fraction) points.
BoneFraction = Union[str, "os.PathLike[str]", npt.ArrayLike]
# A tube spectrum: a built-in name ("70kvp", "120kvp"), a CSV path, or [n, 2] (keV, fluence).
Spectrum = Union[str, "os.PathLike[str]", npt.ArrayLike]
DetectorResponse = Literal["energy-integrating", "photon-counting"]
Material = Literal["water", "bone"]
# What a render returns: a numpy array, or a CPU torch tensor sharing its memory.
ArrayKind = Literal["numpy", "torch"]

class OutOfSpaceError(ValueError):
    """A pose or detector outside a light field's projection space; the message names the bound."""

class FormatError(ValueError):
    """A file that exists but cannot be read as what it claims to be (truncated, bad header...)."""

class GpuError(RuntimeError):
    """No usable GPU adapter (install Mesa lavapipe), or the device refused a request."""

def adapter() -> str:
    """The GPU adapter of this process (name, type, backend, driver); creates the device."""

@final
class Volume:
    """A CT: Hounsfield units on a regular grid placed in DICOM LPS millimetres.

    Build one with ``read_ct``, ``Volume.from_nibabel``, ``Volume.from_sitk``,
    ``Volume.from_itk``, ``Volume.from_numpy`` or ``Volume.phantom``.
    """

    @staticmethod
    def from_numpy(
        hu: npt.ArrayLike,
        spacing_mm: Tuple[float, float, float],
        origin_mm: Optional[Tuple[float, float, float]] = None,
        direction: Optional[npt.ArrayLike] = None,
        order: Order = "zyx",
    ) -> "Volume":
        """A volume of ``hu`` (3-D, any integer or float dtype, converted to float32).

        ``order="zyx"``: ``hu[k, j, i]`` (SimpleITK's ``GetArrayFromImage``); ``"xyz"``:
        ``hu[i, j, k]`` (nibabel). ``spacing_mm``: along i, j, k. ``origin_mm``: LPS mm of the
        centre of voxel (0, 0, 0), the LPS origin if None. ``direction``: 3x3, its columns the
        LPS unit vectors of the axes i, j, k (ITK: ``np.array(img.GetDirection()).reshape(3, 3)``);
        identity if None. Warns (``UserWarning``) when the volume's extents look like a
        patient's only in the other ``order``. Raises ``ValueError`` naming a bad shape, dtype,
        order, NaN or non-orthonormal direction.
        """
    @staticmethod
    def from_nibabel(img: Any) -> "Volume":
        """A volume of a nibabel image (``nibabel.load(path)``, any ``SpatialImage``): its scaled
        data read as ``hu[i, j, k]`` and its RAS affine turned to LPS, so the DRR is the one of
        ``read_ct(path)``. Raises ``ValueError`` for a sheared affine or a non-3-D image."""
    @staticmethod
    def from_sitk(image: Any) -> "Volume":
        """A volume of a SimpleITK image (``SimpleITK.ReadImage(path)``): its array, spacing,
        origin and direction (already LPS). Raises ``ValueError`` for a non-3-D or vector image."""
    @staticmethod
    def from_itk(image: Any) -> "Volume":
        """A volume of an ITK image (``itk.imread(path)``): its array, spacing, origin and
        direction (already LPS). Raises ``ValueError`` for a non-3-D or vector image."""
    @staticmethod
    def phantom(voxel_mm: float = 4.0) -> "Volume":
        """The built-in thorax phantom of ``lfdrr demo``, voxelized at ``voxel_mm`` (>= 0.5):
        320 x 224 x 256 mm centred on the LPS origin."""
    def to_numpy(self, order: Order = "zyx") -> npt.NDArray[np.float32]:
        """A float32 copy of the HU: ``[nz, ny, nx]`` for "zyx", ``[nx, ny, nz]`` for "xyz"."""
    @property
    def shape(self) -> Tuple[int, int, int]:
        """Voxels along i, j, k: ``(nx, ny, nz)`` (ITK's ``GetSize``; ``to_numpy()`` is
        ``[nz, ny, nx]``)."""
    @property
    def spacing_mm(self) -> Tuple[float, float, float]:
        """Voxel spacing along i, j, k, mm."""
    @property
    def origin_mm(self) -> Tuple[float, float, float]:
        """LPS mm of the centre of voxel (0, 0, 0)."""
    @property
    def direction(self) -> npt.NDArray[np.float64]:
        """3x3 float64: its columns are the LPS unit vectors of the voxel axes i, j, k."""
    @property
    def center_mm(self) -> Tuple[float, float, float]:
        """LPS mm of the centre of the voxel box (the default isocenter)."""
    @property
    def source(self) -> Optional[pathlib.Path]:
        """The file it was read from, if any."""
    def with_hu_table(self, hu_table: HuTable) -> "Volume":
        """This CT under another HU calibration (the voxels and geometry shared): ``hu_table`` a
        built-in table's name ("water": (1 + HU/1000)+, the default; "bilinear":
        water-equivalent up to 0 HU, 0.6 times as steep above, clamped at 3071 HU), the path of a
        CSV of ``hu,density_g_cm3`` rows, or an ``[n, 2]`` array of (hu, density) points
        (piecewise linear, clamped at its ends). A light field records it and refuses a CT
        under another."""
    @property
    def hu_table(self) -> str:
        """The HU calibration's name: "water", "bilinear" or the table's file."""
    def with_bone_fraction(self, bone_fraction: BoneFraction) -> "Volume":
        """This CT with another split of its density into water and bone, for DRRs at an
        ``energy_kev`` or of a ``spectrum``: ``bone_fraction`` "default" (0 up to 100 HU, rising
        linearly to 1 at 1000 HU), the path of a CSV of ``hu,bone_fraction`` rows, or an
        ``[n, 2]`` array of (hu, fraction) points (piecewise linear, clamped at its ends)."""
    @property
    def bone_fraction(self) -> str:
        """The bone-fraction curve's name: "default", the table's file, or "an array"."""
    def content_hash(self) -> str:
        """The content hash a light field baked from this CT records."""

def read_ct(path: PathLike, hu_table: Optional[HuTable] = None) -> Volume:
    """Reads a CT: NIfTI (.nii, .nii.gz), MetaImage (.mha, .mhd) or a DICOM series directory,
    under the HU calibration ``hu_table`` (as ``Volume.with_hu_table``; None: "water").

    Raises ``FileNotFoundError``, or ``FormatError`` naming the file and the problem.
    """

@final
class Geometry:
    """The imaging geometry, as the CLI's flags (IEC 61217 beam frame, mm and degrees).

    ``None`` means the default: for a CT, SAD 1000 mm, gantry 0 deg and the volume's centre;
    for a light field, the field's own source distance, gantry and isocenter (giving any of the
    three asks for another geometry, whose poses the field must still cover). ``pixels``:
    ``(cols, rows)`` or one number (default 512); ``field_mm``: the detector's field at the
    isocenter plane ``(x, y)`` or one number (default 200 mm), ignored when ``pitch_mm`` (pixel
    pitch at the detector) is given; ``principal_offset_mm``: the principal point off the
    detector centre, along the image's right and up axes (default none). Checked as the CLI
    checks its flags (``ValueError``). Read-only once made.
    """

    def __new__(
        cls,
        sad_mm: Optional[float] = None,
        sid_mm: float = 1600.0,
        pixels: Optional[Union[int, Tuple[int, int]]] = None,
        field_mm: Optional[Pair] = None,
        pitch_mm: Optional[Pair] = None,
        principal_offset_mm: Optional[Tuple[float, float]] = None,
        gantry_deg: Optional[float] = None,
        isocenter_mm: Optional[Tuple[float, float, float]] = None,
    ) -> "Geometry": ...
    @staticmethod
    def from_plan(
        plan: PathLike,
        beam: Union[int, str],
        ct: Optional[PathLike] = None,
        sid_mm: float = 1600.0,
        pixels: Optional[Union[int, Tuple[int, int]]] = None,
        field_mm: Optional[Pair] = None,
        pitch_mm: Optional[Pair] = None,
        principal_offset_mm: Optional[Tuple[float, float]] = None,
    ) -> "Geometry":
        """The geometry of ``beam`` (BeamNumber or BeamName) of the DICOM RT Plan ``plan``: its
        SAD, gantry angle and isocenter (first control point), with the detector given here.
        With ``ct`` (a DICOM series directory) the plan's FrameOfReferenceUID must be the CT's;
        couch or table-top rotations and patient positions other than HFS raise ``ValueError``
        naming the attribute (as ``lfdrr render --plan --beam``). A light field rendered with it
        must have been baked in the beam's frame."""
    @staticmethod
    def from_camera(
        lps_from_camera: npt.ArrayLike,
        sdd_mm: float,
        pixels: Union[int, Tuple[int, int]],
        pitch_mm: Pair,
        near_mm: Tuple[float, float, float],
        principal_point_mm: Optional[Tuple[float, float]] = None,
        gantry_deg: float = 0.0,
    ) -> Tuple["Geometry", npt.NDArray[np.float64]]:
        """The geometry and pose (``[6]``) that see a CT as a pinhole camera does, ray for ray: the
        source at the camera's origin, ``+z`` toward the detector (the plane ``z = sdd_mm``),
        ``+x`` along the image's columns and ``+y`` down its rows; ``lps_from_camera`` (4x4)
        places the camera in the CT's LPS millimetres. ``principal_point_mm``: nanodrr's
        ``(x0, y0)``, the principal point's offset from the detector's centre. The isocenter is
        the point of the camera's axis nearest ``near_mm`` (e.g. the CT's ``center_mm``), and the
        beam frame the one of ``gantry_deg``; the camera's placement becomes the pose.
        ``lfdrr.cameras`` converts intrinsic matrices and RAS placements (nanodrr, DiffDRR)."""
    def to_camera(self, pose: Optional[Poses] = None) -> Dict[str, Any]:
        """The pinhole camera of this geometry with the patient moved by ``pose`` (default none):
        a dict of ``lps_from_camera`` (4x4 float64), ``sdd_mm``, ``pixels`` ``(cols, rows)``,
        ``pitch_mm`` and ``principal_point_mm``, as ``from_camera`` takes them. Needs the
        isocenter (``isocenter_mm``, or a plan's), since the default one is the CT's centre."""
    @property
    def sad_mm(self) -> Optional[float]:
        """Source-to-isocenter distance, mm (``None``: the default, or the light field's)."""
    @property
    def sid_mm(self) -> float:
        """Source-to-detector distance, mm."""
    @property
    def pixels(self) -> Tuple[int, int]:
        """Detector pixels ``(cols, rows)``."""
    @property
    def field_mm(self) -> Tuple[float, float]:
        """Field covered at the isocenter plane ``(x, y)``, mm."""
    @property
    def pitch_mm(self) -> Optional[Tuple[float, float]]:
        """Pixel pitch at the detector ``(x, y)``, mm, when given (it overrides the field)."""
    @property
    def principal_offset_mm(self) -> Tuple[float, float]:
        """Principal-point offset at the detector ``(x, y)``, mm."""
    @property
    def gantry_deg(self) -> Optional[float]:
        """Gantry angle, degrees (``None``: 0, or the light field's)."""
    @property
    def isocenter_mm(self) -> Optional[Tuple[float, float, float]]:
        """Isocenter, LPS mm (``None``: the volume's centre, or the light field's)."""

def render(
    volume: Union[Volume, PathLike],
    poses: Poses,
    geometry: Optional[Geometry] = None,
    method: Literal["raymarch", "exact"] = "raymarch",
    step_vox: float = 0.5,
    quantity: Quantity = "line-integral",
    mu_water: float = 0.02,
    energy_kev: Optional[float] = None,
    spectrum: Optional[Spectrum] = None,
    detector: Optional[DetectorResponse] = None,
    array: ArrayKind = "numpy",
) -> Any:
    """DRRs of a CT at ``poses``: float32 ``[n, rows, cols]``, row 0 at the top.

    ``method``: "raymarch" (GPU, trilinear, ``step_vox`` voxels) or "exact" (CPU Siddon, the
    reference). ``quantity``: "line-integral" (mu_water * WEPL), "wepl" (mm) or "intensity"
    (exp(-mu_water * WEPL)); ``mu_water`` in 1/mm. Bitwise the DRRs of ``lfdrr render``.
    ``energy_kev`` (1-150) renders a monoenergetic DRR and ``spectrum`` (a built-in name
    "70kvp" / "120kvp", a CSV path of ``energy_kev,fluence`` rows or an ``[n, 2]`` array) a
    polychromatic one, through water and bone (``Volume.with_bone_fraction``), seen by a
    ``detector`` "energy-integrating" (the default) or "photon-counting"; their quantity is
    "line-integral" (-ln(I/I0), beam hardening included) or "intensity" (I/I0).
    ``array``: "numpy" (an ndarray) or "torch" (a CPU ``torch.Tensor`` sharing its memory;
    PyTorch is imported only then). An output too large to allocate raises ``MemoryError``;
    Ctrl-C raises ``KeyboardInterrupt`` within one batch of poses.
    """

def mass_attenuation(material: Material, energy_kev: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Mass attenuation coefficients (cm²/g) of ``material`` ("water" or "bone", ICRU-44
    cortical bone) at ``energy_kev`` (1-150 keV; clamped beyond): the NIST tables (Hubbell &
    Seltzer, SRD 126) lfdrr renders with, interpolated log-log."""

def attenuation_table(material: Material) -> npt.NDArray[np.float64]:
    """The NIST table of ``material`` as lfdrr holds it: ``[n, 2]`` of (energy keV, mu/rho
    cm²/g), 1-150 keV, an absorption edge's energy listed twice (below, then above it)."""

@final
class LightField:
    """A baked light field (the Zarr store of ``lfdrr bake``), resident where it is rendered: on
    the device (GPU renderer) or in host memory (CPU renderer)."""

    @staticmethod
    def open(
        path: PathLike,
        ct: Optional[Union[Volume, PathLike]] = None,
        device: Literal["auto", "gpu", "cpu"] = "auto",
    ) -> "LightField":
        """Opens a field for the renderer ``device`` chooses, as ``lfdrr render --device``:
        "auto" (the native CPU renderer when the GPU adapter is itself a CPU, e.g. lavapipe,
        the GPU renderer otherwise), "gpu" (uploaded, WGSL) or "cpu" (host memory; bitwise the
        GPU renderer's CPU twin). With ``ct``, checks it was baked from that CT (by content hash)
        and keeps the CT for ``fallback="raymarch"`` (ray-marched on the GPU adapter)."""
    def render(
        self,
        poses: Poses,
        geometry: Optional[Geometry] = None,
        quantity: Quantity = "line-integral",
        mu_water: float = 0.02,
        fallback: Literal["refuse", "raymarch", "none"] = "refuse",
        energy_kev: Optional[float] = None,
        spectrum: Optional[Spectrum] = None,
        detector: Optional[DetectorResponse] = None,
        array: ArrayKind = "numpy",
    ) -> Any:
        """DRRs at ``poses``: float32 ``[n, rows, cols]``. A pose outside the projection space
        raises ``OutOfSpaceError`` naming the bound (``fallback="refuse"``, or ``"none"``), or
        with ``fallback="raymarch"`` (opened with ``ct=``) is ray-marched through the CT;
        ``contains(poses)`` says which poses it covers. ``energy_kev``, ``spectrum`` and
        ``detector``: as ``lfdrr.render``'s, for a field baked with ``materials="water,bone"``
        (a field of one material raises ``ValueError``). ``array``: as ``lfdrr.render``'s."""
    def contains(
        self, pose: Poses, geometry: Optional[Geometry] = None
    ) -> Union[bool, npt.NDArray[np.bool_]]:
        """Whether the field covers ``pose`` with ``geometry`` (the field's by default): a bool
        for one pose ([6]), a bool array ``[n]`` for ``[n, 6]`` poses (render
        ``poses[lf.contains(poses)]`` to leave out the ones it does not cover)."""
    @property
    def info(self) -> Dict[str, Any]:
        """What the store records (parameterization, space, frame, CT, bake, the layout's planes
        or steps, sample type), with ``device`` ("gpu" or "cpu": where it renders), ``renderer``,
        ``bytes_on_disk``, ``device_bytes``, ``host_bytes``, ``total_samples``, ``has_ct`` and
        ``error_estimate``: eps1 over random valid rays, a dict of ``eps1_mean_dev_mm``,
        ``eps1_p99_dev_mm`` (floats, mm) and ``rays`` (int); a field of two materials also has
        ``materials`` (its ``channels``, ["total", "bone"], and the ``bone_fraction`` digest)."""
    @property
    def path(self) -> Union[pathlib.Path, str]:
        """The store it was opened from: a path, or the ``s3://bucket/key`` URL as a ``str``
        (pathlib would fold its ``//``)."""
    @property
    def last_render_seconds(self) -> float:
        """Seconds the last ``render`` spent in the library (rendering, and the readback on the
        GPU)."""

def bake(
    ct: Union[Volume, PathLike],
    out: PathLike,
    space: PathLike = "reference",
    budget: Optional[Union[int, str]] = None,
    param: Literal["2pp", "dpp", "dpp-equal-area"] = "2pp",
    sample: Literal["f32", "f16", "u16"] = "f16",
    gantry_deg: float = 0.0,
    isocenter_mm: Optional[Tuple[float, float, float]] = None,
    progress: bool = True,
    mode: Literal["create", "resume", "overwrite"] = "create",
    step_vox: Optional[float] = None,
    overwrite: Optional[bool] = None,
    materials: Literal["water", "water,bone"] = "water",
    shard: Optional[Union[Tuple[int, int], str]] = None,
    block_samples: int = 4194304,
) -> Optional[LightField]:
    """Plans (eps1 under ``budget``: bytes or a size such as "128MiB", default 128 MiB) and bakes
    a light field of ``ct`` into the Zarr store ``out``, as ``lfdrr bake``. ``space``:
    "reference", "quality-test" or a TOML file; ``param``: "2pp", "dpp" or "dpp-equal-area";
    ``sample``: "f32", "f16" or "u16". ``mode``: what to do with a field already at ``out``:
    "create" refuses it (``FormatError``), "resume" keeps it when its settings are these (and
    refuses it otherwise, naming what differs), "overwrite" replaces it; each continues an
    interrupted bake of the same settings. ``overwrite=True`` is the deprecated spelling of
    ``mode="overwrite"``. ``step_vox``: the baker's ray-march step in voxels; ``None`` chooses
    it as ``lfdrr bake --step auto`` does (half the lattice's finest step, 0.5 to 2 voxels). A
    progress bar is drawn on a terminal only; Ctrl-C stops the bake within one block, leaving it
    to resume. ``materials="water,bone"`` also stores the bone part's path lengths (by the
    CT's ``Volume.with_bone_fraction`` curve; twice the samples and the bake time), so that
    ``LightField.render`` takes an ``energy_kev`` or a ``spectrum``. ``block_samples``: rays
    per block (one store chunk, one GPU dispatch). Returns the field opened with ``ct``.

    ``shard=(i, n)`` (or ``"i/n"``, 1-based) bakes only share ``i`` of ``n`` of the blocks into
    ``out`` (``lfdrr bake --shard``): shards of one bake, given the same settings, may run at
    once in any processes or machines sharing ``out``; the first creates the store, a shard of
    other settings is refused naming what differs, a killed one run again resumes. A shard
    returns ``None``; ``finish_bake(out)`` finishes the store once all are done
    (``lfdrr.distributed.bake`` runs the shards on a Dask cluster)."""

def finish_bake(store: PathLike, ct: Optional[Union[Volume, PathLike]] = None) -> LightField:
    """Finishes the sharded bake at ``store`` once every shard is done (``lfdrr bake
    --finish``): every block is decoded and verified, the per-block digests written and
    ``store.partial`` renamed to ``store``, byte-identical to a bake in one process. Raises
    ``FormatError`` naming the blocks while any is missing or damaged (run their shards again:
    each bakes only its blocks still missing). A store already finished is opened and verified.
    Returns the field opened with ``ct``."""

def register(
    xrays: Union[npt.ArrayLike, PathLike, Sequence[Union[npt.ArrayLike, PathLike]]],
    fields: Optional[Union[LightField, Sequence[LightField]]] = None,
    ct: Optional[Union[Volume, PathLike]] = None,
    method: Optional[Literal["lightfield", "raymarch", "exact"]] = None,
    init: Optional[Poses] = None,
    similarity: Literal["ncc", "gc"] = "ncc",
    masks: Optional[Union[npt.ArrayLike, Sequence[Optional[npt.ArrayLike]]]] = None,
    geometry: Optional[Union[Geometry, Sequence[Geometry]]] = None,
    levels: Optional[List[int]] = None,
    max_iters: int = 400,
    tolerance: float = 1e-7,
    initial_step: Optional[Tuple[float, float]] = None,
    fallback: Literal["clamp", "raymarch"] = "clamp",
    xray_quantity: Literal["line-integral", "intensity"] = "line-integral",
    i0: Optional[float] = None,
    gantry2: Optional[float] = None,
    step_vox: float = 0.5,
    max_drrs: Optional[int] = None,
    energy_kev: Optional[float] = None,
    spectrum: Optional[Spectrum] = None,
    detector: Optional[DetectorResponse] = None,
) -> Dict[str, Any]:
    """Registers one or two X-rays, as ``lfdrr register``; returns the dict of its
    ``result.json`` (``pose``: rx, ry, rz deg, tx, ty, tz mm in the first view's beam frame,
    ``similarity``, ``converged``, ``views``, ``levels``, ``method``, ``init``, ``adapter``, ``i0``,
    ``beam``).

    ``xrays``: one X-ray or a list of two, each a 2-D array ``[rows, cols]`` (a list of rows is
    one image) or a file (.npy, .exr, .png, DICOM RT Image / DX / CR, whose tags give the
    detector geometry). ``masks``: one per X-ray (or ``None``), weights or booleans. ``fields``: one ``LightField`` per X-ray (then
    ``method`` defaults to "lightfield"); else ``ct`` with ``method`` "raymarch" or "exact" and,
    for two X-rays, the second view's ``gantry2``. ``geometry``: one for all views or one per
    view; by default a detector of the X-ray's shape covering 200 mm. ``similarity``: "ncc" or
    "gc". ``initial_step``: the first simplex step ``(deg, mm)``, default (2, 2). ``fallback``:
    "clamp" (poses leaving the space are clamped onto it) or "raymarch" (fields opened with
    ``ct=``). ``xray_quantity="intensity"`` converts by -ln(I / I0), ``i0`` given or estimated
    from the background. ``max_drrs`` bounds the DRRs the solver renders: a run that spends it
    returns its best pose so far with ``budget_spent: True``. ``energy_kev`` or ``spectrum``
    (and ``detector``) render the DRRs of that beam through water and bone, as ``render``
    does (fields baked with ``materials=("water", "bone")``, or the ``ct``); ``result["beam"]``
    names it. Ctrl-C stops a registration within
    one evaluation (``KeyboardInterrupt``).
    """

def simulate_xray(
    wepl_mm: npt.ArrayLike,
    photons: float,
    gain: float = 1.0,
    offset: float = 0.0,
    mu_water: float = 0.02,
    seed: int = 0,
) -> npt.NDArray[np.float32]:
    """A simulated kV X-ray of WEPL images (mm, any shape): each pixel reads
    ``gain * Poisson(photons * exp(-mu_water * W)) + offset``, drawn from ``seed`` (the same
    seed gives the same image). Returns the detector's reading (an intensity; its I0 is
    ``gain * photons + offset``), float32, the same shape."""

def simulate_radiograph(
    line_integral: npt.ArrayLike,
    pitch_mm: Union[float, Tuple[float, float]],
    photons: float = 1e4,
    noise: bool = True,
    focal_blur_mm: Optional[float] = None,
    detector_blur_mm: Optional[float] = None,
    scatter_to_primary: Optional[float] = None,
    scatter_width_mm: Optional[float] = None,
    flat_field: Optional[float] = None,
    gain: float = 1.0,
    offset: float = 0.0,
    seed: int = 0,
    realistic: bool = False,
) -> npt.NDArray[np.float32]:
    """A realistic kV X-ray of a line-integral DRR ``[rows, cols]`` (``-ln(I/I0)`` of any beam,
    e.g. ``render(..., spectrum="70kvp")``) with pixels of ``pitch_mm`` (one value, or
    ``(across, down)``): the primary ``photons * exp(-line_integral)`` blurred by the focal
    spot (``focal_blur_mm``, Gaussian sigma at the detector), plus scatter (its mean
    ``scatter_to_primary`` times the primary's, the primary low-passed over
    ``scatter_width_mm``), Poisson noise (``noise``), the detector's blur
    (``detector_blur_mm``), a flat field (the gain varying by up to ``flat_field`` over the
    detector), then ``gain * counts + offset``. An effect not given is off (the scatter's
    width 50 mm); with ``realistic=True`` it takes the registration study's setting instead
    (focal 0.11 mm, detector 0.15 mm, scatter 0.5 over 40 mm, flat field 0.05). Returns the
    reading, float32 ``[rows, cols]``; the same seed gives the same image."""

def checkerboard(drr: npt.ArrayLike, xray: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """A checkerboard of a DRR and an X-ray (2-D, the same shape), each standardised to [0, 1]
    over +-2.5 standard deviations, 8 squares across the longer side: ``lfdrr register
    --overlay``'s picture, float32 ``[rows, cols]``."""

def run_experiment(kind: str, options_json: str, command: str, verbose: bool = False) -> str:
    """Runs the experiment ``kind`` (``"registration"`` or ``"view-dependence"``) with the options
    ``options_json`` (a JSON object of the keywords of ``lfdrr.experiments``), ``command`` named
    as the report's maker; progress lines on stderr when ``verbose``. Returns the outcome as
    JSON. Call it through ``lfdrr.experiments``."""
