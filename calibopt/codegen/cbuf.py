"""The one helper between NumPy buffers and compiled C: pointers and ctypes declarations."""

from __future__ import annotations

import ctypes

import numpy as np

_DBL = ctypes.POINTER(ctypes.c_double)
#: Type codes of :func:`declare`: ``l`` long, ``i`` int, ``d`` double, ``u`` unsigned long long,
#: ``p`` double*, ``L`` long*, ``P`` double**, ``s`` a pointer to a struct (any ctypes object by reference).
TYPES = {"l": ctypes.c_long, "i": ctypes.c_int, "d": ctypes.c_double, "u": ctypes.c_ulonglong, "p": _DBL,
         "L": ctypes.POINTER(ctypes.c_long), "P": ctypes.POINTER(_DBL), "s": ctypes.c_void_p}


def declare(lib: ctypes.CDLL, name: str, args: str, ret: str = "i") -> None:
    """Declare C function ``name`` of ``lib``: ``args`` one type code per argument (:data:`TYPES`)."""
    fn = getattr(lib, name)
    fn.argtypes = [TYPES[c] for c in args]
    fn.restype = TYPES[ret]


def as_ptr(a: np.ndarray | None) -> ctypes._Pointer | None:
    """ctypes ``double*`` to a C-contiguous float64 array (None -> NULL)."""
    if a is None:
        return None
    if a.dtype != np.float64 or not a.flags.c_contiguous:
        raise TypeError("compiled code needs C-contiguous float64 arrays")
    return a.ctypes.data_as(_DBL)


def as_long_ptr(a: np.ndarray) -> ctypes._Pointer:
    """ctypes ``long*`` to a C-contiguous int64 array."""
    if a.dtype != np.int64 or not a.flags.c_contiguous:
        raise TypeError("compiled code needs C-contiguous int64 arrays")
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_long))


def ptr_array(arrays: list[np.ndarray]) -> ctypes.Array:
    """``double*[]`` of the given float64 arrays (a ``double**`` argument)."""
    return (_DBL * len(arrays))(*(as_ptr(a) for a in arrays))
