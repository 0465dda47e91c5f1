"""Point location in a polyhedral partition: which critical region holds a parameter theta.

Locators over the same regions ``{theta : E_r theta <= f_r}``, all numpy-only (a solution
file loads and evaluates without scipy or a QP solver):

* :class:`RegionTable`, the vectorised evaluator: every region's inequalities stacked into one
  matrix, so a batch of parameters is located with one matrix product and a segmented maximum.
  A single parameter can be given a *hint* (the previous step's region), which is checked first.
* :class:`HyperplaneTree`, the binary search tree on hyperplanes of Tondel, Johansen and Bemporad
  (2003), as MPT3 builds it: each node tests one facet hyperplane ``h theta <= g``; a leaf lists
  the few regions that can still hold the parameter, which are then checked in full.
* :class:`RegionWalk`, the control loop's hot path: from the previous step's region, one stacked
  product per region gives the facet test and the affine law together, and a miss walks to the
  neighbour across the most violated facet (:func:`facet_neighbours`, computed once at load);
  the tree or the table decides only when the walk finds no region. For d <= 3 its
  :meth:`RegionWalk.law` first tries the hint region by generated plain-float Python
  (:func:`float_laws`: the same region, z to rounding, one numpy call instead of four).

All return ``-1`` ("outside") for parameters in no region. A parameter on a shared boundary
belongs to the first region (lowest index) that holds it up to the tolerance ``tol`` (with a
hint: the hinted or walked-to region, if it holds it).
"""
from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from operator import mul

import numpy as np

OUTSIDE = -1


def _dot_fn(d: int):
    """Plain-Python dot product for fixed small d (a numpy call costs about 1 us)."""
    if d == 1:
        return lambda h, t: h[0] * t[0]
    if d == 2:
        return lambda h, t: h[0] * t[0] + h[1] * t[1]
    if d == 3:
        return lambda h, t: h[0] * t[0] + h[1] * t[1] + h[2] * t[2]
    if d == 4:
        return lambda h, t: h[0] * t[0] + h[1] * t[1] + h[2] * t[2] + h[3] * t[3]
    return lambda h, t: sum(map(mul, h, t))


def _offsets(sizes: list[int]) -> np.ndarray:
    out = np.zeros(len(sizes) + 1, dtype=np.int64)
    np.cumsum(sizes, out=out[1:])
    return out


class RegionTable:
    """All regions' inequalities stacked: rows ``offsets[r]:offsets[r+1]`` of ``E``, ``f`` are
    region r's. ``tol`` is the violation allowed (in the units of the normalised rows, i.e. of
    theta) for a parameter to count as inside."""

    def __init__(self, E: np.ndarray, f: np.ndarray, offsets: np.ndarray, tol: float = 1e-8):
        self.E = np.ascontiguousarray(E, dtype=float)
        self.f = np.ascontiguousarray(f, dtype=float)
        self.offsets = np.asarray(offsets, dtype=np.int64)
        self.tol = float(tol)
        self.n_regions = len(self.offsets) - 1
        if self.n_regions and np.any(np.diff(self.offsets) <= 0):
            raise ValueError("every region needs at least one inequality")

    @classmethod
    def from_lists(cls, Es: list[np.ndarray], fs: list[np.ndarray], tol: float = 1e-8,
                   n_theta: int | None = None) -> "RegionTable":
        d = n_theta if n_theta is not None else (Es[0].shape[1] if Es else 0)
        E = np.vstack(Es) if Es else np.zeros((0, d))
        f = np.concatenate(fs) if fs else np.zeros(0)
        return cls(E, f, _offsets([len(x) for x in fs]), tol)

    def append(self, E: np.ndarray, f: np.ndarray) -> int:
        """Add a region (amortised O(rows): storage grows by doubling); returns its index."""
        rows = len(self.f)
        need = rows + len(f)
        buf = getattr(self, "_buf", None)
        if buf is None or need > len(buf[1]):
            cap = max(2 * need, 64)
            newE, newf = np.zeros((cap, self.E.shape[1])), np.zeros(cap)
            newE[:rows], newf[:rows] = self.E, self.f
            buf = self._buf = (newE, newf)
        buf[0][rows:need], buf[1][rows:need] = E, f
        self.E, self.f = buf[0][:need], buf[1][:need]
        self.offsets = np.append(self.offsets, need)
        self.n_regions += 1
        return self.n_regions - 1

    def violations(self, thetas: np.ndarray) -> np.ndarray:
        """(n_points, n_regions): each region's largest violation ``max_i E_i theta - f_i``."""
        thetas = np.atleast_2d(thetas)
        if self.n_regions == 0:
            return np.zeros((len(thetas), 0))
        v = self.E @ thetas.T - self.f[:, None]          # (rows, points): reduce along rows
        return np.maximum.reduceat(v, self.offsets[:-1], axis=0).T

    def locate(self, thetas: np.ndarray) -> np.ndarray:
        """Region index of each row of ``thetas`` (n_points, n_theta), ``-1`` outside.
        Points go in chunks so the (rows x points) work array stays near 2 million entries."""
        thetas = np.atleast_2d(thetas)
        out = np.full(len(thetas), OUTSIDE, dtype=np.int64)
        if self.n_regions == 0:
            return out
        step = max(1, 2_000_000 // max(1, len(self.f)))
        for a in range(0, len(thetas), step):
            inside = self.violations(thetas[a:a + step]) <= self.tol
            idx = np.argmax(inside, axis=1)
            found = inside[np.arange(len(inside)), idx]
            out[a:a + step] = np.where(found, idx, OUTSIDE)
        return out

    def contains(self, r: int, theta: np.ndarray) -> bool:
        a, b = self.offsets[r], self.offsets[r + 1]
        return bool(np.all(self.E[a:b] @ theta - self.f[a:b] <= self.tol))

    def locate_one(self, theta: np.ndarray, hint: int = OUTSIDE) -> int:
        """One parameter; the region ``hint`` (e.g. the previous step's) is tried first."""
        theta = np.asarray(theta, dtype=float)
        if 0 <= hint < self.n_regions and self.contains(hint, theta):
            return int(hint)
        if self.n_regions == 0:
            return OUTSIDE
        worst = np.maximum.reduceat(self.E @ theta - self.f, self.offsets[:-1])
        hits = np.flatnonzero(worst <= self.tol)
        return int(hits[0]) if len(hits) else OUTSIDE

    def padded(self) -> tuple[np.ndarray, np.ndarray]:
        """(n_regions, max_rows, d) and (n_regions, max_rows): rows padded with 0 theta <= 1."""
        sizes = np.diff(self.offsets)
        width = int(sizes.max()) if self.n_regions else 0
        E = np.zeros((self.n_regions, width, self.E.shape[1]))
        f = np.ones((self.n_regions, width))
        for r in range(self.n_regions):
            a, b = self.offsets[r], self.offsets[r + 1]
            E[r, :b - a], f[r, :b - a] = self.E[a:b], self.f[a:b]
        return E, f


@dataclass
class _Tree:
    h: np.ndarray       # (n_nodes, d) node hyperplane normals
    g: np.ndarray       # (n_nodes,) node offsets: go left if h theta <= g
    left: np.ndarray    # (n_nodes,) child index, -1 at a leaf
    right: np.ndarray
    leaf: list[np.ndarray]  # per node: candidate regions (empty unless a leaf)


class HyperplaneTree:
    """Binary search tree on the facet hyperplanes of a partition (Tondel et al. 2003).

    Built from each region's vertices: a region lies left of hyperplane ``h theta = g`` if all its
    vertices satisfy ``h v <= g + tol``, right if all satisfy ``h v >= g - tol``, else on both
    sides. A region given without vertices (``None``) is put on both sides of every hyperplane, so
    the tree stays correct, only less selective. Each node takes the hyperplane that minimises
    the larger child's size; a node whose regions no hyperplane splits becomes a leaf.
    """

    def __init__(self, table: RegionTable, vertices: list[np.ndarray | None], tol: float = 1e-9,
                 arrays: dict[str, np.ndarray] | None = None):
        """``arrays``: a tree saved by :meth:`to_arrays`, used instead of building one."""
        self.table = table
        self.tol = tol
        self._tree = self._build(vertices) if arrays is None else self._from_arrays(arrays)
        self.depth = self._depth(0)
        self._prepare()

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The tree as flat arrays (leaves concatenated with offsets), for a solution file."""
        t = self._tree
        return {"tree_h": t.h, "tree_g": t.g, "tree_left": t.left, "tree_right": t.right,
                "tree_leaf": np.concatenate(t.leaf).astype(np.int64) if t.leaf else np.zeros(0, int),
                "tree_leaf_offsets": _offsets([len(x) for x in t.leaf])}

    @staticmethod
    def _from_arrays(a: dict[str, np.ndarray]) -> _Tree:
        o = a["tree_leaf_offsets"]
        leaf = [np.asarray(a["tree_leaf"][o[i]:o[i + 1]], dtype=np.int64) for i in range(len(o) - 1)]
        return _Tree(np.asarray(a["tree_h"], dtype=float), np.asarray(a["tree_g"], dtype=float),
                     np.asarray(a["tree_left"], dtype=np.int64),
                     np.asarray(a["tree_right"], dtype=np.int64), leaf)

    def _prepare(self) -> None:
        """Plain-Python copies for single-point descent (numpy calls cost ~1 us each) and
        padded arrays for the batch leaf check."""
        t = self._tree
        self._n_regions = self.table.n_regions
        self._py_nodes = [(tuple(h), float(g), int(lft), int(rgt))
                          for h, g, lft, rgt in zip(t.h.tolist(), t.g, t.left, t.right)]
        self._py_leaf = [tuple(int(r) for r in leaf) for leaf in t.leaf]
        o, E, f = self.table.offsets, self.table.E.tolist(), self.table.f.tolist()
        self._py_rows = [tuple((tuple(E[i]), f[i] + self.table.tol) for i in range(o[r], o[r + 1]))
                         for r in range(self.table.n_regions)]
        width = max((len(leaf) for leaf in t.leaf), default=0)
        self._leaf_cands = np.full((len(t.leaf), max(width, 1)), OUTSIDE, dtype=np.int64)
        for node, leaf in enumerate(t.leaf):
            self._leaf_cands[node, :len(leaf)] = leaf
        self._E_pad, self._f_pad = self.table.padded()
        self._dot = _dot_fn(self.table.E.shape[1])

    def _contains_py(self, r: int, t: list[float]) -> bool:
        dot = self._dot
        for row, rhs in self._py_rows[r]:
            if dot(row, t) > rhs:
                return False
        return True

    def _hyperplanes(self) -> tuple[np.ndarray, np.ndarray]:
        rows = np.hstack([self.table.E, self.table.f[:, None]])
        rows /= np.linalg.norm(self.table.E, axis=1, keepdims=True)
        # a hyperplane and its reverse are the same test
        first = np.argmax(np.abs(rows[:, :-1]) > 1e-12, axis=1)
        sign = np.sign(rows[np.arange(len(rows)), first])
        rows *= sign[:, None]
        uniq = np.unique(np.round(rows, 10), axis=0)
        return uniq[:, :-1], uniq[:, -1]

    def _sides(self, vertices: list[np.ndarray | None], H: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(n_regions, n_hyperplanes): -1 left only, +1 right only, 0 both."""
        sides = np.zeros((self.table.n_regions, len(g)), dtype=np.int8)
        for r, V in enumerate(vertices):
            if V is None or len(V) == 0:
                continue
            s = V @ H.T - g
            sides[r] = np.where(s.max(axis=0) <= self.tol, -1,
                                np.where(s.min(axis=0) >= -self.tol, 1, 0))
        return sides

    def _build(self, vertices: list[np.ndarray | None]) -> _Tree:
        H, g = self._hyperplanes()
        sides = self._sides(vertices, H, g)
        hs, gs, left, right, leaf = [], [], [], [], []
        stack = [(np.arange(self.table.n_regions), None)]  # (regions, parent slot)
        while stack:
            regs, slot = stack.pop()
            node = len(hs)
            if slot is not None:
                (left if slot[1] == 0 else right)[slot[0]] = node
            hs.append(np.zeros(H.shape[1]))
            gs.append(0.0)
            left.append(-1)
            right.append(-1)
            leaf.append(np.zeros(0, dtype=np.int64))
            best = None
            if len(regs) > 1 and len(g):
                s = sides[regs]
                n_left = np.sum(s <= 0, axis=0)
                n_right = np.sum(s >= 0, axis=0)
                worst = np.maximum(n_left, n_right)
                j = int(np.argmin(worst))
                if worst[j] < len(regs):
                    best = j
            if best is None:
                leaf[node] = regs
                continue
            hs[node], gs[node] = H[best], g[best]
            s = sides[regs, best]
            stack.append((regs[s >= 0], (node, 1)))
            stack.append((regs[s <= 0], (node, 0)))
        return _Tree(np.array(hs).reshape(len(hs), H.shape[1]), np.array(gs),
                     np.array(left, dtype=np.int64), np.array(right, dtype=np.int64), leaf)

    def _depth(self, node: int) -> int:
        t = self._tree
        if t.left[node] < 0:
            return 0
        return 1 + max(self._depth(t.left[node]), self._depth(t.right[node]))

    @property
    def n_nodes(self) -> int:
        return len(self._tree.g)

    def locate_one(self, theta, hint: int = OUTSIDE) -> int:
        """Region of one parameter, ``-1`` outside; ``hint`` is tried before descending."""
        t = theta.tolist() if type(theta) is np.ndarray else [float(x) for x in theta]
        if 0 <= hint < self._n_regions and self._contains_py(hint, t):
            return int(hint)
        nodes, dot = self._py_nodes, self._dot
        node = 0
        while True:
            h, g, lft, rgt = nodes[node]
            if lft < 0:
                break
            node = lft if dot(h, t) <= g else rgt
        for r in self._py_leaf[node]:
            if self._contains_py(r, t):
                return r
        return OUTSIDE

    def locate(self, thetas: np.ndarray) -> np.ndarray:
        """Batch descent, level by level; then each point's leaf candidates are checked in full."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        t = self._tree
        node = np.zeros(len(thetas), dtype=np.int64)
        active = t.left[node] >= 0
        while np.any(active):
            i = np.nonzero(active)[0]
            n = node[i]
            go_left = np.einsum("ij,ij->i", t.h[n], thetas[i]) <= t.g[n]
            node[i] = np.where(go_left, t.left[n], t.right[n])
            active[i] = t.left[node[i]] >= 0
        out = np.full(len(thetas), OUTSIDE, dtype=np.int64)
        if self.table.n_regions == 0:
            return out
        for slot in range(self._leaf_cands.shape[1]):
            cand = self._leaf_cands[node, slot]
            todo = np.nonzero((out < 0) & (cand >= 0))[0]
            if len(todo) == 0:
                continue
            r = cand[todo]
            v = np.einsum("pij,pj->pi", self._E_pad[r], thetas[todo]) - self._f_pad[r]
            ok = v.max(axis=1) <= self.table.tol
            out[todo[ok]] = r[ok]
        return out


def facet_neighbours(table: RegionTable, vertices: list[np.ndarray | None],
                     centers: list[np.ndarray | None],
                     locate: Callable[[np.ndarray], np.ndarray], step: float) -> list[list[int]]:
    """For each region and each of its rows (facets), the region across that facet, -1 none.

    Computed once, at load: the point ``step`` (units of theta) past the facet's centre (the
    mean of the region's vertices on it; without vertices, the region's centre projected onto
    the facet's hyperplane) is located by ``locate`` (a batch locator, e.g. ``table.locate``).
    A facet on the boundary of the feasible set gets -1. In a partition that is not
    facet-to-facet a facet has several neighbours: this keeps the one across its centre."""
    E, f, o = table.E, table.f, table.offsets
    points = np.zeros_like(E)
    known = np.ones(len(f), dtype=bool)
    for r in range(table.n_regions):
        rows = slice(o[r], o[r + 1])
        V = vertices[r] if r < len(vertices) else None
        c = centers[r] if r < len(centers) else None
        if V is not None and len(V):
            gap = np.abs(V @ E[rows].T - f[rows])                # (vertices, rows)
            on = gap <= 1e-7 * (1.0 + np.abs(V).max())
            counts = on.sum(axis=0)
            points[rows] = (on.T.astype(float) @ V) / np.maximum(counts, 1)[:, None]
            known[rows] = counts > 0
        elif c is not None:
            points[rows] = c - (E[rows] @ c - f[rows])[:, None] * E[rows]
        else:
            known[rows] = False
    out = np.full(len(f), OUTSIDE, dtype=np.int64)
    if np.any(known):
        out[known] = locate(points[known] + step * E[known])
    owner = np.repeat(np.arange(table.n_regions), np.diff(o))
    out[out == owner] = OUTSIDE
    return [out[o[r]:o[r + 1]].tolist() for r in range(table.n_regions)]


class RegionWalk:
    """The explicit law's hot path for a control loop: start at the previous step's region and
    walk across the most violated facet, evaluating location and the affine law in one product.

    Region r is stored as one stacked matrix ``M_r = [E_r; 0; K_r]`` with ``c_r = [f_r; 1; -k_r]``
    (the zero rows pad the facet block to a multiple of ``ROW_BLOCK``), so ``v = M_r theta - c_r``
    gives in one numpy product both the facet residuals ``E_r theta - f_r`` (theta is inside when
    their maximum is <= ``tol``, the test of :meth:`RegionTable.contains`) and the optimiser
    ``z = K_r theta + k_r`` (the last rows of v; a padding row's residual is -1, never the
    largest unless theta is deep inside). ``argmax`` of the residuals is both the containment
    test and, on a miss, the facet to cross: the walk moves to the neighbour across it
    (:func:`facet_neighbours`), visiting at most ``max_steps`` regions. A region is returned only
    after its own test passed, so the walk never reports a wrong region; when it finds none (a
    boundary of the feasible set, a facet without a neighbour, a cycle, too many steps)
    :meth:`evaluate` answers ``fallback(theta)``: the caller's full locator (tree or table),
    so "outside" is exactly the full locator's answer."""

    #: OpenBLAS's gemv works on blocks of 4 rows: with the K rows starting on a block boundary,
    #: z is bitwise the z of ``K_r @ theta + k_r`` (tests/test_mpqp.py checks it). Except for a
    #: single optimiser row, which numpy computes as a dot product: then z is computed apart.
    ROW_BLOCK = 4

    def __init__(self, table: RegionTable, K: np.ndarray, k: np.ndarray,
                 neighbours: list[list[int]], max_steps: int = 16,
                 fallback: Callable[[np.ndarray], tuple] | None = None,
                 vertices: list[np.ndarray | None] | None = None):
        """``fallback(theta) -> (z, region)``: the answer when the walk finds no region (or no
        hint is given); default (None, -1), i.e. "not found by the walk". ``vertices`` (per
        region, or None) bound each region, which the plain-float hint check of :meth:`law`
        needs (:func:`float_laws`); without them :meth:`law` uses the stacked products only."""
        self.tol = table.tol
        self.max_steps = int(max_steps)
        self.n_regions = table.n_regions
        self.neighbours = neighbours
        self.fallback = fallback or _not_found
        o, d = table.offsets, table.E.shape[1]
        self._data = []
        for r in range(self.n_regions):
            m = int(o[r + 1] - o[r])
            mp = -(-m // self.ROW_BLOCK) * self.ROW_BLOCK
            M = np.zeros((mp + K.shape[1], d))
            c = np.ones(mp + K.shape[1])
            M[:m], c[:m] = table.E[o[r]:o[r + 1]], table.f[o[r]:o[r + 1]]
            M[mp:], c[mp:] = K[r], -k[r]
            apart = (K[r], k[r]) if K.shape[1] == 1 else None
            self._data.append((M, c, mp, list(neighbours[r]) + [OUTSIDE] * (mp - m), apart))
        self._floats = float_laws(table, vertices, K, k) if vertices is not None else \
            [None] * self.n_regions
        #: ``evaluate(theta, hint) -> (z, region)``: the walk by stacked products only, found
        #: by walking from region ``hint`` (theta a float ndarray (d,)), else ``fallback(theta)``
        self.evaluate = self._stacked()

    def with_fallback(self, fallback: Callable[[np.ndarray], tuple]) -> "RegionWalk":
        """The same walk (shared arrays) answering ``fallback(theta)`` when it finds no region."""
        other = copy.copy(self)
        other.fallback = fallback
        other.evaluate = other._stacked()
        return other

    def lists(self, fallback: Callable[[np.ndarray], tuple] | None = None
              ) -> Callable[[np.ndarray, int], tuple]:
        """:meth:`evaluate` (with ``fallback``, default this walk's) answering z as a float list
        (``fallback``'s z is converted): the same region and z values, in fewer numpy calls for
        a caller that works on floats (the residuals go to Python in one ``tolist``, their
        maximum taken there; a numpy call costs microseconds with cold caches)."""
        fallback = fallback or self.fallback

        def listed(theta: np.ndarray) -> tuple[list[float] | None, int]:
            z, region = fallback(theta)
            return (None if z is None else np.asarray(z).tolist()), region
        return self._listed_walk(listed)

    def _stacked(self) -> Callable[[np.ndarray, int], tuple]:
        """:meth:`evaluate` for this walk's fallback: a closure over local names (no attribute
        look-ups), the hint's test written out so that a hit calls nothing and sets up no loop
        (the explicit law's hot path: benchmarks/explicit_speed.py)."""
        data, tol, steps, n, fallback = (self._data, self.tol, self.max_steps, self.n_regions,
                                         self.fallback)

        def walk(theta: np.ndarray, r: int) -> tuple[np.ndarray | None, int]:
            for _ in range(steps - 1):
                if r < 0:
                    break
                M, c, m, nb, apart = data[r]
                v = M.dot(theta) - c
                i = v[:m].argmax()
                if v[i] <= tol:
                    return (v[m:] if apart is None else apart[0].dot(theta) + apart[1]), r
                r = nb[i]
            return fallback(theta)

        def evaluate(theta: np.ndarray, hint: int) -> tuple[np.ndarray | None, int]:
            """(z, region) found by walking from region ``hint``, else ``fallback(theta)``.
            ``theta``: a float ndarray (d,). One product per region visited."""
            if not 0 <= hint < n:
                return fallback(theta)
            M, c, m, nb, apart = data[hint]
            v = M.dot(theta) - c
            i = v[:m].argmax()
            if v[i] <= tol:
                return (v[m:] if apart is None else apart[0].dot(theta) + apart[1]), hint
            return walk(theta, nb[i])
        return evaluate

    def _listed_walk(self, fallback: Callable[[np.ndarray], tuple]
                     ) -> Callable[[np.ndarray, int], tuple]:
        """The walk of :meth:`_stacked` answering z as a float list (``fallback``'s z too): the residuals go to
        Python in one ``tolist`` and their maximum is taken there (the first of the largest,
        as ``argmax``), the same regions and z values."""
        data, tol, steps, n = self._data, self.tol, self.max_steps, self.n_regions

        def visit(theta: np.ndarray, r: int) -> tuple[list[float] | None, int]:
            """(z, r) when theta is in region r, else (None, the neighbour to walk to)."""
            M, c, m, nb, apart = data[r]
            v = (M.dot(theta) - c).tolist()
            head = v[:m]
            top = max(head)
            if top <= tol:
                return (v[m:] if apart is None else
                        (apart[0].dot(theta) + apart[1]).tolist()), r
            return None, nb[head.index(top)]

        def evaluate(theta: np.ndarray, hint: int) -> tuple[list[float] | None, int]:
            r = hint if 0 <= hint < n else OUTSIDE
            for _ in range(steps):
                if r < 0:
                    break
                z, r_next = visit(theta, r)
                if z is not None:
                    return z, r
                r = r_next
            return fallback(theta)
        return evaluate

    def law(self, fallback: Callable[[np.ndarray], tuple] | None = None
            ) -> Callable[[np.ndarray, int], tuple]:
        """The control loop's law, ``law(theta, hint) -> (z, region)``: always the region of
        :meth:`evaluate` (with ``fallback``, default this walk's), and its z up to rounding.

        On the hint region it first tries the plain-float law of :func:`float_laws` where the
        region has one: when its test certifies theta inside, it returns z computed in floats
        (no residual array built); when not (a facet violated, or within its rounding margin
        of the tolerance), the stacked products decide (:meth:`evaluate`). Without float laws
        (d > 3, as the autopilot's) the law is :meth:`evaluate` itself, z bitwise
        ``K_r @ theta + k_r``. ``theta``: a float ndarray (d,)."""
        stacked = (self if fallback is None else self.with_fallback(fallback)).evaluate
        floats, n = self._floats, self.n_regions
        if all(fast is None for fast in floats):
            return stacked

        def law(theta: np.ndarray, hint: int) -> tuple[np.ndarray | None, int]:
            if 0 <= hint < n:
                fast = floats[hint]
                if fast is not None:
                    z = fast(theta.tolist())
                    if z is not None:
                        return z, hint
            return stacked(theta, hint)
        return law


#: Where a region has at most FLOAT_MAX_D parameters, rows x (d + 1) <= FLOAT_FACET_TERMS and
#: n_z x (d + 1) <= FLOAT_Z_TERMS, its hint test and z are computed in plain Python floats
#: (:func:`float_laws`): one ``np.array`` call instead of four numpy calls; measured in
#: docs/mpqp.md. At d = 4 the stacked product is as fast and a failed float test only adds to
#: a miss, so none is generated there.
FLOAT_MAX_D = 3
FLOAT_FACET_TERMS = 24
FLOAT_Z_TERMS = 40


def float_laws(table: RegionTable, vertices: list[np.ndarray | None], K: np.ndarray,
               k: np.ndarray, max_d: int = FLOAT_MAX_D
               ) -> list[Callable[[list], np.ndarray | None] | None]:
    """Per region r, a generated function ``law_r(t) -> z or None`` (t: theta as a list of
    floats) that returns ``z = K_r theta + k_r`` only where the stacked product's test
    ``E_r theta - f_r <= tol`` holds, else None; or no function (None in the list: more than
    ``max_d`` parameters, too many terms for plain floats to pay, or no vertices to bound r).

    The test is ``e_j . t <= g_j`` facet by facet with ``g_j = f_j + tol - margin_r``. The
    margin covers both roundings: a dot product of d terms and a subtraction, in any order and
    with or without fused multiply-adds, are within ``(d + 1) u S`` of the exact value (u the
    unit roundoff, ``S = sum_i |e_ji| |theta_i| + |f_j|``; Higham, Accuracy and Stability of
    Numerical Algorithms, sec. 3.1), and theta passes every facet only inside region r grown by
    ``tol``, where ``|theta_i| <= B_i`` (the vertices' bound plus 1). So a z here implies
    numpy's test passes (the same region); theta within the margin of a facet's tolerance gets
    None and goes to the stacked product, which decides as before, as does a NaN (no
    comparison holds). z is summed left to right, ``((K_r0 t0 + K_r1 t1) + ...) + k_r``: it
    differs from numpy's ``K_r @ theta + k_r`` by rounding only, within ``(d + 1) u`` times
    ``sum |K_r| |theta| + |k_r|``. Generated source: one ``if`` per facet and one expression
    per entry of z, the coefficients as literals (``repr`` round-trips a float exactly)."""
    d, nz = table.E.shape[1], K.shape[1]
    if d > max_d or nz * (d + 1) > FLOAT_Z_TERMS:
        return [None] * table.n_regions
    u = np.finfo(float).eps / 2
    src, names = [], []
    for r in range(table.n_regions):
        a, b = table.offsets[r], table.offsets[r + 1]
        V = vertices[r] if r < len(vertices) else None
        if V is None or len(V) == 0 or (b - a) * (d + 1) > FLOAT_FACET_TERMS:
            names.append(None)
            continue
        E, f = table.E[a:b], table.f[a:b]
        bound = np.abs(V).max(axis=0) + 1.0
        scale = float((np.abs(E) @ bound + np.abs(f)).max()) + table.tol
        margin = 4.0 * (d + 2) * u * scale
        lines = [f"def _r{r}(t):", f"    {', '.join(f't{i}' for i in range(d))}, = t"]
        for e, g in zip(E.tolist(), (f + table.tol - margin).tolist()):
            lines.append(f"    if not {_affine(e, None)} <= {g!r}:\n        return None")
        z = ", ".join(_affine(row, c) for row, c in zip(K[r].tolist(), k[r].tolist()))
        lines.append(f"    return _array([{z}], _float)")
        src.append("\n".join(lines))
        names.append(f"_r{r}")
    space: dict = {"_array": np.array, "_float": float}
    exec(compile("\n\n".join(src), "<float_laws>", "exec"), space)
    return [space[name] if name else None for name in names]


def _affine(row: list[float], const: float | None) -> str:
    """``row . t (+ const)`` as Python source, the floats as exact literals."""
    terms = " + ".join(f"{c!r} * t{i}" for i, c in enumerate(row))
    return terms if const is None else f"{terms} + {const!r}"


def _not_found(theta: np.ndarray) -> tuple[None, int]:
    return None, OUTSIDE
