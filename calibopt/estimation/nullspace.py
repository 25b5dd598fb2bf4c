"""Null spaces of information matrices, named readably (identifiability, failed fits)."""

from __future__ import annotations

import numpy as np

#: A direction is unobservable when its singular value, relative to the largest, is below this
#: (information in angle-equivalent units: angles in rad, rates divided by w0).
UNOBSERVABLE_RTOL = 1e-6


def canonical_basis(vectors: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """The same subspace in reduced row-echelon form (pivots on the earliest keys): a readable basis."""
    if vectors.size == 0:
        return vectors
    m = vectors.T.copy()
    row = 0
    for col in range(m.shape[1]):
        if row == m.shape[0]:
            break
        piv = row + int(np.argmax(np.abs(m[row:, col])))
        if abs(m[piv, col]) < tol * np.max(np.abs(m)):
            continue
        m[[row, piv]] = m[[piv, row]]
        m[row] /= m[row, col]
        for r in range(m.shape[0]):
            if r != row:
                m[r] -= m[r, col] * m[row]
        row += 1
    m[np.abs(m) < tol] = 0.0
    return m.T


def name_directions(vectors: np.ndarray, keys: tuple[str, ...], threshold: float = 0.2) -> list[str]:
    """Readable names of (null-space) direction vectors: ``a*k1 + b*k2`` with the large components."""
    out = []
    for v in canonical_basis(vectors).T:
        v = v / v[np.argmax(np.abs(v))]
        terms = [f"{v[i]:+.3g}*{keys[i]}" for i in np.flatnonzero(np.abs(v) > threshold)]
        out.append(" ".join(terms).lstrip("+"))
    return out


def unobservable(r22_nat: np.ndarray, keys: tuple[str, ...], rtol: float = UNOBSERVABLE_RTOL):
    """Singular values (relative) and the directions below ``rtol`` of a parameter information factor."""
    n = r22_nat.shape[1]
    sv, vt = np.linalg.svd(r22_nat, full_matrices=True)[1:]
    sv = np.concatenate([sv, np.zeros(n - sv.size)])  # fewer rows than unknowns: the rest are zero
    rel = sv / sv[0] if sv[0] > 0 else np.zeros_like(sv)
    null = vt[rel < rtol].T
    return rel, null

