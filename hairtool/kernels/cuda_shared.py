"""One source for both devices: CUDA device functions compiled from the CPU kernels' own helpers.

The scalar math of the preview (projection and near clipping, ribbon coverage, depth keys, the hash
behind alpha to coverage and jitter, Kajiya-Kay and its shifted highlights, PCF taps, triangle
barycentrics) is written once, as the plain Python functions behind the ``numba.njit`` helpers of
:mod:`hairtool.kernels.raster_hair`, :mod:`hairtool.kernels.shade` and :mod:`hairtool.kernels.shadow`.
:func:`device` compiles the *same* function object's code for the GPU with
``numba.cuda.jit(device=True)``: a helper that calls other njit helpers gets their CUDA versions
(its globals are rebound to them, recursively), so no body is copied and a fix lands once on both
devices. Only the parallel structure (threads per segment, atomics, the visibility buffer) is
device-specific (:mod:`hairtool.kernels.cuda_raster`).

numba-cuda is an optional extra (``pip install 'hairtool[cuda]'``): this module imports
``numba.cuda`` when it is imported, and only :mod:`hairtool.preview.gpu` imports it, lazily. Under
numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``) the same device functions run as Python (the
tests compare them with the CPU kernels on tiny scenes).
"""

from __future__ import annotations

import types as _pytypes

import numpy as np
from numba.core import config
from numba.core.dispatcher import Dispatcher


def import_cuda():
    """``numba.cuda`` (numba-cuda where installed, else numba's built-in target or its simulator).

    numba-cuda 0.30 still reads ``np.row_stack``, which numpy 2.5 removed: it is put back as
    ``np.vstack`` (the same function) before the import.
    """
    if not hasattr(np, "row_stack"):
        setattr(np, "row_stack", np.vstack)  # noqa: B010 (a literal attribute: ruff NPY201 would rewrite it)
    from numba import cuda

    return cuda


cuda = import_cuda()

#: Whether the kernels run under numba's CUDA simulator (Python, one thread at a time).
SIMULATOR = bool(config.ENABLE_CUDASIM)


def install_cache_locator() -> type | None:
    """Key and place the CUDA kernels' cache (``cache=True``) as :mod:`hairtool.cache` does the CPU
    kernels': keyed on a hash of the kernel file and every package module it imports (an edit of a
    shared helper in ``shade.py`` compiles the GPU kernels afresh too), in the same folder.

    numba-cuda keeps its own copy of numba's caching machinery, which :func:`hairtool.cache.install`
    does not reach; numba's built-in CUDA target uses numba's, which it does. Returns the locator
    class (None where there is nothing to install)."""
    try:
        from numba.cuda.core import caching as cuda_caching
    except ImportError:
        return None
    base = getattr(cuda_caching, "_CacheLocator", None)
    impl = getattr(cuda_caching, "CacheImpl", None) or getattr(cuda_caching, "_CacheImpl", None)
    classes = getattr(impl, "_locator_classes", None)
    if base is None or not isinstance(classes, list):
        return None
    for cls in classes:
        if getattr(cls, "hairtool", False):
            return cls
    import os

    from hairtool import cache as hcache

    class HairtoolCudaCacheLocator(base):
        """numba-cuda's cache of hairtool's kernel files, in :func:`hairtool.cache.cache_dir`."""

        hairtool = True

        def __init__(self, py_func, py_file, folder):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(folder)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return hcache.source_stamp(self._py_file)

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            parent = hcache._resolved_parent(py_file)
            if parent is None or parent != hcache.KERNELS_DIR or not os.path.isfile(py_file):
                return None
            folder = hcache.cache_dir(parent)
            if folder is None:
                return None
            self = cls(py_func, py_file, folder)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    classes.insert(0, HairtoolCudaCacheLocator)
    return HairtoolCudaCacheLocator


if not SIMULATOR:
    install_cache_locator()

_compiled: dict = {}


def device(fn):
    """The CUDA device function of a CPU helper: ``fn`` is a numba dispatcher (its ``py_func`` is
    compiled) or a plain function. Every global name of its code that is a numba dispatcher is
    rebound to that dispatcher's device function (built the same way, once), so the whole call tree
    of a CPU helper compiles for the GPU from the same source."""
    py = getattr(fn, "py_func", fn)
    done = _compiled.get(py)
    if done is not None:
        return done
    names = dict(py.__globals__)
    for name in py.__code__.co_names:
        value = names.get(name)
        if isinstance(value, Dispatcher):
            names[name] = device(value)
    clone = _pytypes.FunctionType(py.__code__, names, py.__name__, py.__defaults__, py.__closure__)
    clone.__qualname__ = py.__qualname__
    clone.__module__ = py.__module__
    clone.__doc__ = py.__doc__
    done = _compiled[py] = cuda.jit(device=True)(clone)
    return done


# ---------------------------------------------------------------------------------------- bit casts
# A depth is ordered by its float32 bit pattern (positive floats and +inf order as their bits), so
# the nearest fragment per sample is one integer atomicMin of (depth bits << 32 | id).
if SIMULATOR:

    def _float_bits(x):
        return np.int32(np.float32(x).view(np.int32))

    def _bits_float(b):
        return float(np.int32(b).view(np.float32))

else:
    from numba.cuda import libdevice

    def _float_bits(x):
        return libdevice.float_as_int(np.float32(x))

    def _bits_float(b):
        return libdevice.int_as_float(np.int32(b))


#: int32 bit pattern of float32(x).
float_bits = cuda.jit(device=True)(_float_bits)
#: float32 of an int32 bit pattern (as a float).
bits_float = cuda.jit(device=True)(_bits_float)

#: The visibility key of an empty sample (every key is smaller).
EMPTY_KEY = np.uint64(0xFFFFFFFFFFFFFFFF)


@cuda.jit(device=True)
def pack_key(z, ident):
    """uint64 visibility key of a fragment at view depth z (float, > 0) of item ``ident`` (< 2^32):
    nearer first, ties to the smaller id."""
    return (np.uint64(float_bits(z)) << np.uint64(32)) | np.uint64(ident)


@cuda.jit(device=True)
def key_ident(key):
    """The item id of a visibility key."""
    return np.int64(key & np.uint64(0xFFFFFFFF))


@cuda.jit(device=True)
def key_z(key):
    """The float32 view depth of a visibility key."""
    return bits_float(np.int32(key >> np.uint64(32)))
