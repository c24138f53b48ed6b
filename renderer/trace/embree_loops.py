"""The per-ray loops of `renderer.trace.embree`: numba functions that release the GIL and
call Embree's `rtcIntersect1` / `rtcOccluded1` for each ray of a block.

The Embree function's address is the loops' first argument, called through the intrinsic
`call3`, rather than a ctypes object the loop closes over: a loop that holds a ctypes
function pointer cannot be cached, and compiling these loops anew costs about a second at
the start of every process that traces with Embree. As arguments, they are compiled once
and cached on disk like the project's other numba functions.

The ray buffer is Embree 4's `RTCRayHit` (`rtcIntersect1`) or its leading `RTCRay`
(`rtcOccluded1`), 16-byte aligned: 12 ray words (origin, `tnear`, direction, time, `tfar`,
mask, id, flags), 7 hit words (normal, `u`, `v`, `primID`, `geomID`) and `instID[0]`.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

INVALID = 0xFFFFFFFF
"""Embree's `RTC_INVALID_GEOMETRY_ID`."""


@intrinsic
def call3(typingctx, address, a, b, c):
    """Call the C function `void f(void*, void*, void*)` at `address` with `a, b, c`
    (integers, passed as 64-bit words)."""

    def codegen(context, builder, signature, args):
        word = ir.IntType(64)
        function = ir.FunctionType(ir.VoidType(), [word] * 3)
        values = [context.cast(builder, value, kind, types.uint64)
                  for value, kind in zip(args, signature.args, strict=True)]
        builder.call(builder.inttoptr(values[0], function.as_pointer()), values[1:])
        return context.get_dummy_value()

    return types.void(address, a, b, c), codegen


@numba.njit(nogil=True, cache=True)
def ray_buffer():
    """A 16-byte aligned float32 buffer of 32 words (module docstring)."""
    raw = np.empty(40, np.float32)
    start = ((16 - raw.ctypes.data % 16) % 16) // 4
    return raw[start:start + 32]


@numba.njit(nogil=True, cache=True)
def trace(function, scene, buf, o, d, tnear, tfar, i):
    """Write ray `i` into `buf` (hit fields cleared) and call `function(scene, buf, 0)`;
    returns `buf` as uint32 words for the hit fields."""
    words = buf.view(np.uint32)
    buf[0], buf[1], buf[2], buf[3] = o[i, 0], o[i, 1], o[i, 2], tnear[i]
    buf[4], buf[5], buf[6], buf[7] = d[i, 0], d[i, 1], d[i, 2], 0.0
    buf[8] = tfar[i]
    words[9], words[10], words[11] = INVALID, 0, 0
    words[17], words[18], words[19] = INVALID, INVALID, INVALID
    call3(function, scene, buf.ctypes.data, 0)
    return words


@numba.njit(nogil=True, cache=True)
def closest(function, scene, begin, end, o, d, tnear, tfar, geom_offset, geom_instance,
            instance_offset, t_out, tri_out, u_out, v_out, inst_out):
    """Closest hits of rays `begin .. end - 1` through `rtcIntersect1` at `function`:
    distance, the geometry's row, barycentrics and instance (-1 for none; a miss has
    `t = inf`, row -1)."""
    buf = ray_buffer()
    for i in range(begin, end):
        words = trace(function, scene, buf, o, d, tnear, tfar, i)
        geom = words[18]
        if geom == INVALID:
            t_out[i], tri_out[i], inst_out[i], u_out[i], v_out[i] = np.inf, -1, -1, 0, 0
            continue
        top = words[19]
        if top == INVALID:
            tri_out[i] = geom_offset[geom] + np.int32(words[17])
            inst_out[i] = -1
        else:
            instance = geom_instance[top]
            tri_out[i] = instance_offset[instance] + np.int32(words[17])
            inst_out[i] = instance
        t_out[i], u_out[i], v_out[i] = buf[8], buf[15], buf[16]


@numba.njit(nogil=True, cache=True)
def any_hit(function, scene, begin, end, o, d, tnear, tfar, out):
    """Whether anything blocks rays `begin .. end - 1`, through `rtcOccluded1` at
    `function` (Embree sets `tfar` to `-inf` on a hit)."""
    buf = ray_buffer()
    for i in range(begin, end):
        trace(function, scene, buf, o, d, tnear, tfar, i)
        out[i] = buf[8] < 0
