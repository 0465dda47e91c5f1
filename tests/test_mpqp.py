"""The mp-QP solver against PPOPT's region counts and against the online QP (issue 4).

The online reference is daqp (dual active set, exact to rounding); "inside exactly one region up
to shared boundaries" means: in at least one region with tolerance 1e-8 and strictly inside
(margin 1e-7) at most one. Explicit and online optimisers must agree to 1e-6 (inf-norm).
"""
from __future__ import annotations

import numpy as np
import pytest

from companion.theory.mpc import MPC
from companion.theory.mpqp import MpqpError, Problem, compare_online, solve

DI_A = np.array([[1.0, 1.0], [0.0, 1.0]])
DI_B = np.array([[0.5], [1.0]])
# (state and parameter bound, horizon, PPOPT's region count)
PPOPT_COUNTS = [(5, 2, 7), (5, 5, 13), (5, 10, 15), (10, 2, 9), (10, 5, 43), (10, 10, 91)]
POINTS = 10_000


def double_integrator(bound: float, N: int) -> Problem:
    """Q=I, R=1, P=DARE, |u_k|<=1 (k<N), |x_k|_inf<=bound (k=1..N), |x_0|_inf<=bound, no terminal set."""
    mpc = MPC(DI_A, DI_B, N, Q=np.eye(2), R=np.eye(1), u_min=-1, u_max=1, x_min=-bound,
              x_max=bound, soft=False, x0_min=-bound, x0_max=bound)
    return mpc.to_mpqp()


@pytest.fixture(scope="module")
def di_solutions():
    return {(bound, N): (double_integrator(bound, N), solve(double_integrator(bound, N)))
            for bound, N, _ in PPOPT_COUNTS}


@pytest.mark.parametrize("bound,N,expected", PPOPT_COUNTS)
def test_double_integrator_region_counts_match_ppopt(di_solutions, bound, N, expected):
    _, sol = di_solutions[(bound, N)]
    assert len(sol.regions) == expected
    assert len({r.active for r in sol.regions}) == expected   # one region per active set


@pytest.mark.parametrize("bound,N,expected", PPOPT_COUNTS)
def test_double_integrator_matches_online_qp(di_solutions, bound, N, expected):
    problem, sol = di_solutions[(bound, N)]
    seed = 100 * bound + N
    thetas = np.random.default_rng(seed).uniform(-bound, bound, size=(POINTS, 2))
    cmp = compare_online(problem, sol, thetas)
    assert cmp.points == POINTS
    assert 0.3 * POINTS < cmp.feasible < POINTS     # both feasible and infeasible parameters drawn
    assert cmp.holes == 0, f"seed {seed}"
    assert cmp.overlaps == 0, f"seed {seed}"
    assert cmp.false_inside == 0, f"seed {seed}"
    assert cmp.max_error < 1e-6


def random_mpqp(seed: int) -> tuple[Problem, float]:
    """A strictly convex mp-QP with 2-4 parameters; b > 0 so theta = 0 is feasible."""
    rng = np.random.default_rng(seed)
    d, n, m = int(rng.integers(2, 5)), int(rng.integers(2, 5)), int(rng.integers(4, 11))
    M = rng.normal(size=(n, n))
    box = float(rng.uniform(1.0, 3.0))
    problem = Problem(Q=M @ M.T + 0.5 * np.eye(n), H=rng.normal(size=(n, d)), c=rng.normal(size=n),
                      A=rng.normal(size=(m, n)), b=rng.uniform(0.5, 2.0, m), F=rng.normal(size=(m, d)),
                      A_t=np.vstack([np.eye(d), -np.eye(d)]), b_t=np.full(2 * d, box))
    return problem, box


@pytest.mark.parametrize("seed", range(24))
def test_random_mpqp_matches_online_qp(seed):
    problem, box = random_mpqp(seed)
    sol = solve(problem, seed=seed)
    assert len(sol.regions) >= 2
    thetas = np.random.default_rng(10_000 + seed).uniform(-box, box, size=(POINTS, problem.n_theta))
    cmp = compare_online(problem, sol, thetas)
    assert cmp.feasible > 0
    assert (cmp.holes, cmp.overlaps, cmp.false_inside) == (0, 0, 0), f"seed {seed}: {cmp}"
    assert cmp.max_error < 1e-6


def test_random_mpqps_span_two_to_four_parameters():
    dims = {random_mpqp(seed)[0].n_theta for seed in range(24)}
    assert dims == {2, 3, 4}


def _box(lo: float, hi: float, d: int) -> tuple[np.ndarray, np.ndarray]:
    return np.vstack([np.eye(d), -np.eye(d)]), np.concatenate([np.full(d, hi), np.full(d, -lo)])


def test_degenerate_vertex_more_active_constraints_than_variables():
    """Degeneracy: one decision variable, three constraints z <= theta_1, z <= theta_2, z <= 1
    all active at the vertex theta = (1, 1), two of them along each line theta_1 = theta_2,
    theta_i = 1. Crossing such a facet suggests an active set of two rows for one variable
    (LICQ fails), so the solver must step across and solve the QP there."""
    A_t, b_t = _box(0.0, 3.0, 2)
    problem = Problem(Q=np.eye(1), H=np.zeros((1, 2)), c=np.array([-2.0]), A=np.ones((3, 1)),
                      b=np.array([0.0, 0.0, 1.0]), F=np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]),
                      A_t=A_t, b_t=b_t)
    sol = solve(problem)
    assert sorted(r.active for r in sol.regions) == [(0,), (1,), (2,)]
    assert sol.stats["fallback_steps"] > 0          # the LICQ-violating crossings were taken
    thetas = np.random.default_rng(7).uniform(0.0, 3.0, size=(POINTS, 2))
    thetas[:100] = 1.0 + np.random.default_rng(8).normal(scale=1e-6, size=(100, 2))  # at the vertex
    cmp = compare_online(problem, sol, thetas)
    assert cmp.feasible == POINTS
    assert (cmp.holes, cmp.overlaps, cmp.false_inside) == (0, 0, 0)
    assert cmp.max_error < 1e-6


def test_primal_degeneracy_on_a_full_dimensional_set():
    """Degeneracy: two variables and four constraints through the vertex z = theta (z1 <= t1,
    z2 <= t2, z1 + z2 <= t1 + t2, z1 + 2 z2 <= t1 + 2 t2), so wherever the vertex is optimal
    four constraints are active on a full-dimensional set of parameters (LICQ fails there for
    every superset of two rows). A duplicated, rescaled row and an all-zero row are added too."""
    A = np.array([[1.0, 0], [0, 1], [1, 1], [1, 2], [-1, 0], [0, -1], [2, 0], [0, 0]])
    F = np.array([[1.0, 0], [0, 1], [1, 1], [1, 2], [0, 0], [0, 0], [2, 0], [0, 0]])
    b = np.array([0, 0, 0, 0, 3.0, 3.0, 0, 1.0])
    A_t, b_t = _box(-2.0, 2.0, 2)
    problem = Problem(Q=np.eye(2), H=-1.5 * np.eye(2), c=np.array([-0.3, 0.2]), A=A, b=b, F=F,
                      A_t=A_t, b_t=b_t)
    sol = solve(problem)
    vertex = [r for r in sol.regions if len(r.active) == 2 and set(r.active) <= {0, 1, 2, 3, 6}]
    assert len(vertex) == 1         # one region for the vertex, whichever LICQ pair describes it
    thetas = np.random.default_rng(9).uniform(-2.0, 2.0, size=(POINTS, 2))
    cmp = compare_online(problem, sol, thetas)
    assert cmp.feasible == POINTS
    assert (cmp.holes, cmp.overlaps, cmp.false_inside) == (0, 0, 0)
    assert cmp.max_error < 1e-6
    # the optimal vertex really has four active constraints somewhere in that region
    theta = vertex[0].center
    z = vertex[0].optimiser(theta)
    assert np.sum(np.abs(A @ z - b - F @ theta) < 1e-9) >= 4


def test_tree_and_table_agree_and_hint_is_used(di_solutions):
    problem, sol = di_solutions[(10, 10)]
    thetas = np.random.default_rng(3).uniform(-10, 10, size=(POINTS, 2))
    by_table = sol.locate_batch(thetas)
    by_tree = sol.locate_batch(thetas, method="tree")
    z_table, z_tree = sol.evaluate_batch(thetas), sol.evaluate_batch(thetas, method="tree")
    assert np.array_equal(np.isnan(z_table), np.isnan(z_tree))
    assert np.nanmax(np.abs(z_table - z_tree)) < 1e-12
    assert np.array_equal(by_table < 0, by_tree < 0)
    assert sol.tree.depth < len(sol.regions) / 4     # a search tree, not a list
    for theta, r in zip(thetas[:200], by_table[:200]):
        assert sol.tree.locate_one(theta) == sol.locate(theta) == r
        if r >= 0:   # a correct hint is returned as is, a wrong one does not mislead
            assert sol.locate(theta, hint=int(r)) == r
            assert sol.locate(theta, hint=(int(r) + 1) % len(sol.regions)) in (r, *_holders(sol, theta))


def _holders(sol, theta):
    return tuple(i for i, reg in enumerate(sol.regions) if reg.contains(theta))


def _wandering(rng, n: int, half: float, step: float, jump_every: int) -> np.ndarray:
    """A control loop's parameters: a random walk (steps of ``step``) reaching up to 10 % past the
    box |theta| <= half (so some are outside), with a jump to a uniform point every
    ``jump_every`` steps."""
    d = rng.normal(scale=step, size=(n, 2))
    out = np.empty((n, 2))
    theta = np.zeros(2)
    for i in range(n):
        theta = rng.uniform(-half, half, 2) if i % jump_every == 0 else theta + d[i]
        theta = np.clip(theta, -1.1 * half, 1.1 * half)
        out[i] = theta
    return out


@pytest.mark.parametrize("with_vertices", [True, False])
def test_walk_from_the_previous_region_agrees_with_the_full_search(di_solutions, with_vertices):
    """The hinted path (``RegionWalk``): "outside" exactly when the table scan says so, a region
    that holds theta (tol 1e-8) otherwise, z = K theta + k of that region to 1e-12 (bitwise but
    where the float law answered, test_law_agrees_with_the_stacked_walk); and the walk
    across the most violated facet, not the full search, resolves most hint misses. Without
    vertices the facet neighbours come from the regions' centres: still exact."""
    from companion.theory.point_location import RegionWalk, facet_neighbours
    _, sol = di_solutions[(10, 10)]
    K = np.array([r.K for r in sol.regions])
    k = np.array([r.k for r in sol.regions])
    if with_vertices:
        walk, law = sol.walk, sol.hinted("table")
    else:
        nb = facet_neighbours(sol.table, [None] * len(sol.regions),
                              [r.center for r in sol.regions], sol.table.locate, 1e-5)
        walk = RegionWalk(sol.table, K, k, nb)
        law = walk.with_fallback(lambda theta: sol.evaluate_region(theta, -1, "table")).evaluate
    thetas = _wandering(np.random.default_rng(21), POINTS, 10.0, 0.4, 50)
    full = sol.table.locate(thetas)
    hint, misses, walked = -1, 0, 0
    for theta, ref in zip(thetas, full):
        z, r = law(theta, hint)
        assert (r < 0) == (ref < 0)
        if r >= 0:
            assert sol.table.violations(theta)[0, r] <= sol.table.tol
            assert np.abs(z - (K[r].dot(theta) + k[r])).max() <= 1e-12
            if 0 <= hint != r and not sol.table.contains(hint, theta):
                misses += 1
                walked += walk.evaluate(theta, hint)[1] == r
        hint = r
    assert np.mean(full < 0) > 0.02 and misses > 300
    assert walked >= (0.95 if with_vertices else 0.8) * misses


def _boundary_points(sol, rng) -> np.ndarray:
    """Points on the regions' facets (vertex pairs' midpoints, exact to rounding: shared
    boundaries and the feasible set's), nudged by +-0.5 tol, +-1.5 tol and +-1e-15 across them."""
    pts = []
    for reg in sol.regions:
        V = reg.vertices
        for j in range(len(reg.f)):
            on = V[np.abs(V @ reg.E[j] - reg.f[j]) < 1e-9]
            if len(on) < 2:
                continue
            mid = on[:2].mean(axis=0)
            for nudge in (0.0, 1e-15, -1e-15, 0.5e-8, -0.5e-8, 1.5e-8, -1.5e-8):
                pts.append(mid + nudge * reg.E[j])
    pts = np.array(pts)
    return pts[rng.permutation(len(pts))]


@pytest.mark.parametrize("bound,N", [(5, 2), (10, 5), (10, 10)])
def test_law_agrees_with_the_stacked_walk(di_solutions, bound, N):
    """``RegionWalk.law`` (the hinted hot path: plain-float test and z on the hint region, then
    the stacked products) against ``RegionWalk.evaluate`` (stacked products only), from the same
    hint: exactly the same region, or both "outside"; z bitwise where the stacked products
    answered, within 1e-12 (rounding: float sums against BLAS) where the float law did. On
    closed-loop-like wandering parameters (some outside the box), uniform ones with random
    hints, and points on and within 1.5 tol of every facet (shared boundaries and the feasible
    set's boundary)."""
    _, sol = di_solutions[(bound, N)]
    walk = sol.walk
    full = lambda theta: sol.evaluate_region(theta, -1, "table")    # noqa: E731
    law, ref = walk.law(full), walk.with_fallback(full).evaluate
    assert sum(fast is not None for fast in walk._floats) >= 0.5 * len(sol.regions)
    rng = np.random.default_rng(1000 * bound + N)
    wander = _wandering(rng, 4000, float(bound), 0.05 * bound, 50)
    uniform = rng.uniform(-1.1 * bound, 1.1 * bound, size=(2000, 2))
    edges = _boundary_points(sol, rng)
    hints = np.concatenate([[-1], rng.integers(-1, len(sol.regions), size=len(uniform) + len(edges))])
    thetas = np.vstack([wander, uniform, edges])
    hint, by_float, worst = -1, 0, 0.0
    for i, theta in enumerate(thetas):
        if i >= len(wander):
            hint = int(hints[i - len(wander)])
        (z, r), (z_ref, r_ref) = law(theta, hint), ref(theta, hint)
        assert r == r_ref and (z is None) == (z_ref is None), i
        fast = walk._floats[hint] if hint >= 0 else None
        if fast is not None and fast(theta.tolist()) is not None:
            by_float += 1
            worst = max(worst, float(np.abs(z - z_ref).max()))
        elif z is not None:
            assert np.array_equal(z, z_ref), i
        hint = r
    assert worst <= 1e-12
    assert len(edges) >= 7 * 3 * len(sol.regions) and by_float > 0.1 * len(wander)


def test_float_law_never_passes_where_the_stacked_test_fails():
    """``float_laws`` on random regions (2-3 parameters, coordinates up to 1e3): at points
    placed exactly at the tolerance of a facet (residual tol + k ulp, k = -4..4) the generated
    test never passes (the margin, ~1e-14 x the coordinates, exceeds these roundings), so it
    cannot pass where numpy's ``E theta - f <= tol`` fails; half a tolerance inside the facet
    (where numpy passes) it does pass, with z = K theta + k to 1e-12 relative. NaN and inf go to
    the stacked test (None)."""
    from companion.theory.point_location import RegionTable, float_laws
    rng = np.random.default_rng(7)
    passed_at_edge, inside = 0, 0
    for trial in range(60):
        d, scale = int(rng.integers(2, 4)), 10.0 ** rng.integers(0, 4)
        center = rng.uniform(-scale, scale, d)
        E = rng.normal(size=(4, d))
        E /= np.linalg.norm(E, axis=1, keepdims=True)
        E = np.vstack([E, -E.sum(axis=0, keepdims=True) / np.linalg.norm(E.sum(axis=0))])
        f = E @ center + rng.uniform(0.1, 1.0, len(E)) * scale
        table = RegionTable.from_lists([E], [f])
        V = center + rng.uniform(-2, 2, size=(8, d)) * scale     # a loose bound on the region
        K, k = rng.normal(size=(1, 3, d)), rng.normal(size=(1, 3))
        fast = float_laws(table, [V], K, k)[0]
        assert fast is not None
        assert fast(center.tolist()) is not None
        for j in range(len(E)):
            foot = center + (f[j] - E[j] @ center) * E[j]          # on facet j
            for kk in range(-4, 5):
                theta = foot + (table.tol + kk * np.spacing(scale)) * E[j]
                z = fast(theta.tolist())
                assert z is None or np.all(E @ theta - f <= table.tol), (trial, j, kk)
                passed_at_edge += z is not None
            theta = foot + 0.5 * table.tol * E[j]
            if np.all(E @ theta - f <= 0.5 * table.tol):
                z, ref = fast(theta.tolist()), K[0] @ theta + k[0]
                assert z is not None, (trial, j)
                assert np.abs(z - ref).max() <= 1e-12 * (1 + np.abs(K[0]).sum() * scale)
                inside += 1
        for bad in (np.nan, np.inf, -np.inf):
            assert fast(np.full(d, bad).tolist()) is None
    assert passed_at_edge == 0 and inside > 60


@pytest.mark.parametrize("d", range(1, 10))
def test_walk_optimiser_is_bitwise_the_affine_law(d):
    """The stacked product's K rows start on a ROW_BLOCK boundary, which makes z bitwise
    ``K @ theta + k`` (what the law gave before the walk; the autopilot's outputs depend on it)
    for every facet count 1..9 and optimiser size 1..6."""
    from companion.theory.point_location import RegionTable, RegionWalk
    rng = np.random.default_rng(100 + d)
    sizes = [(m, nz) for m in range(1, 10) for nz in range(1, 7)]
    for m, nz in sizes:
        E = rng.normal(size=(m, d))
        E /= np.linalg.norm(E, axis=1, keepdims=True)
        table = RegionTable.from_lists([E], [np.full(m, 1e3)])
        K, k = rng.normal(size=(1, nz, d)), rng.normal(size=(1, nz))
        walk = RegionWalk(table, K, k, [[-1] * m])
        for theta in rng.normal(size=(20, d)):
            z, r = walk.evaluate(theta, 0)
            assert r == 0 and np.array_equal(z, K[0].dot(theta) + k[0]), (m, nz)


def test_solution_file_round_trip(tmp_path, di_solutions):
    problem, sol = di_solutions[(5, 5)]
    path = tmp_path / "sol.npz"
    sol.save(path)
    back = type(sol).load(path)
    assert back.problem_hash == problem.digest() == sol.problem_hash
    assert len(back.regions) == len(sol.regions)
    thetas = np.random.default_rng(4).uniform(-5, 5, size=(1000, 2))
    a, b = sol.evaluate_batch(thetas), back.evaluate_batch(thetas)
    assert np.array_equal(np.isnan(a), np.isnan(b)) and np.nanmax(np.abs(a - b)) == 0.0
    assert [r.active for r in back.regions] == [r.active for r in sol.regions]


def test_solution_loads_without_the_solver(tmp_path, di_solutions):
    """A solution file loads and evaluates with numpy only: scipy, daqp and piqp are blocked."""
    import subprocess
    import sys
    _, sol = di_solutions[(5, 2)]
    path = tmp_path / "sol.npz"
    sol.save(path)
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('scipy', 'daqp', 'piqp'): raise ImportError(name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import numpy as np\n"
        "from companion.theory.mpqp import Solution\n"
        f"s = Solution.load({str(path)!r})\n"
        "z = s.evaluate(np.array([0.5, -0.25]))\n"
        "print(len(s.regions), z[0])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    n, z0 = out.stdout.split()
    assert int(n) == 7
    assert abs(float(z0) - sol.evaluate(np.array([0.5, -0.25]))[0]) < 1e-12


def _problem_arrays(**override):
    base = dict(Q=np.eye(2), H=np.zeros((2, 1)), c=np.zeros(2), A=np.eye(2), b=np.ones(2),
                F=np.zeros((2, 1)), A_t=np.array([[1.0], [-1.0]]), b_t=np.ones(2))
    base.update(override)
    return base


@pytest.mark.parametrize("override,name", [
    (dict(Q=np.array([[1.0, 0], [0, -1.0]])), "Q"),
    (dict(Q=np.array([[1.0, 2.0], [0, 1.0]])), "Q"),
    (dict(b=np.ones((2, 1))), "b"),
    (dict(F=np.zeros((3, 1))), "F"),
    (dict(H=np.zeros((3, 1))), "H"),
    (dict(c=np.array([np.nan, 0.0])), "c"),
    (dict(A_t=np.zeros((2, 2))), "A_t"),
])
def test_bad_problems_name_the_array(override, name):
    with pytest.raises(MpqpError, match=rf"array {name}\b"):
        Problem(**_problem_arrays(**override))


def test_unbounded_parameter_set_is_refused():
    problem = Problem(**_problem_arrays(A_t=np.array([[1.0]]), b_t=np.ones(1)))
    with pytest.raises(MpqpError, match="unbounded"):
        solve(problem)


def test_problem_file_errors_name_file_and_array(tmp_path):
    arrays = _problem_arrays()
    del arrays["F"]
    path = tmp_path / "p.npz"
    np.savez(path, **arrays)
    with pytest.raises(MpqpError, match=r"p\.npz: missing array\(s\) F"):
        Problem.load(path)
    np.savez(path, **_problem_arrays(b_t=np.ones((2, 2))))
    with pytest.raises(MpqpError, match=r"p\.npz: array b_t: must be one-dimensional"):
        Problem.load(path)


def test_unreadable_problem_file_is_named(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_bytes(b"not a zip archive")
    with pytest.raises(MpqpError, match=r"junk\.npz: not a readable \.npz file"):
        Problem.load(path)


def test_one_parameter_problem():
    """d = 1 takes the interval path (Qhull needs d >= 2): z = proj_[-1,1]^2 (-theta, theta)."""
    A = np.vstack([np.eye(2), -np.eye(2)])
    problem = Problem(Q=np.eye(2), H=np.array([[1.0], [-1.0]]), c=np.zeros(2), A=A, b=np.ones(4),
                      F=np.zeros((4, 1)), A_t=np.array([[1.0], [-1.0]]), b_t=np.full(2, 3.0))
    sol = solve(problem)
    assert sorted(r.active for r in sol.regions) == [(), (0, 3), (1, 2)]
    thetas = np.linspace(-3, 3, 1001)[:, None]
    cmp = compare_online(problem, sol, thetas)
    assert cmp.ok and cmp.feasible == 1001 and cmp.max_error < 1e-12


def test_infeasible_everywhere_gives_an_empty_solution(tmp_path):
    problem = Problem(Q=np.eye(1), H=np.zeros((1, 1)), c=np.zeros(1), A=np.array([[1.0], [-1.0]]),
                      b=np.array([-1.0, -1.0]), F=np.zeros((2, 1)),     # z <= -1 and z >= 1
                      A_t=np.array([[1.0], [-1.0]]), b_t=np.ones(2))
    sol = solve(problem)
    assert sol.regions == [] and sol.stats["feasible"] == 0
    assert np.all(np.isnan(sol.evaluate_batch(np.zeros((3, 1)))))
    assert sol.evaluate(np.zeros(1)) is None
    sol.save(tmp_path / "empty.npz")
    assert type(sol).load(tmp_path / "empty.npz").regions == []


def test_tree_without_vertices_stays_exact(di_solutions):
    """Regions given without vertices go to both sides of every hyperplane: slower, still exact."""
    from companion.theory.point_location import HyperplaneTree
    _, sol = di_solutions[(10, 5)]
    vertices = [None if i % 2 else r.vertices for i, r in enumerate(sol.regions)]
    tree = HyperplaneTree(sol.table, vertices)
    thetas = np.random.default_rng(12).uniform(-10, 10, size=(POINTS, 2))
    assert np.array_equal(tree.locate(thetas) >= 0, sol.table.locate(thetas) >= 0)
    found = tree.locate(thetas)
    ok = found >= 0
    assert np.all(sol.table.violations(thetas)[np.nonzero(ok)[0], found[ok]] <= sol.table.tol)


def test_lp_facets_give_the_same_partition(monkeypatch):
    """Above QHULL_MAX_DIM parameters facets come from LPs; forced here on a 2-D problem."""
    import companion.theory.mpqp as mpqp_module
    monkeypatch.setattr(mpqp_module, "QHULL_MAX_DIM", 1)
    problem = double_integrator(10, 5)
    sol = solve(problem)
    assert len(sol.regions) == 43
    assert all(r.vertices is None for r in sol.regions)
    thetas = np.random.default_rng(13).uniform(-10, 10, size=(3000, 2))
    cmp = compare_online(problem, sol, thetas)
    assert cmp.ok and cmp.max_error < 1e-6


def test_facet_balls_are_the_row_by_row_lps():
    """The one block-diagonal LP of _facet_balls gives every row's facet radius of the m
    separate LPs (to 1e-9), and its centre is a ball of that radius on the facet: on random
    polytopes of 2-9 dimensions with redundant rows (radius < 0) among the facets."""
    from companion.theory.mpqp import _chebyshev, _facet_balls
    rng = np.random.default_rng(21)
    checked = redundant = 0
    for _ in range(12):
        d = int(rng.integers(2, 10))
        E = rng.normal(size=(3 * d, d))
        E = np.vstack([E, np.eye(d), -np.eye(d)])
        E /= np.linalg.norm(E, axis=1)[:, None]
        f = np.concatenate([rng.uniform(0.5, 2.0, size=3 * d), np.full(2 * d, 1.0)])
        C, R = _facet_balls(E, f, cap=10.0)
        for u in range(len(f)):
            others = np.arange(len(f)) != u
            _, r = _chebyshev(E[others], f[others], cap=10.0, eq=(E[u], f[u]))
            assert abs(R[u] - r) <= 1e-9
            assert abs(E[u] @ C[u] - f[u]) <= 1e-9
            assert np.all(E[others] @ C[u] + R[u] <= f[others] + 1e-9)
            checked += 1
            redundant += R[u] < -1e-6
    assert checked > 200 and redundant > 20


def _nine_parameter_mpqp(seed: int) -> Problem:
    """A strictly convex mp-QP with 9 parameters (above QHULL_MAX_DIM: facets by LPs, as the
    longitudinal autopilot's), 3 variables, 6 constraints, the unit box."""
    rng = np.random.default_rng(seed)
    d, n, m = 9, 3, 6
    M = rng.normal(size=(n, n))
    return Problem(Q=M @ M.T + n * np.eye(n), H=rng.normal(size=(n, d)), c=rng.normal(size=n),
                   A=rng.normal(size=(m, n)), b=rng.uniform(0.5, 1.5, m),
                   F=0.5 * rng.normal(size=(m, d)), A_t=np.vstack([np.eye(d), -np.eye(d)]),
                   b_t=np.ones(2 * d))


def _same_partition(a, b) -> None:
    assert [r.active for r in a.regions] == [r.active for r in b.regions]
    for ra, rb in zip(a.regions, b.regions):
        assert np.array_equal(ra.K, rb.K) and np.array_equal(ra.k, rb.k)
        assert np.array_equal(ra.E, rb.E) and np.array_equal(ra.f, rb.f)


def test_nine_parameter_facets_by_one_lp_or_row_by_row_give_the_same_partition(monkeypatch):
    """At d = 9 (no Qhull) the joint facet LP and the row-by-row LPs (what ``_facets_lp`` falls
    back to when HiGHS reports no optimum) find the same regions, in the same order, with the
    same laws (37 regions here)."""
    import companion.theory.mpqp as mpqp_module
    problem = _nine_parameter_mpqp(1)
    joint = solve(problem)
    monkeypatch.setattr(mpqp_module, "_facet_balls", lambda E, f, cap: None)
    one_by_one = solve(problem)
    assert len(joint.regions) == len(one_by_one.regions) > 20
    _same_partition(joint, one_by_one)


@pytest.mark.slow
def test_the_longitudinal_autopilot_builds_the_same_by_one_lp_or_row_by_row(monkeypatch):
    """The 9-parameter longitudinal axis (151 regions): the same regions, order and laws both
    ways; only region centres may differ (elongated regions: another point of the same optimal
    face), and here they do, so the case the joint LP changes is exercised (about 10 s)."""
    import companion.theory.mpqp as mpqp_module
    from companion.flight.autopilot import DEFAULT_MODEL, AutopilotConfig, longitudinal_mpc
    from contract.linear_model import LinearModel
    cfg = AutopilotConfig()
    problem = longitudinal_mpc(LinearModel.load(DEFAULT_MODEL), cfg).to_mpqp()
    joint = solve(problem, coverage_samples=cfg.coverage_samples, seed=cfg.seed)
    monkeypatch.setattr(mpqp_module, "_facet_balls", lambda E, f, cap: None)
    one_by_one = solve(problem, coverage_samples=cfg.coverage_samples, seed=cfg.seed)
    assert len(joint.regions) == len(one_by_one.regions) == 151
    _same_partition(joint, one_by_one)
    assert max(np.abs(a.center - b.center).max()
               for a, b in zip(joint.regions, one_by_one.regions)) > 1e-6


def test_saved_tree_is_loaded_not_rebuilt(tmp_path, di_solutions, monkeypatch):
    from companion.theory.point_location import HyperplaneTree
    _, sol = di_solutions[(10, 10)]
    sol.save(tmp_path / "s.npz")

    def no_build(self, vertices):
        raise AssertionError("tree rebuilt on load")
    monkeypatch.setattr(HyperplaneTree, "_build", no_build)
    back = type(sol).load(tmp_path / "s.npz")
    assert back.tree.n_nodes == sol.tree.n_nodes
    thetas = np.random.default_rng(14).uniform(-10, 10, size=(2000, 2))
    assert np.array_equal(back.locate_batch(thetas), sol.locate_batch(thetas))
    assert [back.tree.locate_one(t) for t in thetas[:100]] == [sol.tree.locate_one(t) for t in thetas[:100]]


def integer_mpqp(seed: int) -> Problem:
    """Small-integer data: coincident facet hyperplanes, repeated rows, vertices where more
    constraints are active than there are decision variables, weakly active constraints."""
    rng = np.random.default_rng(seed)
    d, n, m = int(rng.integers(2, 4)), int(rng.integers(1, 4)), int(rng.integers(3, 9))
    ints = lambda *shape: rng.integers(-1, 2, shape).astype(float)  # noqa: E731
    return Problem(Q=np.diag(rng.integers(1, 3, n).astype(float)), H=ints(n, d), c=ints(n),
                   A=ints(m, n), b=rng.integers(0, 2, m).astype(float), F=ints(m, d),
                   A_t=np.vstack([np.eye(d), -np.eye(d)]), b_t=np.full(2 * d, 2.0))


@pytest.mark.parametrize("seed", range(16))
def test_degenerate_integer_mpqps_have_no_holes(seed):
    problem = integer_mpqp(seed)
    sol = solve(problem, seed=seed)
    thetas = np.random.default_rng(5000 + seed).uniform(-2, 2, size=(3000, problem.n_theta))
    cmp = compare_online(problem, sol, thetas)
    assert cmp.ok, f"seed {seed}: {cmp}"
    assert cmp.max_error < 1e-6
