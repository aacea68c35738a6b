"""The paper's five embodied depth stages (§3, Fig. 2 c-i) in one call.

surface         plane depth wherever the pixel ray meets the ground plane;
road            surface on road pixels;
ground          surface on flat-ground pixels (road, sidewalk, parking, terrain ...);
extended_ground ground plus upright objects at the depth of their ground contact;
scene           every remaining hole filled, sky set to a far value: dense, finite.

Arrays are NumPy float32 metres with 0 = invalid (except ``scene``, which has no invalid
pixel). Everything is batched: labels [H, W] or [B, H, W].
"""

from __future__ import annotations

import collections
import collections.abc
import concurrent.futures
import dataclasses
import functools
import os
import threading

import jax
import numpy as np

from ed_jax.embodied.fill import (
    FILL_METHODS,
    compose_scene,
    fill_and_compose_scene,
    fill_holes,
    pyramid_estimate,
)
from ed_jax.embodied.ground_extension import extend_frame, segments_from
from ed_jax.embodied.label_sets import (
    GROUND_BIT,
    ROAD_BIT,
    SKY_BIT,
    VERTICAL_BIT,
    LabelGroups,
    group_codes,
)
from ed_jax.errors import InputError
from ed_jax.geometry import plane_depth
from ed_jax.geometry.validation import check_intrinsics

STAGES = ("surface", "road", "ground", "extended_ground", "scene")
DEFAULT_GROUPS = LabelGroups()


@dataclasses.dataclass(frozen=True, eq=False)  # arrays have no single truth value
class EmbodiedStages:
    """Every stage of the embodied depth of one frame or a batch.

    ``extended_ground``, ``scene`` and ``codes`` are views of one buffer (see
    ``_output_block``: one allocation is several times cheaper than separate arrays);
    keeping one keeps the buffer (~4 MiB a KITTI frame) alive, so copy what you store for
    long, e.g. ``np.array(stages.scene)``. ``surface`` is a read-only array shared by every
    call with the same camera. ``road``, ``ground`` and the masks are computed on first
    access (most callers only want the scene).

    Attributes:
        surface, road, ground, extended_ground, scene: float32 [H, W] or [B, H, W] metres,
            0 = invalid (``scene`` is > 0 everywhere).
        masks: stage name -> bool array of the pixels where that stage has a value.
        label_masks: "road", "ground", "sky", "vertical" -> bool masks of the label groups
            (the paper's Fig. 2 d and f).
        codes: uint8 label-group bit codes per pixel (ROAD_BIT | GROUND_BIT | SKY_BIT |
            VERTICAL_BIT).
    """

    surface: np.ndarray
    extended_ground: np.ndarray
    scene: np.ndarray
    codes: np.ndarray

    @functools.cached_property
    def road(self) -> np.ndarray:
        return _masked(self.surface, self.codes, ROAD_BIT)

    @functools.cached_property
    def ground(self) -> np.ndarray:
        return _masked(self.surface, self.codes, GROUND_BIT)

    @functools.cached_property
    def masks(self) -> collections.abc.Mapping[str, np.ndarray]:
        return LazyMasks(
            {name: functools.partial(lambda n: self.stage(n) > 0, name) for name in STAGES}
        )

    @functools.cached_property
    def label_masks(self) -> collections.abc.Mapping[str, np.ndarray]:
        bits = {"road": ROAD_BIT, "ground": GROUND_BIT, "sky": SKY_BIT, "vertical": VERTICAL_BIT}
        return LazyMasks(
            {name: functools.partial(_bit_mask, self.codes, bit) for name, bit in bits.items()}
        )

    def stage(self, name: str) -> np.ndarray:
        """The depth map of stage ``name`` (one of :data:`STAGES`)."""
        if name not in STAGES:
            raise InputError(f"stage must be one of {STAGES}, got {name!r}")
        return getattr(self, name)


def _masked(surface: np.ndarray, codes: np.ndarray, bit: int) -> np.ndarray:
    """float32 surface depth where ``codes`` has ``bit``, 0 elsewhere."""
    return np.where(codes & bit, surface, np.float32(0))


@functools.partial(jax.jit, static_argnames=("height", "width", "max_depth"))
def _batched_plane_depth(K, normal, offset, *, height, width, max_depth):
    return jax.vmap(lambda k, n, h: plane_depth(k, n, h, height, width, max_depth=max_depth)[0])(
        K, normal, offset
    )


# A fixed camera sees the same surface depth every frame: keep the last few so a stream of
# frames pays for the ray-plane intersection once (the paper's real-time setting).
_SURFACE_CACHE: collections.OrderedDict = collections.OrderedDict()
_SURFACE_CACHE_SIZE = 8


def surface_depth(
    K, plane_normal, plane_offset, height: int, width: int, *, max_depth: float = 80.0
) -> np.ndarray:
    """Plane z-depth [B, H, W] float32 for batched K [B, 3, 3], normal [B, 3], offset [B].

    Results are cached by value of (K, plane, size, max_depth) and returned read-only.
    """
    K = np.asarray(K, np.float32)
    normal = np.asarray(plane_normal, np.float32)
    offset = np.asarray(plane_offset, np.float32)
    key = (K.tobytes(), normal.tobytes(), offset.tobytes(), height, width, float(max_depth))
    cached = _SURFACE_CACHE.get(key)
    if cached is None:
        cached = np.asarray(
            _batched_plane_depth(
                K, normal, offset, height=height, width=width, max_depth=float(max_depth)
            )
        )
        cached.flags.writeable = False
        _SURFACE_CACHE[key] = cached
        while len(_SURFACE_CACHE) > _SURFACE_CACHE_SIZE:
            _SURFACE_CACHE.popitem(last=False)
    else:
        _SURFACE_CACHE.move_to_end(key)
    return cached


@functools.lru_cache(maxsize=4)
def _executor(workers: int) -> concurrent.futures.ThreadPoolExecutor:
    return concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="embodied")


@functools.cache
def _cores() -> int:
    return os.cpu_count() or 1  # ~70 us a call on these VMs: a twentieth of the pipeline


@functools.lru_cache(maxsize=16)
def _codes_table(groups: LabelGroups) -> np.ndarray:
    """``group_codes(groups)``, built once per label grouping (the kernels only read it)."""
    return group_codes(groups)


def _output_block(batch: int, height: int, width: int):
    """Views into one fresh buffer: extended, scene (float32 [B, H, W]) and codes (uint8).

    One allocation instead of three: fresh arrays cost a page fault per 4 KiB on first
    write, which on this VM took as long as the stages themselves.
    """
    shape = (batch, height, width)
    pixels = batch * height * width
    buffer = np.empty(9 * pixels, np.uint8)
    floats = buffer[: 8 * pixels].view(np.float32).reshape(2, *shape)
    return floats[0], floats[1], buffer[8 * pixels :].reshape(shape)


_SCRATCH = threading.local()


def _scratch(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-thread reusable bool [H, W] masks (vertical, holes) for one frame at a time."""
    masks = getattr(_SCRATCH, "masks", None)
    if masks is None or masks[0].shape != (height, width):
        masks = _SCRATCH.masks = (np.empty((height, width), bool), np.empty((height, width), bool))
    return masks


def _batch_camera(K, plane_normal, plane_offset, batch: int):
    K = np.asarray(K, np.float64)
    normal = np.asarray(plane_normal, np.float64)
    offset = np.asarray(plane_offset, np.float64)
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (batch, 3, 3))
    if normal.shape == (3,):
        normal = np.broadcast_to(normal, (batch, 3))
    if offset.ndim == 0:
        offset = np.broadcast_to(offset, (batch,))
    if K.shape != (batch, 3, 3):
        raise InputError(f"K must have shape [3, 3] or [{batch}, 3, 3], got {K.shape}")
    if normal.shape != (batch, 3):
        raise InputError(f"plane_normal must have shape [3] or [{batch}, 3], got {normal.shape}")
    if offset.shape != (batch,):
        raise InputError(f"plane_offset must be a scalar or [{batch}], got {offset.shape}")
    check_intrinsics(K)
    # NumPy versions of geometry.validate_plane's checks: its eager jnp ops cost ~0.3 ms a
    # frame, a tenth of the whole pipeline.
    if not (np.isfinite(normal).all() and np.isfinite(offset).all()):
        raise InputError(
            f"plane must be finite, got normal {normal.tolist()}, offset {offset.tolist()}"
        )
    norms = np.linalg.norm(normal, axis=-1)
    if np.any(norms < 1e-9):
        raise InputError(f"plane_normal must be non-zero, got {normal.tolist()}")
    normal, offset = normal / norms[:, None], offset / norms
    if not np.all(offset > 0):
        raise InputError(f"plane_offset (camera height) must be > 0, got {offset.tolist()}")
    return K, normal, offset


def embodied_depth_stages(
    K,
    plane_normal,
    plane_offset,
    labels,
    *,
    instances=None,
    max_depth: float = 80.0,
    fill: str = "fast",
    sky_depth: float | None = None,
    groups: LabelGroups = DEFAULT_GROUPS,
    fill_radius: float = 5.0,
) -> EmbodiedStages:
    """Computes all five embodied depth stages.

    Args:
        K: [3, 3] or [B, 3, 3] intrinsics of the labelled image, pixels.
        plane_normal: [3] or [B, 3] unit ground normal in the camera frame (towards the ground).
        plane_offset: scalar or [B] camera height above the plane, metres (> 0).
        labels: uint8 [H, W] or [B, H, W] Cityscapes label ids.
        instances: optional int [H, W] / [B, H, W] instance ids (0 = none), separating objects
            of one class in the extended-ground stage.
        max_depth: plane depths beyond this are invalid, metres.
        fill: "fast" (push-pull pyramid) or "telea" (the paper's cv2 inpainting) for the scene.
        sky_depth: depth given to sky pixels in the scene stage; None = ``max_depth``.
        groups: which label ids form road, flat ground, sky and upright objects.
        fill_radius: Telea neighbourhood radius, pixels.

    Returns:
        EmbodiedStages with arrays of the shape of ``labels``.
    """
    labels = np.asarray(labels)
    if labels.ndim not in (2, 3):
        raise InputError(f"labels must have shape [H, W] or [B, H, W], got {labels.shape}")
    if labels.dtype != np.uint8:
        if not np.issubdtype(labels.dtype, np.integer):
            raise InputError(f"labels must be integer label ids, got dtype {labels.dtype}")
        if labels.size and (labels.min() < 0 or labels.max() > 255):
            raise InputError(
                f"labels must be label ids in 0..255, got [{labels.min()}, {labels.max()}]"
            )
        labels = labels.astype(np.uint8)
    if not max_depth > 0:
        raise InputError(f"max_depth must be > 0, got {max_depth}")
    if fill not in FILL_METHODS:
        raise InputError(f"fill must be one of {FILL_METHODS}, got {fill!r}")
    sky_depth = float(max_depth if sky_depth is None else sky_depth)
    if not (np.isfinite(sky_depth) and sky_depth > 0):
        raise InputError(f"sky_depth must be finite and > 0, got {sky_depth}")
    single = labels.ndim == 2
    # C order: the kernels are compiled for contiguous maps (a strided crop would compile anew).
    batch_labels = np.ascontiguousarray(labels[None] if single else labels)
    batch, height, width = batch_labels.shape
    if instances is not None:
        instances = np.asarray(instances)
        if instances.shape != labels.shape:
            raise InputError(
                f"instances must have the shape of labels {labels.shape}, got {instances.shape}"
            )
        instances = instances[None] if single else instances
    K, normal, offset = _batch_camera(K, plane_normal, plane_offset, batch)

    surface = surface_depth(K, normal, offset, height, width, max_depth=max_depth)
    table = _codes_table(groups)
    extended, scene, codes = _output_block(batch, height, width)
    max_d, sky_d = np.float32(max_depth), np.float32(sky_depth)

    def one_frame(b: int) -> None:
        vertical, holes = _scratch(height, width)
        segments = segments_from(batch_labels[b], None if instances is None else instances[b])
        extend_frame(
            batch_labels[b],
            table,
            surface[b],
            np.ascontiguousarray(segments),
            codes[b],
            vertical,
            extended[b],
        )
        if fill == "fast" and height * width > 1:  # a 1-pixel image has no pyramid
            coarse = pyramid_estimate(extended[b], None)
            fill_and_compose_scene(coarse, extended[b], codes[b], max_d, sky_d, scene[b])
        else:
            np.less_equal(extended[b], 0, out=holes)
            filled = fill_holes(extended[b], holes, method=fill, radius=fill_radius)
            compose_scene(filled, codes[b], max_d, sky_d, scene[b])

    workers = min(batch, _cores()) if batch > 1 else 1
    if workers > 1:
        # Frames are independent and every kernel releases the GIL (numba nogil, cv2), so a
        # batch uses all cores; the pyramid buffers are per thread.
        list(_executor(workers).map(one_frame, range(batch)))
    else:
        for b in range(batch):
            one_frame(b)

    def unbatch(x):
        return x[0] if single else x

    return EmbodiedStages(
        surface=unbatch(surface),
        extended_ground=unbatch(extended),
        scene=unbatch(scene),
        codes=unbatch(codes),
    )


def _bit_mask(codes: np.ndarray, bit: int) -> np.ndarray:
    return (codes & bit).astype(bool)


class LazyMasks(collections.abc.Mapping):
    """A read-only dict of boolean masks computed on first access.

    Most callers read one or two masks; building all nine would cost about as much as the
    extended-ground stage itself.
    """

    def __init__(self, makers: dict):
        self._makers = dict(makers)
        self._values: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._values:
            self._values[name] = self._makers[name]()
        return self._values[name]

    def __iter__(self):
        return iter(self._makers)

    def __len__(self) -> int:
        return len(self._makers)

    def __repr__(self) -> str:
        return f"LazyMasks({list(self._makers)})"
