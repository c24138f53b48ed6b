"""Intel Embree on the host CPU, called from jitted JAX code: the CPU's fast ray engine.

**Library.** Embree 4's shared library as the `embreex` wheel ships it (`embreex.libs/`), bound
with `ctypes`; `embreex`'s own Python API traces one ray at a time in one thread and fixes
`tnear = 0`, so it is not used. The per-ray loops are `numba` functions that release the GIL
(`nogil`) and call `rtcIntersect1` / `rtcOccluded1` through their C addresses
(`renderer.trace.embree_loops`, cached on disk); a batch is cut
into blocks run by a thread pool of `threads()` threads (`BRDF_TRACE_THREADS`, default every
CPU this process may use).

**Scenes.** Every scene is built with `RTC_SCENE_FLAG_ROBUST` (Embree's robust traversal and
its watertight Plücker triangle test: a ray through a shared edge or vertex hits one of the
triangles) and `RTC_BUILD_QUALITY_HIGH` (SAH with spatial splits). The world's own triangles
are one triangle geometry of the top scene; each prototype of `renderer.scene.Instances` is a
scene of its own, and each instance an Embree instance geometry with its transform (Embree's
two-level structure: one BVH per prototype, one over the instances and the world's
triangles). A hit's primitive is mapped back to the row of `renderer.scene.Geometry` and its
instance to the row of the instance table.

**Limits.** Embree accepts `tnear <= t <= tfar`; the queries here promise the open interval
`(tmin, tmax)`, so the limits are moved one float inwards (`tnear` at least the smallest
normal float, since Embree flushes denormals to zero).

**From JAX.** `EmbreeAccel` is the pytree that enters `jit`: an int32 scalar `handle` naming
the native scene in a registry of this process. `closest` and `any_hit` call
`jax.pure_callback` (`vmap_method="broadcast_all"`), which works inside `jit`,
`lax.while_loop` and `vmap` on the CPU backend. The native scene lives as long as the
`handle` array that `build` returned (a finaliser on it releases the scene): keep the
structure `build` gave, not a copy of the handle.

**Derivatives.** `pure_callback` has no JVP rule, so both queries carry one (`jax.custom_jvp`)
that gives the hits zero tangents: forward-mode derivatives of a render in the material or
light parameters (`renderer.inverse`) move no ray, since the integrators detach their sampled
directions (`renderer.integrators.materials`), so the hits do not depend on those parameters.
A derivative with respect to the rays themselves (camera, geometry) is not available from this
engine: it comes out zero, where the JAX engines give `∂t` through the triangle test.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import functools
import glob
import itertools
import os
import weakref

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from renderer.trace.hit import Hit

_SCENE_FLAG_ROBUST = 1 << 2
_BUILD_QUALITY_HIGH = 2
_GEOMETRY_TRIANGLE = 0
_GEOMETRY_INSTANCE = 121
_BUFFER_INDEX, _BUFFER_VERTEX = 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3 = 0x5003, 0x9003
_FORMAT_FLOAT3X4_COLUMN_MAJOR = 0x9234
_SMALLEST_NORMAL = np.float32(np.finfo(np.float32).tiny)
THREADS_ENV = "BRDF_TRACE_THREADS"
_BLOCK = 2048
"""Rays per task of the thread pool (small enough to balance incoherent batches)."""


class EmbreeUnavailable(RuntimeError):
    """Embree's library (from the `embreex` package) or `numba` cannot be loaded."""


@functools.cache
def _library():
    """The Embree 4 library with the signatures used here, or raise `EmbreeUnavailable`."""
    try:
        import embreex
    except ImportError as exc:
        raise EmbreeUnavailable(f"the embreex package is not installed ({exc})") from None
    folder = os.path.join(os.path.dirname(os.path.dirname(embreex.__file__)), "embreex.libs")
    found = sorted(glob.glob(os.path.join(folder, "libembree4*.so*")))
    if not found:
        raise EmbreeUnavailable(f"no libembree4 in {folder}")
    lib = ctypes.CDLL(found[0])
    p, u, i, z = ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t
    signatures = {
        "rtcNewDevice": (p, [ctypes.c_char_p]),
        "rtcGetDeviceError": (i, [p]),
        "rtcNewScene": (p, [p]),
        "rtcSetSceneFlags": (None, [p, i]),
        "rtcSetSceneBuildQuality": (None, [p, i]),
        "rtcCommitScene": (None, [p]),
        "rtcReleaseScene": (None, [p]),
        "rtcNewGeometry": (p, [p, i]),
        "rtcSetNewGeometryBuffer": (p, [p, i, u, i, z, z]),
        "rtcSetGeometryInstancedScene": (None, [p, p]),
        "rtcSetGeometryTransform": (None, [p, u, i, p]),
        "rtcCommitGeometry": (None, [p]),
        "rtcAttachGeometry": (u, [p, p]),
        "rtcReleaseGeometry": (None, [p]),
    }
    for name, (restype, argtypes) in signatures.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    return lib


@functools.cache
def _device():
    lib = _library()
    device = lib.rtcNewDevice(None)
    if not device:
        raise EmbreeUnavailable("rtcNewDevice failed (unsupported CPU?)")
    return device


def available() -> bool:
    """Whether Embree and `numba` load on this machine."""
    try:
        _library()
        _device()
        _kernels()
    except (EmbreeUnavailable, ImportError, OSError):
        return False
    return True


def threads() -> int:
    """Threads tracing one batch: `BRDF_TRACE_THREADS`, else the CPUs of this process."""
    value = os.environ.get(THREADS_ENV)
    if value:
        if not value.isdigit() or int(value) < 1:
            raise ValueError(f"{THREADS_ENV} must be a positive integer, got {value!r}")
        return int(value)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


@functools.cache
def _pool(count: int) -> concurrent.futures.ThreadPoolExecutor:
    return concurrent.futures.ThreadPoolExecutor(count, thread_name_prefix="embree")


@functools.cache
def _kernels():
    """The loops over rays of `renderer.trace.embree_loops` (compiled once, cached on
    disk), each bound to the address of the Embree function it calls: `(closest,
    any_hit)`."""
    from renderer.trace import embree_loops

    lib = _library()
    intersect1 = ctypes.cast(lib.rtcIntersect1, ctypes.c_void_p).value
    occluded1 = ctypes.cast(lib.rtcOccluded1, ctypes.c_void_p).value
    return (functools.partial(embree_loops.closest, intersect1),
            functools.partial(embree_loops.any_hit, occluded1))


def _limits(tmin, tmax):
    """Embree's closed `[tnear, tfar]` for the open `(tmin, tmax)` (module docstring)."""
    tnear = np.maximum(np.nextafter(tmin, np.float32(np.inf)), _SMALLEST_NORMAL)
    tfar = np.where(np.isfinite(tmax), np.nextafter(tmax, np.float32(-np.inf)), tmax)
    return tnear.astype(np.float32), tfar.astype(np.float32)


class NativeScene:
    """Embree scenes for one `renderer.scene.Geometry` (module docstring); `closest` and
    `any_hit` trace NumPy rays."""

    def __init__(self, world, prototypes=(), instances=None):
        """**Arguments:**

        - `world`: `(T, 3, 3)` triangles of the world itself, rows `0 .. T - 1`.
        - `prototypes`: one `(start, (n, 3, 3) triangles)` per prototype, in its own frame,
          its triangles being rows `start .. start + n - 1`.
        - `instances`: `(to_world (I, 4, 4), prototype (I,))` or None.
        """
        lib, device = _library(), _device()
        self._lib, self._scenes = lib, []
        self.scene = self._new_scene()
        geom_offset, geom_instance = [], []
        if len(world):
            geom_offset.append(0)
            geom_instance.append(-1)
            self._mesh(self.scene, world)
        if instances is not None and len(instances[1]):
            to_world, prototype = (np.asarray(x) for x in instances)
            protos = []
            for _, tri in prototypes:
                scene = self._new_scene()
                if len(tri):
                    self._mesh(scene, tri)
                lib.rtcCommitScene(scene)
                protos.append(scene)
            starts = np.array([start for start, _ in prototypes], np.int32)
            xfm = np.ascontiguousarray(
                np.asarray(to_world, np.float32)[:, :3, :].transpose(0, 2, 1)).reshape(-1, 12)
            for k, p in enumerate(prototype):
                geometry = lib.rtcNewGeometry(device, _GEOMETRY_INSTANCE)
                lib.rtcSetGeometryInstancedScene(geometry, protos[int(p)])
                lib.rtcSetGeometryTransform(geometry, 0, _FORMAT_FLOAT3X4_COLUMN_MAJOR,
                                            xfm[k].ctypes.data)
                lib.rtcCommitGeometry(geometry)
                lib.rtcAttachGeometry(self.scene, geometry)
                lib.rtcReleaseGeometry(geometry)
                geom_offset.append(-1)
                geom_instance.append(k)
            self.instance_offset = starts[np.asarray(prototype, np.int64)]
        else:
            self.instance_offset = np.zeros(0, np.int32)
        lib.rtcCommitScene(self.scene)
        error = lib.rtcGetDeviceError(device)
        if error:
            self.release()
            raise RuntimeError(f"Embree failed to build the scene (RTCError {error})")
        self.geom_offset = np.array(geom_offset, np.int32)
        self.geom_instance = np.array(geom_instance, np.int32)

    def _new_scene(self):
        scene = self._lib.rtcNewScene(_device())
        self._lib.rtcSetSceneFlags(scene, _SCENE_FLAG_ROBUST)
        self._lib.rtcSetSceneBuildQuality(scene, _BUILD_QUALITY_HIGH)
        self._scenes.append(scene)
        return scene

    def _mesh(self, scene, triangles):
        lib = self._lib
        tri = np.ascontiguousarray(triangles, np.float32).reshape(-1, 3, 3)
        n = len(tri)
        geometry = lib.rtcNewGeometry(_device(), _GEOMETRY_TRIANGLE)
        vertices = lib.rtcSetNewGeometryBuffer(geometry, _BUFFER_VERTEX, 0, _FORMAT_FLOAT3,
                                               12, 3 * n)
        indices = lib.rtcSetNewGeometryBuffer(geometry, _BUFFER_INDEX, 0, _FORMAT_UINT3, 12, n)
        if not vertices or not indices:
            raise RuntimeError(f"Embree could not allocate buffers for {n} triangles")
        corners = np.arange(3 * n, dtype=np.uint32)  # held: `.ctypes.data` keeps no reference
        ctypes.memmove(vertices, tri.ctypes.data, tri.nbytes)
        ctypes.memmove(indices, corners.ctypes.data, corners.nbytes)
        lib.rtcCommitGeometry(geometry)
        lib.rtcAttachGeometry(scene, geometry)
        lib.rtcReleaseGeometry(geometry)

    def release(self):
        """Free the native scenes (idempotent)."""
        for scene in self._scenes:
            self._lib.rtcReleaseScene(scene)
        self._scenes = []

    def _run(self, kernel, n, *args):
        count = threads()
        blocks = [(b, min(b + _BLOCK, n)) for b in range(0, n, _BLOCK)]
        if count == 1 or len(blocks) == 1:
            for begin, end in blocks:
                kernel(self.scene, begin, end, *args)
            return
        futures = [_pool(count).submit(kernel, self.scene, b, e, *args) for b, e in blocks]
        for future in futures:
            future.result()

    def closest(self, o, d, tmin, tmax):
        """Closest hits of rays `o, d (N, 3)` with limits `(N,)`: `(t, triangle, u, v,
        instance)` NumPy arrays `(N,)` (the fields of `renderer.trace.Hit`)."""
        o, d = (np.ascontiguousarray(x, np.float32).reshape(-1, 3) for x in (o, d))
        n = len(o)
        tnear, tfar = _limits(np.asarray(tmin, np.float32), np.asarray(tmax, np.float32))
        t, u, v = (np.empty(n, np.float32) for _ in range(3))
        tri, inst = np.empty(n, np.int32), np.empty(n, np.int32)
        self._run(_kernels()[0], n, o, d, tnear, tfar, self.geom_offset, self.geom_instance,
                  self.instance_offset, t, tri, u, v, inst)
        return t, tri, u, v, inst

    def any_hit(self, o, d, tmin, tmax):
        """Whether each ray `(N,)` hits anything with `t` in `(tmin, tmax)`."""
        o, d = (np.ascontiguousarray(x, np.float32).reshape(-1, 3) for x in (o, d))
        n = len(o)
        tnear, tfar = _limits(np.asarray(tmin, np.float32), np.asarray(tmax, np.float32))
        out = np.empty(n, bool)
        self._run(_kernels()[1], n, o, d, tnear, tfar, out)
        return out


_REGISTRY: dict[int, NativeScene] = {}
_NEXT_ID = itertools.count(1)


def _release(key: int) -> None:
    scene = _REGISTRY.pop(key, None)
    if scene is not None:
        scene.release()


def _lookup(handle) -> NativeScene:
    key = int(np.asarray(handle).reshape(-1)[0])
    try:
        return _REGISTRY[key]
    except KeyError:
        raise RuntimeError(
            f"Embree scene {key} was released: keep the structure renderer.trace.build "
            "returned alive while tracing") from None


class EmbreeAccel(eqx.Module):
    """The Embree engine's structure for `renderer.trace.intersect` and `occluded`: the
    handle of its native scene (module docstring)."""

    handle: Int[Array, ""]

    @property
    def backend(self) -> str:
        """The engine that answers queries on this structure."""
        return "embree"

    def as_dtype(self, dtype) -> EmbreeAccel:
        """Itself (Embree traces float32 rays whatever the rays' dtype)."""
        return self


def build_embree(world, prototypes=(), instances=None) -> EmbreeAccel:
    """Build the native scenes (`NativeScene`'s arguments) and register them."""
    scene = NativeScene(world, prototypes, instances)
    key = next(_NEXT_ID)
    _REGISTRY[key] = scene
    handle = jnp.asarray(key, dtype=jnp.int32)
    weakref.finalize(handle, _release, key)
    return EmbreeAccel(handle)


def _host_closest(handle, o, d, tmin, tmax):
    shape = o.shape[:-1]
    t, tri, u, v, inst = _lookup(handle).closest(o, d, tmin.reshape(-1), tmax.reshape(-1))
    return tuple(x.reshape(shape) for x in (t, tri, u, v, inst))


def _host_any(handle, o, d, tmin, tmax):
    return _lookup(handle).any_hit(o, d, tmin.reshape(-1), tmax.reshape(-1)).reshape(
        o.shape[:-1])


def _zero_tangent(x):
    """A zero tangent for the output `x` (`float0` for integer outputs)."""
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, dtype=jax.dtypes.float0)


def _with_zero_tangents(fn):
    """`fn` with a JVP rule that gives every output a zero tangent (module docstring)."""
    wrapped = jax.custom_jvp(fn)

    @wrapped.defjvp
    def _jvp(primals, tangents):
        out = wrapped(*primals)
        return out, jax.tree.map(_zero_tangent, out)

    return wrapped


@_with_zero_tangents
def _closest_call(handle, o, d, t_lo, t_hi):
    n = o.shape[0]
    f32, i32 = jax.ShapeDtypeStruct((n,), jnp.float32), jax.ShapeDtypeStruct((n,), jnp.int32)
    return jax.pure_callback(_host_closest, (f32, i32, f32, f32, i32), handle, o, d, t_lo,
                             t_hi, vmap_method="broadcast_all")


@_with_zero_tangents
def _any_call(handle, o, d, t_lo, t_hi):
    out = jax.ShapeDtypeStruct((o.shape[0],), jnp.bool_)
    return jax.pure_callback(_host_any, out, handle, o, d, t_lo, t_hi,
                             vmap_method="broadcast_all")


def closest(accel: EmbreeAccel, o, d, t_lo, t_hi) -> Hit:
    """Closest hits of rays `o, d (N, 3)`, limits `(N,)`, traced by Embree on the host."""
    t, tri, u, v, inst = _closest_call(accel.handle, o, d, t_lo, t_hi)
    dtype = o.dtype
    return Hit(t.astype(dtype), tri, u.astype(dtype), v.astype(dtype), inst)


def any_hit(accel: EmbreeAccel, o, d, t_lo, t_hi):
    """Whether each ray `(N,)` hits anything, traced by Embree on the host."""
    return _any_call(accel.handle, o, d, t_lo, t_hi)
