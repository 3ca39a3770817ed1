"""Adapter for meshoptimizer's C simplifier through the official binding's library handle.

The binding declares no ctypes argument types for ``meshopt_simplifyWithAttributes``, so its
``size_t`` and ``float`` arguments would be passed as C ``int``; declaring them here makes
the call exact. Arrays are made contiguous with the dtypes the C API wants, once.
"""

import ctypes

import numpy as np

_P_UINT = ctypes.POINTER(ctypes.c_uint)
_P_FLOAT = ctypes.POINTER(ctypes.c_float)
_P_UCHAR = ctypes.POINTER(ctypes.c_ubyte)
_declared = False


def _lib():
    global _declared
    from meshoptimizer._loader import lib

    if not _declared:
        f = lib.meshopt_simplifyWithAttributes
        f.argtypes = [_P_UINT, _P_UINT, ctypes.c_size_t, _P_FLOAT, ctypes.c_size_t, ctypes.c_size_t, _P_FLOAT,
                      ctypes.c_size_t, _P_FLOAT, ctypes.c_size_t, _P_UCHAR, ctypes.c_size_t, ctypes.c_float,
                      ctypes.c_uint, _P_FLOAT]
        f.restype = ctypes.c_size_t
        _declared = True
    return lib


def simplify(faces, positions, target_error, attributes=None, weights=None, lock=None, options=0,
             target_triangles=0):
    """Simplify; returns ``(faces_out (n_out, 3) int64, result_error float)``.

    Parameters
    ----------
    faces : (n_faces, 3) int — indices into ``positions``
    positions : (n_verts, 3) float32 [m, centred near the origin]
    target_error : float — meshoptimizer's error bound (absolute with SIMPLIFY_ERROR_ABSOLUTE)
    attributes : (n_verts, k) float32 or None; weights : (k,) float32
    lock : (n_verts,) bool or None — vertices that must not move
    """
    import meshoptimizer

    lib = _lib()
    idx = np.ascontiguousarray(np.asarray(faces).reshape(-1), dtype=np.uint32)
    pos = np.ascontiguousarray(positions, dtype=np.float32)
    dest = np.empty_like(idx)
    err = ctypes.c_float(0.0)
    if attributes is None:
        n = meshoptimizer.simplify(dest, idx, pos, index_count=len(idx), vertex_count=len(pos),
                                   target_index_count=3 * int(target_triangles), target_error=float(target_error),
                                   options=options)
        return dest[:n].reshape(-1, 3).astype(np.int64), float("nan")
    att = np.ascontiguousarray(attributes, dtype=np.float32)
    w = np.ascontiguousarray(weights, dtype=np.float32)
    lk = None if lock is None else np.ascontiguousarray(lock, dtype=np.uint8)
    n = lib.meshopt_simplifyWithAttributes(
        dest.ctypes.data_as(_P_UINT), idx.ctypes.data_as(_P_UINT), len(idx), pos.ctypes.data_as(_P_FLOAT),
        len(pos), pos.strides[0], att.ctypes.data_as(_P_FLOAT), att.strides[0], w.ctypes.data_as(_P_FLOAT),
        len(w), lk.ctypes.data_as(_P_UCHAR) if lk is not None else _P_UCHAR(), 3 * int(target_triangles),
        float(target_error), int(options), ctypes.byref(err))
    return dest[:n].reshape(-1, 3).astype(np.int64), float(err.value)
