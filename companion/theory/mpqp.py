"""Multi-parametric quadratic programming (mp-QP): the explicit solution of a parametric QP.

Problem (PPOPT's form, so problems can be exchanged), theta in R^d the parameter, z in R^n:

    minimise_z   1/2 z'Q z + theta'H'z + c'z
    subject to   A z <= b + F theta                       (m constraints)
                 A_t theta <= b_t                         (the parameter set, bounded)

with Q symmetric positive definite (strictly convex). For an active set S satisfying LICQ
(rows A_S linearly independent) the KKT conditions (thesis sec. 3.4, appendix A.4)

    Q z + H theta + c + A_S' lambda = 0,     A_S z = b_S + F_S theta

give the multipliers and the optimiser as affine functions of theta, with M = A_S Q^-1 A_S':

    lambda(theta) = L theta + l,   L = -M^-1 (F_S + A_S Q^-1 H),   l = -M^-1 (b_S + A_S Q^-1 c)
    z(theta)      = K theta + k,   K = -Q^-1 (H + A_S' L),         k = -Q^-1 (c + A_S' l)

valid on the critical region CR_S = {theta : A_j z(theta) <= b_j + F_j theta (j not in S),
lambda(theta) >= 0, A_t theta <= b_t}, stored as E theta <= f with only its facets kept.

Public API (stable)::

    problem = Problem(Q=..., H=..., c=..., A=..., b=..., F=..., A_t=..., b_t=...)
    problem = Problem.load("PROBLEM.npz")           # arrays named exactly so; errors name them
    sol = solve(problem)                             # -> Solution
    sol.regions[r]                                   # Region: E, f, K, k, L, l, active, bounding
    sol.locate(theta, hint=-1) -> int                # region index, -1 outside
    sol.evaluate(theta) -> ndarray | None            # optimiser z, None outside
    sol.locate_batch(thetas), sol.evaluate_batch(thetas)   # vectorised; NaN rows outside
    sol.tree                                         # HyperplaneTree (point_location.py)
    sol.save("SOLUTION.npz"); Solution.load(...)     # numpy only, records problem.digest()
    OnlineQP(problem, solver="daqp"|"piqp").solve(theta) -> ndarray | None   # the QP at theta

Algorithm: active-set graph exploration with geometric fall-back ("facet stepping").

1. Pre-processing: rows of A with negligible norm are dropped (or, if F_i is not negligible, moved
   to the parameter set as -F_i theta <= b_i); rows are scaled to unit norm and exact duplicates
   removed; indices reported in regions always refer to the caller's rows.
2. Start from a generic point near the Chebyshev centre of the feasible (z, theta) set; solve the
   QP there (daqp, dual active set, exact active set) and build its critical region.
3. For each facet of a region (found from its vertices, scipy's Qhull half-space intersection, or
   by LPs when Qhull fails or d > QHULL_MAX_DIM = 8: all of a region's rows in one block-diagonal
   LP, :func:`_facet_balls`), cross it: a facet from primal constraint j suggests the active
   set S + {j}, a facet from lambda_j = 0 suggests S - {j}. If that set satisfies LICQ and its
   region is full-dimensional, the facet is shared whole by both regions (on the facet both sets
   give the same z and lambda_j = 0), so this step is exact. Otherwise (LICQ fails, several
   constraints give the same facet hyperplane, or the suggested region is not full-dimensional)
   step a small distance past the facet centre, solve the QP there and, among strongly active
   plus any subset of weakly active constraints (degeneracy), take an LICQ set whose region
   holds the point. A step landing outside the parameter set or on an infeasible QP marks the
   boundary of the feasible parameter set.
4. Regions whose Chebyshev radius is below ``radius_tol`` are not regions (lower-dimensional);
   a candidate whose Chebyshev centre lies in a known region is a duplicate (degenerate active
   sets describing the same region) and is dropped. Regions with the same active set are never
   split and nothing is merged, so the count is the number of full-dimensional critical regions.
5. Coverage: ``coverage_samples`` seeded uniform samples of the parameter set are solved online;
   feasible samples outside every region restart the exploration there (repairing holes left by
   non facet-to-facet degeneracies); counts are in ``Solution.stats`` (samples, feasible,
   covered, repairs, seed, qp_solves, fallback_steps, active_sets_tried) and the covered
   fraction is ``Solution.coverage``.

LPs use scipy's HiGHS, QPs daqp. Tolerances are absolute, in the units of theta after rows are
scaled to unit norm.
"""
from __future__ import annotations

import hashlib
import itertools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .point_location import OUTSIDE, HyperplaneTree, RegionTable, RegionWalk, facet_neighbours

PROBLEM_ARRAYS = ("Q", "H", "c", "A", "b", "F", "A_t", "b_t")
SOLUTION_FORMAT = "mpflight-mpqp-solution"
SOLUTION_VERSION = 1

_PRIMAL, _DUAL, _THETA = 0, 1, 2
#: above this many parameters facets come from LPs, not vertices (a box alone has 2^d of them)
QHULL_MAX_DIM = 8


class MpqpError(ValueError):
    """An mp-QP that cannot be solved or a file that cannot be used; the message names the array."""


def load_array_file(path: str | Path):
    """np.load without pickles; an unreadable file is an MpqpError naming it."""
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        suffix = Path(path).suffix or "array"
        raise MpqpError(f"{path}: not a readable {suffix} file ({exc})") from None


# ----------------------------------------------------------------------------------------------
# Problem
# ----------------------------------------------------------------------------------------------

@dataclass
class Problem:
    """min 1/2 z'Qz + theta'H'z + c'z  s.t.  A z <= b + F theta,  A_t theta <= b_t.

    Shapes: Q (n, n), H (n, d), c (n,), A (m, n), b (m,), F (m, d), A_t (p, d), b_t (p,).
    Validation errors name the matrix and say why."""

    Q: np.ndarray
    H: np.ndarray
    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    F: np.ndarray
    A_t: np.ndarray
    b_t: np.ndarray

    def __post_init__(self) -> None:
        for name in PROBLEM_ARRAYS:
            try:
                arr = np.array(getattr(self, name), dtype=float)
            except (TypeError, ValueError) as exc:
                raise MpqpError(f"array {name}: not numeric ({exc})") from None
            if not np.all(np.isfinite(arr)):
                raise MpqpError(f"array {name}: has non-finite entries")
            setattr(self, name, arr)
        for name in ("c", "b", "b_t"):
            if getattr(self, name).ndim != 1:
                raise MpqpError(f"array {name}: must be one-dimensional, got shape "
                                f"{getattr(self, name).shape}")
        for name in ("Q", "H", "A", "F", "A_t"):
            if getattr(self, name).ndim != 2:
                raise MpqpError(f"array {name}: must be two-dimensional, got shape "
                                f"{getattr(self, name).shape}")
        n, d, m, p = self.Q.shape[0], self.H.shape[1], self.A.shape[0], self.A_t.shape[0]
        expected = {"Q": (n, n), "H": (n, d), "c": (n,), "A": (m, n), "b": (m,),
                    "F": (m, d), "A_t": (p, d), "b_t": (p,)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise MpqpError(f"array {name}: shape {getattr(self, name).shape}, expected {shape} "
                                f"(n={n} from Q, d={d} from H, m={m} from A, p={p} from A_t)")
        if n == 0 or d == 0:
            raise MpqpError("array Q/H: need at least one decision variable and one parameter")
        if np.max(np.abs(self.Q - self.Q.T)) > 1e-9 * max(1.0, np.max(np.abs(self.Q))):
            raise MpqpError("array Q: not symmetric")
        self.Q = 0.5 * (self.Q + self.Q.T)
        try:
            np.linalg.cholesky(self.Q)
        except np.linalg.LinAlgError:
            raise MpqpError("array Q: not positive definite (the mp-QP must be strictly convex)") from None

    @property
    def n_z(self) -> int:
        return self.Q.shape[0]

    @property
    def n_theta(self) -> int:
        return self.H.shape[1]

    @property
    def n_constraints(self) -> int:
        return self.A.shape[0]

    def digest(self) -> str:
        """sha256 over the eight arrays (name, shape, float64 little-endian bytes, in order)."""
        h = hashlib.sha256()
        for name in PROBLEM_ARRAYS:
            arr = np.ascontiguousarray(getattr(self, name), dtype="<f8")
            h.update(name.encode() + repr(arr.shape).encode() + arr.tobytes())
        return h.hexdigest()

    def save(self, path: str | Path) -> None:
        np.savez(path, **{name: getattr(self, name) for name in PROBLEM_ARRAYS})

    @classmethod
    def load(cls, path: str | Path) -> "Problem":
        """Read a PROBLEM.npz holding exactly the arrays A, b, c, H, Q, A_t, b_t, F."""
        with load_array_file(path) as data:
            missing = [n for n in PROBLEM_ARRAYS if n not in data.files]
            extra = [n for n in data.files if n not in PROBLEM_ARRAYS]
            if missing:
                raise MpqpError(f"{path}: missing array(s) {', '.join(missing)}")
            if extra:
                raise MpqpError(f"{path}: unexpected array(s) {', '.join(extra)} "
                                f"(expected exactly {', '.join(PROBLEM_ARRAYS)})")
            arrays = {n: data[n] for n in PROBLEM_ARRAYS}
        try:
            return cls(**arrays)
        except MpqpError as exc:
            raise MpqpError(f"{path}: {exc}") from None

    def in_parameter_set(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(self.A_t @ theta <= self.b_t + tol))


class OnlineQP:
    """The QP at a fixed theta, solved online: the reference for the explicit law.

    ``solve(theta)`` returns z (n,) or None when theta is outside the parameter set or the QP is
    infeasible; ``multipliers`` holds the last solution's lambda (m,) (daqp only). With
    ``parameter_set=False`` the QP is solved for any theta (A_t, b_t ignored)."""

    def __init__(self, problem: Problem, solver: str = "daqp", tol: float = 1e-10,
                 parameter_set: bool = True):
        if solver not in ("daqp", "piqp"):
            raise MpqpError(f"unknown QP solver {solver!r} (daqp or piqp)")
        self.problem, self.solver, self.tol = problem, solver, tol
        self.parameter_set = parameter_set
        self.multipliers: np.ndarray | None = None
        p = problem
        if solver == "daqp":
            import daqp
            self._daqp = daqp
            self._Q = np.ascontiguousarray(p.Q)
            self._A = np.ascontiguousarray(p.A)
            self._blower = np.full(p.n_constraints, -1e30)
            self._sense = np.zeros(p.n_constraints, dtype=np.int32)
        else:
            import piqp
            self._piqp = piqp
            self._solver = piqp.DenseSolver()
            st = self._solver.settings
            st.eps_abs = st.eps_rel = 1e-10
            st.check_duality_gap = True     # without it the optimiser can be off by 1e-4
            st.eps_duality_gap_abs = st.eps_duality_gap_rel = 1e-12
            self._solver.setup(P=np.asfortranarray(p.Q), c=p.c.copy(),
                               G=np.asfortranarray(p.A) if p.n_constraints else None,
                               h_u=p.b.copy() if p.n_constraints else None)

    def solve(self, theta: np.ndarray) -> np.ndarray | None:
        p = self.problem
        theta = np.asarray(theta, dtype=float)
        if self.parameter_set and not p.in_parameter_set(theta, self.tol):
            return None
        f = p.H @ theta + p.c
        bu = p.b + p.F @ theta
        if self.solver == "daqp":
            x, _, flag, info = self._daqp.solve(self._Q, f, self._A, bu, self._blower, self._sense,
                                                primal_tol=1e-10)
            if flag < 1:
                return None
            self.multipliers = np.asarray(info["lam"])
            return np.asarray(x)
        if p.n_constraints:
            self._solver.update(c=f, h_u=bu)
        else:
            self._solver.update(c=f)
        status = self._solver.solve()
        if status != self._piqp.PIQP_SOLVED:
            return None
        return np.array(self._solver.result.x)


# ----------------------------------------------------------------------------------------------
# Solution
# ----------------------------------------------------------------------------------------------

@dataclass
class Region:
    """A critical region {theta : E theta <= f} with z = K theta + k, lambda_S = L theta + l.

    ``active``: the optimal active set S (caller's constraint indices, sorted; L, l rows follow
    it). ``bounding``: per row of E the constraint whose primal (j not in S) or dual (j in S)
    condition gives that facet; rows of the parameter set are numbered m + t (m = rows of A).
    ``vertices``: (n_vertices, d) or None. ``center``, ``radius``: a ball inside the region (the
    Chebyshev ball when an LP found it, else about the vertex centroid or a chord midpoint)."""

    E: np.ndarray
    f: np.ndarray
    K: np.ndarray
    k: np.ndarray
    L: np.ndarray
    l: np.ndarray
    active: tuple[int, ...]
    bounding: tuple[int, ...]
    vertices: np.ndarray | None = None
    center: np.ndarray | None = None
    radius: float = 0.0

    def contains(self, theta: np.ndarray, tol: float = 1e-8) -> bool:
        return bool(np.all(self.E @ theta <= self.f + tol))

    def optimiser(self, theta: np.ndarray) -> np.ndarray:
        return self.K @ theta + self.k


@dataclass
class Solution:
    """The explicit solution: regions, the hash of the problem they solve, build statistics."""

    regions: list[Region]
    problem_hash: str
    n_theta: int
    n_z: int
    seconds: float = 0.0
    stats: dict = field(default_factory=dict)
    tol: float = 1e-8

    def __post_init__(self) -> None:
        self.table = RegionTable.from_lists([r.E for r in self.regions], [r.f for r in self.regions],
                                            tol=self.tol, n_theta=self.n_theta)
        R = len(self.regions)
        self._K = np.array([r.K for r in self.regions]).reshape(R, self.n_z, self.n_theta)
        self._k = np.array([r.k for r in self.regions]).reshape(R, self.n_z)
        self._tree: HyperplaneTree | None = None
        self._tree_arrays: dict[str, np.ndarray] | None = None
        self._Kk = list(zip(self._K, self._k))
        self._walk: RegionWalk | None = None

    @property
    def coverage(self) -> float:
        """Fraction of the seeded feasible samples (``stats``) that lie in a region."""
        feasible = self.stats.get("feasible", 0.0)
        return 1.0 if feasible == 0 else self.stats.get("covered", 0.0) / feasible

    @property
    def tree(self) -> HyperplaneTree:
        if self._tree is None:
            self._tree = HyperplaneTree(self.table, [r.vertices for r in self.regions],
                                        arrays=self._tree_arrays)
        return self._tree

    @property
    def walk(self) -> RegionWalk:
        """The hinted hot path (:class:`RegionWalk`), built on first use: the facet neighbours
        are located once, with the tree when it exists or is saved, else the table."""
        if self._walk is None:
            if self._tree is not None or self._tree_arrays is not None or len(self.table.f) > 4000:
                locate = self.tree.locate
            else:
                locate = self.table.locate
            pts = [r.vertices if r.vertices is not None else r.center for r in self.regions]
            scale = max((float(np.abs(p).max()) for p in pts if p is not None and np.size(p)),
                        default=1.0)
            neighbours = facet_neighbours(self.table, [r.vertices for r in self.regions],
                                          [r.center for r in self.regions], locate,
                                          step=1e-6 * max(scale, 1.0))
            self._walk = RegionWalk(self.table, self._K, self._k, neighbours,
                                    vertices=[r.vertices for r in self.regions])
            self._walk_law = self._walk.law()
        return self._walk

    def hinted(self, method: str = "tree"):
        """The explicit law for a control loop, ``law(theta, hint) -> (z, region)``, (None, -1)
        outside: the walk from ``hint`` (:attr:`walk`), the full ``method`` search when it finds
        no region. What :meth:`evaluate_region` does, one Python call shorter."""
        def full(theta: np.ndarray) -> tuple[np.ndarray | None, int]:
            return self.evaluate_region(theta, OUTSIDE, method)
        return self.walk.law(full)

    def locate(self, theta: np.ndarray, hint: int = OUTSIDE, method: str = "tree") -> int:
        """Region of one parameter, -1 outside; method tree or table. With a ``hint`` (the
        previous step's region) the walk from it is tried first (:attr:`walk`)."""
        return self.evaluate_region(theta, hint, method, need_z=False)[1]

    def evaluate(self, theta: np.ndarray, hint: int = OUTSIDE,
                 method: str = "tree") -> np.ndarray | None:
        return self.evaluate_region(theta, hint, method)[0]

    def evaluate_region(self, theta: np.ndarray, hint: int = OUTSIDE, method: str = "tree",
                        need_z: bool = True) -> tuple[np.ndarray | None, int]:
        """(z, region) for one parameter; pass the region back as the next call's ``hint``, as a
        control loop does. (None, -1) outside. The online hot path: a hint goes to the walk
        (one stacked product per region visited, z included); only when the walk finds no
        region does ``method`` (the tree or the table scan) decide."""
        if type(theta) is not np.ndarray:
            theta = np.asarray(theta, dtype=float)
        if hint >= 0:
            if self._walk is None:
                _ = self.walk       # builds the walk and its law
            found = self._walk_law(theta, hint)
            if found[1] >= 0:
                return found
        if method == "tree":
            r = (self._tree or self.tree).locate_one(theta)
        else:
            r = self.table.locate_one(theta)
        if r < 0:
            return None, OUTSIDE
        if not need_z:
            return None, r
        K, k = self._Kk[r]
        return K.dot(theta) + k, r

    def locate_batch(self, thetas: np.ndarray, method: str = "tree") -> np.ndarray:
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        return self.tree.locate(thetas) if method == "tree" else self.table.locate(thetas)

    def evaluate_batch(self, thetas: np.ndarray, method: str = "tree") -> np.ndarray:
        """(n_points, n_z) optimisers; NaN rows for parameters outside every region."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        if thetas.shape[1] != self.n_theta:
            raise MpqpError(f"theta has {thetas.shape[1]} columns, the solution {self.n_theta}")
        idx = self.locate_batch(thetas, method)
        out = np.full((len(thetas), self.n_z), np.nan)
        ok = idx >= 0
        out[ok] = np.einsum("pij,pj->pi", self._K[idx[ok]], thetas[ok]) + self._k[idx[ok]]
        return out

    # -- file -------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """npz: ragged per-region arrays concatenated with ``*_offsets`` (numpy only to load),
        and the hyperplane tree (built here if not yet), so loading never rebuilds it."""
        rs = self.regions
        d = self.n_theta

        def cat(arrs, width=None):
            arrs = list(arrs)
            if not arrs:
                return np.zeros((0,) if width is None else (0, width))
            return np.concatenate(arrs) if width is None else np.vstack(arrs)

        def offs(sizes):
            o = np.zeros(len(sizes) + 1, dtype=np.int64)
            np.cumsum(sizes, out=o[1:])
            return o

        verts = [r.vertices if r.vertices is not None else np.zeros((0, d)) for r in rs]
        np.savez_compressed(
            path, format=np.str_(SOLUTION_FORMAT), version=np.int64(SOLUTION_VERSION),
            problem_hash=np.str_(self.problem_hash), n_theta=np.int64(d), n_z=np.int64(self.n_z),
            seconds=np.float64(self.seconds), tol=np.float64(self.tol),
            stats_keys=np.array(sorted(self.stats), dtype=np.str_),
            stats_values=np.array([float(self.stats[k]) for k in sorted(self.stats)]),
            E=cat((r.E for r in rs), d), f=cat(r.f for r in rs),
            bounding=cat(np.array(r.bounding, dtype=np.int64) for r in rs).astype(np.int64),
            row_offsets=offs([len(r.f) for r in rs]),
            K=np.array([r.K for r in rs]).reshape(len(rs), self.n_z, d),
            k=np.array([r.k for r in rs]).reshape(len(rs), self.n_z),
            active=cat(np.array(r.active, dtype=np.int64) for r in rs).astype(np.int64),
            L=cat((r.L for r in rs), d), l=cat(r.l for r in rs),
            active_offsets=offs([len(r.active) for r in rs]),
            vertices=cat(verts, d), vertex_offsets=offs([len(v) for v in verts]),
            has_vertices=np.array([r.vertices is not None for r in rs]),
            centers=np.array([r.center for r in rs]).reshape(len(rs), d),
            radii=np.array([r.radius for r in rs]), **self.tree.to_arrays())

    @classmethod
    def load(cls, path: str | Path) -> "Solution":
        with load_array_file(path) as data:
            if "format" not in data.files or str(data["format"]) != SOLUTION_FORMAT:
                raise MpqpError(f"{path}: not an mp-QP solution file (array 'format' is not "
                                f"{SOLUTION_FORMAT!r})")
            if int(data["version"]) != SOLUTION_VERSION:
                raise MpqpError(f"{path}: solution version {int(data['version'])}, "
                                f"this reader knows {SOLUTION_VERSION}")
            a = {k: data[k] for k in data.files}
        ro, ao, vo = a["row_offsets"], a["active_offsets"], a["vertex_offsets"]
        regions = []
        for r in range(len(ro) - 1):
            rows, act = slice(ro[r], ro[r + 1]), slice(ao[r], ao[r + 1])
            regions.append(Region(
                E=a["E"][rows], f=a["f"][rows], K=a["K"][r], k=a["k"][r], L=a["L"][act],
                l=a["l"][act], active=tuple(int(i) for i in a["active"][act]),
                bounding=tuple(int(i) for i in a["bounding"][rows]),
                vertices=a["vertices"][vo[r]:vo[r + 1]] if a["has_vertices"][r] else None,
                center=a["centers"][r], radius=float(a["radii"][r])))
        stats = dict(zip((str(k) for k in a["stats_keys"]), a["stats_values"].tolist()))
        sol = cls(regions, str(a["problem_hash"]), int(a["n_theta"]), int(a["n_z"]),
                  float(a["seconds"]), stats, float(a["tol"]))
        if "tree_h" in a:
            sol._tree_arrays = {k: v for k, v in a.items() if k.startswith("tree_")}
        return sol


# ----------------------------------------------------------------------------------------------
# The solver
# ----------------------------------------------------------------------------------------------

@dataclass
class _Facet:
    normal: np.ndarray     # unit outward normal
    offset: float
    center: np.ndarray     # a point in the facet's relative interior
    tags: list[tuple[int, int]]   # (kind, internal index) of every row giving this hyperplane


@dataclass
class _Cand:
    S: tuple[int, ...]
    K: np.ndarray
    k: np.ndarray
    L: np.ndarray
    l: np.ndarray
    E: np.ndarray          # all (normalised) rows, redundant ones included
    f: np.ndarray
    tags: list[tuple[int, int]]
    center: np.ndarray
    radius: float
    facets: list[_Facet] = field(default_factory=list)
    vertices: np.ndarray | None = None


def _chord_midpoint(E: np.ndarray, f: np.ndarray, start: np.ndarray, direction: np.ndarray):
    """Midpoint p of the chord of {E x <= f} from ``start`` along ``direction`` and the radius
    of the largest ball about p inside (rows of E unit norm): (p, r), r < 0 if none."""
    along = E @ direction
    room = f - E @ start
    ahead = along > 1e-12
    if not np.any(ahead):
        return None, -1.0
    p = start + 0.5 * float(np.min(room[ahead] / along[ahead])) * direction
    return p, float(np.min(f - E @ p))


def _chebyshev(E: np.ndarray, f: np.ndarray, cap: float, eq: tuple | None = None):
    """Largest ball {||x - c|| <= r} in {E x <= f} (rows of E unit norm), r capped at ``cap``;
    optional equality (a, b): a x = b. Returns (c, r) or (None, -1) if empty/failed."""
    from scipy.optimize import linprog
    d = E.shape[1]
    cost = np.zeros(d + 1)
    cost[-1] = -1.0
    A_ub = np.hstack([E, np.ones((len(E), 1))])
    kw = {}
    if eq is not None:
        kw = {"A_eq": np.append(eq[0], 0.0)[None, :], "b_eq": np.array([eq[1]])}
    res = linprog(cost, A_ub=A_ub, b_ub=f, bounds=[(None, None)] * d + [(None, cap)],
                  method="highs", options={"presolve": False}, **kw)
    if res.status != 0:
        return None, -1.0
    return res.x[:d], float(res.x[-1])


def _facet_balls(E: np.ndarray, f: np.ndarray, cap: float):
    """Per row u of {E x <= f} (rows unit norm), the largest ball of its facet: (C, R), C (m, d)
    the centres, R (m,) the radii, from

        max r_u  s.t.  E_j x_u + r_u <= f_j  (j != u),  e_u x_u = f_u,  r_u <= cap,

    r_u < 0 when the hyperplane misses the polytope (row u redundant) and about 0 when the facet
    is lower-dimensional. The m LPs share no variable, so they are solved as one: the variables
    (x_u, r_u) stacked, the constraints block-diagonal, the cost -sum_u r_u, whose optimum has
    every block at its own optimum (the radii are those of the m LPs; a centre may be another
    point of the same ball's optimal face). One HiGHS call instead of m: on the autopilot's
    9-parameter regions (about 38 rows) scipy's ``linprog`` spends about 2 ms of Python per call
    against 0.35 ms in HiGHS, and the longitudinal build went from 7.2-8.3 to 1.9-2.2 s. Returns None
    if HiGHS reports no optimum (the caller then solves the rows one by one)."""
    from scipy.optimize import linprog
    from scipy.sparse import block_diag
    m, d = E.shape
    n = d + 1
    blocks = [np.hstack([np.delete(E, u, axis=0), np.ones((m - 1, 1))]) for u in range(m)]
    A_ub = block_diag(blocks, format="csc")
    b_ub = np.concatenate([np.delete(f, u) for u in range(m)])
    A_eq = block_diag([np.append(E[u], 0.0)[None, :] for u in range(m)], format="csc")
    cost = np.zeros(m * n)
    cost[d::n] = -1.0
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=f,
                  bounds=([(None, None)] * d + [(None, cap)]) * m, method="highs",
                  options={"presolve": False})
    if res.status != 0:
        return None
    X = res.x.reshape(m, n)
    return X[:, :d], X[:, d]


class _Explorer:
    def __init__(self, problem: Problem, radius_tol: float, seed: int):
        self.p = problem
        self.radius_tol = radius_tol
        self.rng = np.random.default_rng(seed)
        self._preprocess()
        self.Qi = np.linalg.inv(problem.Q)
        self.QiH = self.Qi @ problem.H
        self.Qic = self.Qi @ problem.c
        self.regions: list[_Cand] = []
        self.tried: dict[tuple[int, ...], int | None] = {}
        self._table = RegionTable(np.zeros((0, problem.n_theta)), np.zeros(0), np.zeros(1, int))
        self.qp_solves = 0
        self.fallback_steps = 0

    # -- pre-processing ------------------------------------------------------------------------
    def _preprocess(self) -> None:
        p = self.p
        m = p.n_constraints
        an = np.linalg.norm(p.A, axis=1)
        fn = np.linalg.norm(p.F, axis=1)
        tiny = 1e-10 * max(1.0, float(an.max(initial=0.0)))
        At, bt, t_orig = [p.A_t], [p.b_t], list(range(m, m + p.A_t.shape[0]))
        keep = []
        for i in range(m):
            if an[i] > tiny:
                keep.append(i)
            elif fn[i] > tiny:            # a constraint on theta only: 0 <= b_i + F_i theta
                At.append(-p.F[i][None, :])
                bt.append(np.array([p.b[i]]))
                t_orig.append(i)
            elif p.b[i] < -1e-12:
                raise MpqpError(f"array A: row {i} is zero and b[{i}] = {p.b[i]} < 0, so the "
                                "problem is infeasible for every theta")
        keep = np.array(keep, dtype=np.int64)
        A, b, F = p.A[keep], p.b[keep], p.F[keep]
        s = np.linalg.norm(A, axis=1) if len(keep) else np.zeros(0)
        A, b, F = A / s[:, None], b / s, F / s[:, None]
        if len(keep):
            _, first = np.unique(np.round(np.hstack([A, b[:, None], F]), 10), axis=0,
                                 return_index=True)
            first = np.sort(first)
            A, b, F, keep = A[first], b[first], F[first], keep[first]
        self.A, self.b, self.F, self.orig = A, b, F, keep
        At, bt = np.vstack(At), np.concatenate(bt)
        tn = np.linalg.norm(At, axis=1)
        ok = tn > 1e-12
        if np.any(bt[~ok] < -1e-12):
            raise MpqpError("arrays A_t, b_t: a zero row with negative b_t, the parameter set is empty")
        self.At, self.bt = At[ok] / tn[ok, None], bt[ok] / tn[ok]
        self.t_orig = np.array(t_orig, dtype=np.int64)[ok]
        self.m_int = len(self.b)
        self._bounds()

    def _bounds(self) -> None:
        from scipy.optimize import linprog
        d = self.p.n_theta
        lo, hi = np.zeros(d), np.zeros(d)
        for i in range(d):
            for sign, out in ((1.0, lo), (-1.0, hi)):
                cost = np.zeros(d)
                cost[i] = sign
                res = linprog(cost, A_ub=self.At, b_ub=self.bt, bounds=[(None, None)] * d,
                              method="highs")
                if res.status == 3:
                    raise MpqpError(f"arrays A_t, b_t: the parameter set is unbounded along theta[{i}]")
                if res.status == 2:
                    raise MpqpError("arrays A_t, b_t: the parameter set is empty")
                out[i] = res.x[i]
        self.lo, self.hi = lo, hi
        self.scale = max(1.0, float(np.max(hi - lo)))
        self.eps = 1e-5 * self.scale
        self.contain_tol = 1e-8 * self.scale

    # -- critical regions -----------------------------------------------------------------------
    def _candidate(self, S: tuple[int, ...], start: np.ndarray | None = None,
                   direction: np.ndarray | None = None) -> _Cand | None:
        """The critical region of active set S, or None (LICQ fails, empty, lower-dimensional).

        ``start``, ``direction``: a point on the region's boundary (a crossed facet's centre) and
        the way in; if halfway along that chord a ball of a sizeable radius fits, it proves full
        dimension and serves as the interior point, sparing the Chebyshev LP."""
        n = self.p.n_z
        if len(S) > n:
            return None
        idx = np.array(S, dtype=np.int64)
        AS = self.A[idx]
        if len(S):
            sv = np.linalg.svd(AS, compute_uv=False)
            if sv.min() < 1e-8:
                return None
            QiAS = self.Qi @ AS.T
            M = AS @ QiAS
            try:  # near-parallel rows pass the SVD test yet leave M numerically singular
                L = -np.linalg.solve(M, self.F[idx] + AS @ self.QiH)
                l = -np.linalg.solve(M, self.b[idx] + AS @ self.Qic)
            except np.linalg.LinAlgError:
                return None
            K = -(self.QiH + QiAS @ L)
            k = -(self.Qic + QiAS @ l)
        else:
            L, l = np.zeros((0, self.p.n_theta)), np.zeros(0)
            K, k = -self.QiH, -self.Qic
        inactive = np.setdiff1d(np.arange(self.m_int), idx)
        G = self.A[inactive] @ K - self.F[inactive]
        g = self.b[inactive] - self.A[inactive] @ k
        E = np.vstack([G, -L, self.At])
        f = np.concatenate([g, l, self.bt])
        tags = ([(_PRIMAL, int(j)) for j in inactive] + [(_DUAL, int(j)) for j in S]
                + [(_THETA, t) for t in range(len(self.bt))])
        nrm = np.linalg.norm(E, axis=1)
        zero = nrm < 1e-9
        if np.any(f[zero] < -1e-9):
            return None
        keep = np.nonzero(~zero)[0]
        E, f = E[keep] / nrm[keep, None], f[keep] / nrm[keep]
        tags = [tags[i] for i in keep]
        c, r = (None, -1.0) if start is None else _chord_midpoint(E, f, start, direction)
        if r < max(self.radius_tol, 1e-4 * self.scale):
            c, r = _chebyshev(E, f, cap=self.scale)
        if c is None or r < self.radius_tol:
            return None
        return _Cand(S, K, k, L, l, E, f, tags, c, r)

    def _facets(self, cand: _Cand) -> None:
        """Keep only facet rows; group rows giving the same hyperplane; find facet centres."""
        key = np.round(np.hstack([cand.E, cand.f[:, None]]), 9).tolist()
        where: dict[tuple, int] = {}
        first, groups = [], []
        for i, row in enumerate(key):
            u = where.setdefault(tuple(row), len(first))
            if u == len(first):
                first.append(i)
                groups.append([])
            groups[u].append(cand.tags[i])
        Eu, fu = cand.E[first], cand.f[first]
        d = self.p.n_theta
        found = None
        if d == 1:
            found = self._facets_1d(cand, Eu, fu)
        elif d <= QHULL_MAX_DIM:
            found = self._facets_qhull(cand, Eu, fu)
        if found is None:
            found = self._facets_lp(cand, Eu, fu)
        for u, center in found:
            cand.facets.append(_Facet(Eu[u], float(fu[u]), center, groups[u]))

    def _facets_1d(self, cand: _Cand, Eu: np.ndarray, fu: np.ndarray):
        bound = fu / Eu[:, 0]
        up, down = Eu[:, 0] > 0, Eu[:, 0] < 0
        hi, lo = bound[up].min(), bound[down].max()
        cand.vertices = np.array([[lo], [hi]])
        out = []
        for u in range(len(fu)):
            if up[u] and bound[u] <= hi + 1e-12:
                out.append((u, np.array([hi])))
            elif down[u] and bound[u] >= lo - 1e-12:
                out.append((u, np.array([lo])))
        return out

    def _facets_qhull(self, cand: _Cand, Eu: np.ndarray, fu: np.ndarray):
        from scipy.spatial import HalfspaceIntersection, QhullError
        d = self.p.n_theta
        try:
            hs = HalfspaceIntersection(np.hstack([Eu, -fu[:, None]]), cand.center)
        except (QhullError, ValueError):
            return None
        V = np.unique(np.round(hs.intersections, 12), axis=0)
        if not np.all(np.isfinite(V)):
            return None
        cand.vertices = V
        centroid = V.mean(axis=0)
        margin = float(np.min(fu - Eu @ centroid))
        if margin > cand.radius:        # a better inscribed ball than the one used to start
            cand.center, cand.radius = centroid, margin
        tol = 1e-9 * self.scale
        on = (V @ Eu.T - fu) > -tol
        out = []
        touching = sorted({int(i) for facet in hs.dual_facets for i in facet})  # ragged lists
        for u in touching:
            Vu = V[on[:, u]]
            if len(Vu) < d:
                continue
            if d > 1 and np.linalg.matrix_rank(Vu[1:] - Vu[0], tol=1e-9 * self.scale) < d - 1:
                continue
            out.append((u, Vu.mean(axis=0)))
        return out

    def _facets_lp(self, cand: _Cand, Eu: np.ndarray, fu: np.ndarray):
        balls = _facet_balls(Eu, fu, cap=self.scale) if len(fu) > 1 else None
        if balls is not None:
            C, R = balls
            return [(u, C[u]) for u in range(len(fu)) if R[u] > self.radius_tol]
        out = []
        for u in range(len(fu)):
            others = np.arange(len(fu)) != u
            c, r = _chebyshev(Eu[others], fu[others], cap=self.scale, eq=(Eu[u], fu[u]))
            if c is not None and r > self.radius_tol:
                out.append((u, c))
        return out

    # -- the partition so far ---------------------------------------------------------------------
    def _locate(self, theta: np.ndarray, tol: float | None = None) -> int:
        if not self.regions:
            return OUTSIDE
        self._table.tol = self.contain_tol if tol is None else tol
        return self._table.locate_one(theta)

    def _try(self, S: tuple[int, ...], start: np.ndarray | None = None,
             direction: np.ndarray | None = None) -> int | None:
        """Build, check and keep the region of S (cached by active set)."""
        S = tuple(sorted(S))
        if S in self.tried:
            return self.tried[S]
        cand = self._candidate(S, start, direction)
        result = None
        if cand is not None and self._locate(cand.center, tol=-0.5 * cand.radius) < 0:
            self._facets(cand)
            if cand.facets:
                self.regions.append(cand)
                self._table.append(np.array([fa.normal for fa in cand.facets]),
                                   np.array([fa.offset for fa in cand.facets]))
                self.queue.append(cand)
                result = len(self.regions) - 1
        self.tried[S] = result
        return result

    def _qp(self, theta: np.ndarray):
        import daqp
        self.qp_solves += 1
        m = self.m_int
        x, _, flag, info = daqp.solve(self.p.Q, self.p.H @ theta + self.p.c, self.A,
                                      self.b + self.F @ theta, np.full(m, -1e30),
                                      np.zeros(m, dtype=np.int32), primal_tol=1e-10)
        if flag < 1:
            return None, None
        return np.asarray(x), np.asarray(info["lam"])

    def _region_at(self, theta: np.ndarray) -> int:
        """Find (or build) the region holding theta from the QP solved there; -1 if none."""
        if np.any(self.At @ theta > self.bt):
            return OUTSIDE
        r = self._locate(theta)
        if r >= 0:
            return r
        z, lam = self._qp(theta)
        if z is None:
            return OUTSIDE
        slack = self.b + self.F @ theta - self.A @ z
        strong = [int(i) for i in np.nonzero(lam > 1e-9)[0]]
        weak = [int(i) for i in np.nonzero((lam <= 1e-9) & (slack < 1e-8 * self.scale))[0]]
        for S in self._degenerate_sets(strong, weak):
            self._try(S)
            r = self._locate(theta)
            if r >= 0:
                return r
        return OUTSIDE

    def _degenerate_sets(self, strong: list[int], weak: list[int], limit: int = 400):
        """Strongly active plus subsets of the weakly active constraints (smallest first); then,
        when the strongly active rows violate LICQ, subsets of all active ones (largest first)."""
        count = 0
        for size in range(len(weak) + 1):
            for T in itertools.combinations(weak, size):
                yield tuple(strong) + T
                count += 1
                if count >= limit:
                    return
        both = sorted(strong + weak)
        for size in range(min(len(both), self.p.n_z), 0, -1):
            for S in itertools.combinations(both, size):
                yield S
                count += 1
                if count >= limit:
                    return

    def _cross(self, cand: _Cand, facet: _Facet) -> None:
        if any(kind == _THETA for kind, _ in facet.tags):
            return
        if len(facet.tags) == 1:
            kind, j = facet.tags[0]
            S2 = cand.S + (j,) if kind == _PRIMAL else tuple(i for i in cand.S if i != j)
            if self._try(S2, facet.center, facet.normal) is not None:
                return
        self.fallback_steps += 1
        q = facet.center + self.eps * facet.normal
        self._region_at(q)

    # -- driver ---------------------------------------------------------------------------------
    def explore_from(self, theta: np.ndarray) -> None:
        self.queue: list[_Cand] = []
        self._region_at(theta)
        while self.queue:
            cand = self.queue.pop()
            for facet in cand.facets:
                self._cross(cand, facet)

    def start_point(self) -> np.ndarray:
        """Chebyshev centre of the feasible (z, theta) set, nudged to a generic point."""
        n, d = self.p.n_z, self.p.n_theta
        E = np.vstack([np.hstack([self.A, -self.F]), np.hstack([np.zeros((len(self.bt), n)), self.At])])
        f = np.concatenate([self.b, self.bt])
        nrm = np.linalg.norm(E, axis=1)
        c, r = _chebyshev(E / nrm[:, None], f / nrm, cap=self.scale)
        if c is None:
            return 0.5 * (self.lo + self.hi)
        return c[n:] + 1e-3 * r * self.rng.uniform(-1, 1, d)

    def sample(self, count: int) -> np.ndarray:
        pts = self.rng.uniform(self.lo, self.hi, size=(count, self.p.n_theta))
        return pts[np.all(pts @ self.At.T <= self.bt, axis=1)]

    def feasible(self, theta: np.ndarray) -> bool:
        return self._qp(theta)[0] is not None


def solve(problem: Problem, *, coverage_samples: int = 1000, seed: int = 0,
          radius_tol: float = 1e-7, max_repairs: int = 20) -> Solution:
    """Explicit solution of ``problem`` (see the module docstring for the algorithm).

    ``coverage_samples`` seeded (``seed``) samples check and repair coverage; ``radius_tol`` is
    the smallest Chebyshev radius (units of theta) of a region counted as full-dimensional.
    ``Solution.seconds`` is the build time, excluding the one-off import of scipy and daqp."""
    import daqp  # noqa: F401  (imported before the clock starts)
    import scipy.optimize  # noqa: F401
    import scipy.spatial  # noqa: F401
    t0 = time.perf_counter()
    ex = _Explorer(problem, radius_tol, seed)
    ex.explore_from(ex.start_point())
    if not ex.regions:
        for theta in ex.sample(200):
            ex.explore_from(theta)
            if ex.regions:
                break
    stats = {"samples": 0.0, "feasible": 0.0, "covered": 0.0, "repairs": 0.0, "seed": float(seed)}
    if coverage_samples > 0:
        stats.update(_check_coverage(ex, coverage_samples, max_repairs))
    stats.update(qp_solves=float(ex.qp_solves), fallback_steps=float(ex.fallback_steps),
                 active_sets_tried=float(len(ex.tried)))
    regions = [_public_region(ex, c) for c in ex.regions]
    return Solution(regions, problem.digest(), problem.n_theta, problem.n_z,
                    time.perf_counter() - t0, stats)


def _check_coverage(ex: _Explorer, count: int, max_repairs: int) -> dict[str, float]:
    """Seeded samples of the parameter set: a sample in a region is feasible (KKT holds there);
    the others are solved online, and a feasible one is a hole the exploration restarts from."""
    pts = ex.sample(count)
    ex._table.tol = ex.contain_tol
    outside = [theta for theta, r in zip(pts, ex._table.locate(pts)) if r < 0]
    holes = [theta for theta in outside if ex.feasible(theta)]
    repairs = 0
    for theta in holes:
        if repairs < max_repairs and ex._locate(theta) < 0:
            repairs += 1
            ex.explore_from(theta)
    left = sum(ex._locate(theta) < 0 for theta in holes)
    feasible = len(pts) - len(outside) + len(holes)
    return {"samples": float(len(pts)), "feasible": float(feasible),
            "covered": float(feasible - left), "repairs": float(repairs)}


def _public_region(ex: _Explorer, c: _Cand) -> Region:
    """Internal indices -> the caller's; rows sorted by active set order."""
    order = np.argsort(c.S)
    def orig(tag):
        kind, j = tag
        return int(ex.t_orig[j]) if kind == _THETA else int(ex.orig[j])
    return Region(E=np.array([fa.normal for fa in c.facets]),
                  f=np.array([fa.offset for fa in c.facets]),
                  K=c.K, k=c.k, L=c.L[order], l=c.l[order],
                  active=tuple(int(ex.orig[c.S[i]]) for i in order),
                  bounding=tuple(orig(fa.tags[0]) for fa in c.facets),
                  vertices=c.vertices, center=c.center, radius=c.radius)


@dataclass
class Comparison:
    """Explicit solution against the online QP on sample parameters (see :func:`compare_online`)."""

    points: int
    feasible: int
    holes: int            # feasible online, in no region
    overlaps: int         # strictly inside more than one region
    false_inside: int     # infeasible online (or outside the parameter set), yet in a region
    max_error: float      # max |z_explicit - z_online|_inf over feasible points in a region

    @property
    def ok(self) -> bool:
        return self.holes == 0 and self.overlaps == 0 and self.false_inside == 0


def compare_online(problem: Problem, solution: Solution, thetas: np.ndarray,
                   solver: str = "daqp", interior_tol: float = 1e-7) -> Comparison:
    """Solve the QP online at every row of ``thetas`` and check the explicit solution there:
    feasible => in at least one region and strictly inside (margin ``interior_tol``) at most one;
    infeasible => outside; the optimisers' largest difference is returned. Both locators (table
    and tree) are checked: a parameter either misses counts as a hole, either finds as inside."""
    online = OnlineQP(problem, solver)
    thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
    z_tab = solution.evaluate_batch(thetas, method="table")
    z_tree = solution.evaluate_batch(thetas, method="tree")
    holes = overlaps = false_inside = feasible = 0
    err = 0.0
    for i, theta in enumerate(thetas):
        z = online.solve(theta)
        in_tab, in_tree = bool(np.isfinite(z_tab[i, 0])), bool(np.isfinite(z_tree[i, 0]))
        inside = in_tab and in_tree
        if z is None:
            false_inside += in_tab or in_tree
            continue
        feasible += 1
        overlaps += int(np.sum(solution.table.violations(theta)[0] < -interior_tol) > 1)
        if not inside:
            holes += 1
            continue
        err = max(err, float(np.max(np.abs(z_tab[i] - z))), float(np.max(np.abs(z_tree[i] - z))))
    return Comparison(len(thetas), feasible, holes, overlaps, false_inside, err)
