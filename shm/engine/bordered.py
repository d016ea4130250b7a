"""A large model's bordered eigenproblem on one sparsity pattern, in one fill-reducing order.

    B = [Q(λ)   Q'(λ)φ]      Q = K' + λC' + λ²M',  Q' = C' + 2λM'
        [  vᵀ      0  ]

K', C', M' keep the pattern of K + C + M and of every parameter's submatrix whatever the
coefficients, so their values on that pattern come from one sparse product per family, B's
compressed columns are laid out once (the border last) and each Newton step's B is a fill of
its values — no sparse assembly, stacking or permutation per step. The derivative solves'
right-hand sides −(∂Q/∂xₖ)φ come out in the same order, as the columns of a sparse matrix (each
parameter's submatrix is local) that SuperLU takes block by block, each block made dense in cache.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from shm.engine.model import FAMILIES, Model

SOLVE_COLUMNS = 16  # right-hand sides per triangular solve: a block stays in cache (the
# 14,220-DOF frame's 105 derivative solves per mode: 64 ms where all at once took 131 ms; the
# 10,428-DOF frame's right-hand sides made dense all at once, 19 MB a mode, cost 8.6 ms of its
# 47 ms, block by block 1 ms)


def fill_order(model: Model) -> np.ndarray:
    """A fill-reducing symmetric ordering for the bordered matrices of ``model``: minimum
    degree on the pattern of K + C + M (SuperLU's MMD on A + Aᵀ, from a diagonally dominant
    matrix of that pattern), the border's row and column last. On the 14,220-DOF frame the
    factors hold 0.2 M entries where column AMD on the bordered matrix (its dense row and
    column) leaves 0.5 M: the factorization 3× and each solve 1.2× faster."""
    K, C, M = model.K, model.C, model.M
    pattern = (abs(K) + abs(C) + abs(M)).tocsc()
    pattern.data[:] = 1.0
    pattern = pattern + (model.ndof + 1.0) * sp.identity(model.ndof, format="csc")
    lu = spl.splu(pattern, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options=dict(SymmetricMode=True))
    return np.append(np.argsort(lu.perm_c), model.ndof)


class BorderedPattern:
    """The pattern of K', C', M' (every DOF in ``order``, compressed by columns), the layout of
    B on it, and the maps from coefficients x over ``entries`` to the values.

    ``solved``: the entries whose derivative right-hand sides :meth:`derivative_terms` gives
    (the others are multiples of them), each of power ``power[k]`` in λ.
    """

    def __init__(self, model: Model, entries: tuple[tuple[str, str], ...],
                 solved: np.ndarray, power: np.ndarray):
        n = self.n = model.ndof
        self.order = fill_order(model)  # B's order, the border last
        self.perm = self.order[:n]  # the DOF at each place
        self.place = np.argsort(self.perm)  # the place of each DOF
        families = [model.family(f) for f in FAMILIES]
        # no stored zeros (an element matrix's structural ones): SuperLU factors a matrix
        # with them 10× slower (the frame: 0.18 s where 0.02 s, the same factors)
        bases = [_nonzero(A) for A in (model.K, model.C, model.M)]
        parts = [_nonzero(fam.scattered()) for fam in families]  # rows (dof, parameter)
        owners = [(p.row // max(fam.n, 1), p.row % max(fam.n, 1))  # (row's DOF, parameter)
                  for p, fam in zip(parts, families, strict=True)]
        keys = np.unique(np.concatenate(
            [self._key(b.row, b.col) for b in bases]
            + [self._key(d, p.col) for p, (d, _) in zip(parts, owners, strict=True)]))
        self.rows = (keys % n).astype(np.int32)  # the pattern by columns, rows sorted
        self.indptr = np.searchsorted(keys // n, np.arange(n + 1)).astype(np.int32)
        nnz = len(keys)
        self.base = [np.bincount(np.searchsorted(keys, self._key(b.row, b.col)), b.data,
                                 minlength=nnz) for b in bases]
        # per family its parameters' submatrices, as the columns of one (nnz, n_f) matrix
        self.spread = [sp.csr_array((p.data, (np.searchsorted(keys, self._key(d, p.col)), g)),
                                    shape=(nnz, fam.n))
                       for p, (d, g), fam in zip(parts, owners, families, strict=True)]
        self.slots = [(FAMILIES.index(f), model.family(f).names.index(name))
                      for f, name in entries]
        self.q_at, self.v_at, self.b_indptr, self.b_rows = _bordered_layout(self.rows,
                                                                            self.indptr)
        self.power = np.asarray(power, int)[np.asarray(solved, int)]
        targets, self.terms = self._derivative_rows(parts, owners, families, solved)
        self.target_power = self.power[targets // (n + 1)]
        # the right-hand sides' layout: compressed columns, one per solved entry
        self.target_rows = (targets % (n + 1)).astype(np.int32)
        self.target_indptr = np.searchsorted(targets, np.arange(len(self.power) + 1) * (n + 1)
                                             ).astype(np.int32)

    def _key(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """DOF pairs' keys in the pattern's column-major order of places."""
        return self.place[col] * self.n + self.place[row]

    def _derivative_rows(self, parts, owners, families, solved) -> tuple[np.ndarray, sp.csr_array]:
        """The solved entries' submatrices stacked by rows (entry, place) of an (entries, n + 1)
        C array — Xₖφ in B's order — kept only at the rows they reach (each submatrix is
        local): (those rows, the matrix from DOFs to them)."""
        n = self.n
        rows, cols, data = [], [], []
        for f, (p, (d, g), fam) in enumerate(zip(parts, owners, families, strict=True)):
            which = np.full(fam.n + 1, -1)  # parameter → its place among the solved entries
            for s, k in enumerate(solved):
                if self.slots[k][0] == f:
                    which[self.slots[k][1]] = s
            mine = which[g] >= 0
            rows.append(which[g][mine] * (n + 1) + self.place[d[mine]])
            cols.append(p.col[mine])
            data.append(p.data[mine])
        targets, rows = np.unique(np.concatenate(rows), return_inverse=True)
        return targets, sp.csr_array((np.concatenate(data), (rows, np.concatenate(cols))),
                                     shape=(len(targets), n))

    def values(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """K', C', M' at ``x`` on the pattern (Eqs. 7–9: baseline + Σ coefficient·submatrix)."""
        coefficients = [np.zeros(s.shape[1]) for s in self.spread]
        for (fam, g), v in zip(self.slots, x, strict=True):
            coefficients[fam][g] = v
        return tuple(b + s @ c for b, s, c in zip(self.base, self.spread, coefficients,
                                                   strict=True))

    def times(self, values: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """(matrix with ``values`` on the pattern) @ φ, both in the model's DOF order."""
        A = sp.csc_array((values, self.rows, self.indptr), shape=(self.n, self.n))
        return (A @ phi[self.perm])[self.place]

    def factor(self, q: np.ndarray, dq: np.ndarray, v: np.ndarray) -> BorderedLU:
        """The LU of B with Q's ``values`` q on the pattern, border column ``dq`` and border row
        ``v`` (both in DOF order)."""
        data = np.empty(len(self.b_rows), complex)
        data[self.q_at], data[self.v_at] = q, v[self.perm]
        data[len(q) + self.n:] = dq[self.perm]
        zeros = not np.all(data)  # a zero of the shape (a nodal DOF) or a value cancelled
        B = sp.csc_array((data, *((a.copy() for a in (self.b_rows, self.b_indptr)) if zeros
                                  else (self.b_rows, self.b_indptr))),
                         shape=(self.n + 1, self.n + 1))
        if zeros:  # (in place: on copies of the layout)
            B.eliminate_zeros()
        return BorderedLU(B, self.order)

    def derivative_terms(self, phi: np.ndarray, lam: complex) -> sp.csc_array:
        """−(∂Q/∂xₖ)φ = −λ^pₖ Xₖφ of the solved entries as B's right-hand sides in its order:
        (n + 1, solved), sparse by columns, the border row 0."""
        parts = self.terms @ np.column_stack([phi.real, phi.imag])  # rows (Re, Im): complex
        data = parts.view(complex)[:, 0] * -(lam ** self.target_power)
        return sp.csc_array((data, self.target_rows, self.target_indptr),
                            shape=(self.n + 1, len(self.power)))


class BorderedLU:
    """SuperLU of a bordered matrix given in ``order``: threshold pivoting (0.1) keeps it
    stable where Q(λ) is singular at the eigenvalue (its last pivot ≈ 0: the border's row takes
    over)."""

    def __init__(self, B: sp.csc_array, order: np.ndarray):
        self.order, self.place = order, np.argsort(order)
        self.lu = spl.splu(B, permc_spec="NATURAL", diag_pivot_thresh=0.1,
                           options=dict(SymmetricMode=True))

    def solve(self, b: np.ndarray) -> np.ndarray:
        """B⁻¹b for b (n + 1,) in the model's DOF order (the border last)."""
        return self.lu.solve(b[self.order])[self.place]

    def solve_ordered(self, b: np.ndarray | sp.csc_array, rows: np.ndarray) -> np.ndarray:
        """B⁻¹b at the DOFs ``rows`` (n + 1 is the border) for right-hand sides b (n + 1, k),
        dense or sparse, already in B's order, ``SOLVE_COLUMNS`` at a time."""
        take = self.place[rows]
        out = np.empty((len(take), b.shape[1]), complex)
        for k in range(0, b.shape[1], SOLVE_COLUMNS):
            block = b[:, k:k + SOLVE_COLUMNS]
            block = block.toarray(order="F") if sp.issparse(block) else block
            out[:, k:k + SOLVE_COLUMNS] = self.lu.solve(block)[take]
        return out


def _bordered_layout(rows: np.ndarray, indptr: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """B's compressed columns on a pattern (``rows``, ``indptr``, n × n): each of the pattern's
    columns with the border row's entry after it, then the border column (every row but the
    corner, which is zero). (where Q's values go, where v's go, B's indptr, B's rows)."""
    n, nnz = len(indptr) - 1, len(rows)
    q_at = np.arange(nnz) + np.repeat(np.arange(n), np.diff(indptr))
    v_at = indptr[1:] + np.arange(n)
    b_indptr = np.append(indptr + np.arange(n + 1), nnz + 2 * n).astype(np.int32)
    b_rows = np.empty(nnz + 2 * n, np.int32)
    b_rows[q_at], b_rows[v_at] = rows, n
    b_rows[nnz + n:] = np.arange(n)
    return q_at, v_at, b_indptr, b_rows


def _nonzero(A: sp.sparray) -> sp.coo_array:
    """``A``'s stored entries that are not zero, as COO (a copy: ``A`` is the model's)."""
    coo = sp.coo_array(A, copy=True)
    coo.eliminate_zeros()
    return coo
