"""Families of preselected submatrices Kₙ, Cₙ, Mₙ (paper Eqs. 7–9), stored element-wise.

A :class:`Family` keeps every element's matrix, its DOFs and the parameter it belongs to, so that
the baseline matrix, any Σ cₙXₙ and the cross terms Φᵢᵀ Xₙ Φ'ⱼ (Eqs. 16–18) are all computed
from the same element data — vectorized over elements, never forming one sparse matrix per
parameter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class Block:
    """Element matrices of one size: ``mats`` (n, d, d) on global DOFs ``dofs`` (n, d).

    ``dofs`` is −1 where a local DOF is fixed or is the ground. ``group`` is the parameter index
    of each element (−1: in the baseline, never updated); ``weight`` its multiplier in the
    baseline matrix; ``size`` a physical magnitude (an element's mass, for mass constraints).
    """

    dofs: np.ndarray
    mats: np.ndarray
    group: np.ndarray
    weight: np.ndarray
    size: np.ndarray

    def __post_init__(self) -> None:
        n, d = self.dofs.shape
        assert self.mats.shape == (n, d, d), (self.mats.shape, self.dofs.shape)
        assert self.group.shape == self.weight.shape == self.size.shape == (n,)

    def coo(self, element_factor: np.ndarray, ndof: int) -> sp.coo_array:
        """Σₑ factorₑ·matₑ assembled on the free DOFs."""
        n, d = self.dofs.shape
        rows = np.repeat(self.dofs, d, axis=1)
        cols = np.tile(self.dofs, (1, d))
        vals = (element_factor[:, None, None] * self.mats).reshape(n, d * d)
        keep = (rows >= 0) & (cols >= 0) & (vals != 0)
        return sp.coo_array((vals[keep], (rows[keep], cols[keep])), shape=(ndof, ndof))


@dataclass(frozen=True)
class Family:
    """One family (stiffness, damping or mass): parameter names and the element blocks."""

    names: tuple[str, ...]
    blocks: tuple[Block, ...]
    ndof: int
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def n(self) -> int:
        return len(self.names)

    def _assemble(self, factor_of_block) -> sp.csr_array:
        coos = [b.coo(factor_of_block(b), self.ndof) for b in self.blocks]
        rows = np.concatenate([c.row for c in coos] or [np.zeros(0, int)])
        cols = np.concatenate([c.col for c in coos] or [np.zeros(0, int)])
        vals = np.concatenate([c.data for c in coos] or [np.zeros(0)])
        return sp.coo_array((vals, (rows, cols)), shape=(self.ndof, self.ndof)).tocsr()

    def baseline(self) -> sp.csr_array:
        """The baseline matrix: Σ weightₑ·matₑ over every element."""
        if "baseline" not in self._cache:
            self._cache["baseline"] = self._assemble(lambda b: b.weight)
        return self._cache["baseline"]

    def combine(self, coefficients: np.ndarray) -> sp.csr_array:
        """Σₙ cₙXₙ for a coefficient vector over this family's parameters."""
        c = np.append(np.asarray(coefficients, float), 0.0)  # index −1 → 0
        return self._assemble(lambda b: c[b.group])

    def submatrix(self, k: int) -> sp.csr_array:
        """Xₖ, the preselected submatrix of parameter k."""
        return self.combine(np.eye(self.n)[k])

    def dense_stack(self) -> np.ndarray:
        """Every Xₙ as one dense (n, ndof, ndof) array, cached (small models only)."""
        if "stack" not in self._cache:
            self._cache["stack"] = (np.stack([self.submatrix(k).toarray() for k in range(self.n)])
                                    if self.n else np.zeros((0, self.ndof, self.ndof)))
        return self._cache["stack"]

    def dense_baseline(self) -> np.ndarray:
        """The family's baseline matrix, dense, cached (small models only; do not modify)."""
        if "dense_baseline" not in self._cache:
            self._cache["dense_baseline"] = self.baseline().toarray()
        return self._cache["dense_baseline"]

    def dense_combine(self, coefficients: np.ndarray) -> np.ndarray:
        """Dense baseline + Σ cₙXₙ (fast for repeated evaluation on small models)."""
        return self.dense_baseline() + np.tensordot(np.asarray(coefficients, float),
                                                    self.dense_stack(), 1)

    def times(self, vector: np.ndarray) -> np.ndarray:
        """[X₁v, …, Xₙv] as columns (ndof, n): one sparse product with every element's matrix
        scattered to (row, parameter) — what modal sensitivities need, without forming one
        matrix per parameter. ``vector`` (ndof, k) gives (ndof·n, k), rows (dof, parameter)."""
        v = np.asarray(vector)
        out = self.scattered() @ v  # rows (dof, parameter); columns as v's
        return out.reshape(self.ndof, self.n) if v.ndim == 1 else out

    def scattered(self) -> sp.csr_array:
        """Every element's matrix with its rows scattered to (dof, parameter): (ndof·n, ndof),
        row dof·n + parameter (see :meth:`times`); cached."""
        if "times" not in self._cache:
            rows, cols, vals = [], [], []
            for b in self.blocks:
                n, d = b.dofs.shape
                r = np.repeat(b.dofs, d, axis=1)  # (n, d·d): global row of entry (a, c)
                c = np.tile(b.dofs, (1, d))
                g = np.broadcast_to(b.group[:, None], r.shape)
                keep = (r >= 0) & (c >= 0) & (g >= 0)
                rows.append((r * self.n + g)[keep])
                cols.append(c[keep])
                vals.append(b.mats.reshape(n, d * d)[keep])
            rows, cols, vals = (np.concatenate(a) if a else np.zeros(0)
                                for a in (rows, cols, vals))
            self._cache["times"] = sp.csr_array(
                (vals, (rows.astype(int), cols.astype(int))), shape=(self.ndof * self.n, self.ndof))
        return self._cache["times"]

    def sizes(self) -> np.ndarray:
        """Physical size of each parameter (sum over its elements), e.g. its mass."""
        out = np.zeros(self.n)
        for b in self.blocks:
            m = b.group >= 0
            np.add.at(out, b.group[m], b.size[m])
        return out

    def projector(self, left: np.ndarray) -> Projector:
        """Precompute Xₑᵀ·Φ on every element for fixed left vectors Φ (ndof, Nᵢ)."""
        return Projector.build(self, np.asarray(left))

    def with_blocks(self, names: tuple[str, ...], blocks: tuple[Block, ...]) -> Family:
        """A family with extra parameters appended (their blocks' groups index the new names)."""
        shifted = tuple(Block(b.dofs, b.mats, np.where(b.group >= 0, b.group + self.n, -1),
                              b.weight, b.size) for b in blocks)
        return Family(self.names + tuple(names), self.blocks + shifted, self.ndof)


def real_times(a: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Real matrix times a real or complex one, without promoting the real one to complex."""
    return a @ z.real + 1j * (a @ z.imag) if np.iscomplexobj(z) else a @ z


def _gather(vectors: np.ndarray, dofs: np.ndarray) -> np.ndarray:
    """vectors[dofs] with −1 → 0: (n, d, k) from (ndof, k)."""
    padded = np.vstack([vectors, np.zeros((1, vectors.shape[1]), vectors.dtype)])
    return padded[dofs]


@dataclass(frozen=True)
class Projector:
    """Cross terms Φᵢᵀ Xₙ Φ'ⱼ for fixed Φᵢ: ``cross(right)`` → (n_params, Nᵢ, Nⱼ)."""

    n_params: int
    parts: tuple[tuple[np.ndarray, np.ndarray, sp.csr_array], ...]  # (dofs, XΦ, group matrix)

    @classmethod
    def build(cls, family: Family, left: np.ndarray) -> Projector:
        parts = []
        for b in family.blocks:
            m = b.group >= 0
            if not m.any():
                continue
            xl = np.einsum("nab,nai->nbi", b.mats[m], _gather(left, b.dofs[m]))
            g = b.group[m]
            indicator = sp.csr_array((np.ones(len(g)), (g, np.arange(len(g)))),
                                     shape=(family.n, len(g)))
            parts.append((b.dofs[m], xl, indicator))
        return cls(family.n, tuple(parts))

    def cross(self, right: np.ndarray) -> np.ndarray:
        right = np.asarray(right)
        n_left = self.parts[0][1].shape[2] if self.parts else 0
        out = np.zeros((self.n_params, n_left * right.shape[1]), np.result_type(right, float))
        for dofs, xl, indicator in self.parts:
            per_element = np.matmul(xl.transpose(0, 2, 1), _gather(right, dofs))
            out += indicator @ per_element.reshape(len(dofs), -1)
        return out.reshape(self.n_params, n_left, right.shape[1])
