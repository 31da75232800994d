"""``trajopt``: whole-trajectory optimisation (CasADi + IPOPT), end effector on the task path.

Representation. A uniform time grid of ``K`` knots ``tau_k = t_0 + k h``,
``h = T / (K - 1)`` over the duration ``T`` (s). The decision variables are
the knot states ``(q_k, qd_k, qdd_k)`` (rad, rad/s, rad/s^2) and one
constant jerk ``j_k`` (rad/s^3) per interval, integrated exactly:

    qdd(tau_k + u) = qdd_k + j_k u
    qd(tau_k + u)  = qd_k + qdd_k u + j_k u^2 / 2
    q(tau_k + u)   = q_k + qd_k u + qdd_k u^2 / 2 + j_k u^3 / 6,     0 <= u <= h,

with the continuity equations ``(q, qd, qdd)(tau_k + h) = (q, qd, qdd)_{k+1}``.
The result is therefore a C2 piecewise cubic whose ``PPoly`` is the exact
representation of the returned :class:`~planner.trajectory.Trajectory`.
(``qd, qdd, j`` are optimised in units of ``v_max, a_max, j_max`` for
scaling; everything below is stated in physical units.)

Hard constraints (``lo, hi, v_max, a_max, j_max`` from ``limits``):

* rest to rest: ``q_0 = q_first``, ``q_{K-1} = q_last`` (the first and last
  waypoints), ``qd = qdd = 0`` at both ends;
* jerk: ``|j_k| <= j_max`` (exact: the jerk is piecewise constant);
* acceleration: ``|qdd_k| <= a_max`` at the knots (exact: it is linear);
* velocity: the quadratic ``qd`` on each interval lies in the convex hull of
  its Bernstein coefficients ``qd_k, qd_k + qdd_k h / 2, qd_{k+1}``, so
  bounding those three by ``v_max`` bounds ``qd`` at *every* instant
  (sufficient, slightly conservative: the middle coefficient is a control
  point, not a value);
* position: likewise the cubic ``q`` on each interval lies in the hull of
  ``q_k, q_k + qd_k h / 3, q_k + 2 qd_k h / 3 + qdd_k h^2 / 6, q_{k+1}``,
  each bounded by ``[lo, hi]`` (for joints with finite limits);
* end effector on the task path: ``tip(q(tau_k)) = path.point(sigma_k)`` at
  every knot, with one path parameter ``sigma_k`` per knot (a decision
  variable), monotone along the trajectory and pinned to ``s_first`` and
  ``s_last`` at the ends; optionally also at ``path_subsamples`` interior
  instants per interval (default 0: interior path equalities leave about one
  degree of freedom per interval and IPOPT then converges very slowly).
  Between the constrained instants the tip is not constrained: the measured
  deviation there is reported by the tests, not guaranteed;
* clearance: at every knot and at ``clearance_subsamples`` (default 1)
  interior instants per interval, for every obstacle capsule ``(A, B, r)``
  (:meth:`planner.obstacles.Sphere.capsule` etc.) and every link segment
  (joint ``i`` to joint ``i+1``, capsule radius ``r_link``), at
  ``samples_per_link`` equally spaced points ``p`` of the segment:
  ``dist(p, [A, B]) - r - r_link >= clearance`` (m). This is a sampled,
  smooth model of the exact (coal) distance; the obstacle capsules contain
  the obstacles, so the model is conservative for a column, and sampling
  (in time and along the link) can miss a little.

Objective (dimensionless), minimised:

    J = (1 / (T nq)) sum_k h sum_j (j_kj / j_max,j)^2                  (mean squared normalised jerk)
      + polynomial_weight * mean_{k, i} ((Z_i(q_k) - P_k(X_i(q_k))) / L)^2   (configuration polynomial, soft)
      + reference_weight  * mean_{k, j} (q_kj - q_ref,kj)^2               (rad^2, soft)

where the first term is the exact integral of the squared jerk (it is
piecewise constant); ``(X_i, Z_i)`` are the in-plane coordinates
(:mod:`planner.shape`) of the pitch joints ``2..N`` and the tip at knot
``k``, ``L`` is the arm's reach, ``P_k`` is a configuration polynomial of
the degree of the waypoint nearest to knot ``k`` in nominal time (``2 + 1``
in an obstacle region, ``2`` in free space, or ``degrees`` per waypoint), and
``q_ref,k`` is the waypoint configuration linearly interpolated at knot
``k``'s nominal time (a weak regulariser that keeps the redundancy near
the IK solution). ``P_k`` is *not* fixed to the waypoint's fit: its
coefficients ``a_1..a_m`` (``a_0 = 0``) are decision variables per knot, so
the term is the least-squares residual of the arm against the best
polynomial of the waypoint's degree (a fixed polynomial whose tip is off
the path, as with synthetic waypoints, made IPOPT stall). When IK
``coefficients`` are given, they are fixed instead. The polynomial term is
what makes the arm keep a polynomial shape; it is soft, so the shape
changes smoothly across a transition instead of jumping.

Timing. The knot time ``tau`` maps to the waypoints' nominal time
``t_0 + tau (t_last - t_0) / T`` for the references. Default ``T``: the
nominal duration, or, when longer, the time the waypoint sequence takes at
the velocity limits, ``sum_i max_j |q_{i+1,j} - q_ij| / v_max,j``
(a heuristic: the optimiser may cut corners). Default ``K = 60``.

Warm start: the waypoints interpolated to the knots; ``qd, qdd, j`` from
finite differences of that, clipped to the limits; ``sigma`` interpolated
from the waypoints' ``s``.

Solver. The NLP (exact Hessian from CasADi SX) is built once per problem
structure and reused with new parameters (DESIGN section 4). The structure is
what shapes the expression graph: ``n_knots``, ``nq``, the number of obstacle
capsules, ``path_subsamples``, ``clearance_subsamples``, ``samples_per_link``,
the highest polynomial degree, which joints have finite position limits, the
arm's symbolic kinematics and the path's CasADi form (both keyed by a digest of
their serialised expression graphs) and the IPOPT options. Everything that
depends on the waypoints is a parameter or a bound: the knot step ``h`` and the
duration ``T``, the velocity/acceleration/jerk limits, the reference
configurations ``q_ref``, the fixed ``a_0`` of given coefficients, the obstacle
capsules ``(A, B, r)``, the link radius, shoulder height and reach, the weights
and the direction of the path parameter (parameters ``p``); the start and end
states, position limits and clearance (bounds); the warm start (``x0``). Up
to :data:`CACHE_SIZE` built NLPs are kept (:func:`cache_info`,
:func:`clear_cache`); ``info`` says whether the solver was reused and how long
this call spent building (``build_time_s``, ~0 when reused) and solving
(``solve_time_s``). The NLP is then solved
by IPOPT. Anything but ``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``
raises :class:`TrajoptError`; after a success the limits are re-checked on
the ``dt_sample`` grid (relative ``LIMIT_RTOL``) and the knot deviation
from the path is measured with Pinocchio, and a violation also raises.

Path genericity. ``path.point`` is called with a CasADi symbol; if it
cannot take one (the project's :class:`~planner.paths.SemicirclePath` uses
NumPy), a :class:`SemicirclePath` is written out explicitly
(``(R cos s, R sin s, z)``); any other path must accept CasADi expressions
or have a ``casadi_point(s)`` method.
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.interpolate import PPoly

from planner.ik.polynomial import fit_coefficients
from planner.obstacles import link_clearances
from planner.kinematics import SymbolicKinematics, chain_points_function
from planner.paths import SemicirclePath
from planner.smoothing.raw import check_inputs, reject_options
from planner.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits

#: relative tolerance of the limit check on the sampled result
LIMIT_RTOL = 1e-6
#: the first/last waypoint's tip must lie this close to the path (m)
ENDPOINT_TOL = 1e-6
#: knot deviation from the path above which a "successful" solve is rejected (m)
KNOT_DEVIATION_TOL = 1e-6
#: IPOPT statuses accepted as a solution
ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
DEFAULT_KNOTS = 60


class TrajoptError(RuntimeError):
    """The optimisation did not produce a feasible trajectory.

    Attributes:
        status: IPOPT's return status (or ``"check_failed"``).
        info: solver facts (iterations, objective, ...).
    """

    def __init__(self, message: str, status: str, info: dict | None = None):
        super().__init__(message)
        self.status = status
        self.info = dict(info or {})


def symbolic_path_point(path, check_at: Sequence[float] = (0.0,)):
    """``s (CasADi scalar) -> 3x1`` point of ``path`` (see the module docstring).

    Order: ``path.casadi_point``; the explicit formula of a
    :class:`~planner.paths.SemicirclePath`; ``path.point`` called on a CasADi
    symbol. Whatever is chosen must reproduce ``path.point`` (NumPy) at the
    parameters ``check_at`` to 1e-12 m, because NumPy can silently turn a
    symbol into NaN instead of failing.
    """
    s = ca.SX.sym("s")
    if hasattr(path, "casadi_point"):
        expr = path.casadi_point(s)
    elif isinstance(path, SemicirclePath):
        R, z = float(path.radius), float(path.height)
        expr = ca.vertcat(R * ca.cos(s), R * ca.sin(s), z)
    else:
        try:
            expr = path.point(s)
            expr = expr if isinstance(expr, (ca.SX, ca.MX)) else ca.SX(expr)
        except Exception as e:
            raise ValueError(
                f"trajopt: {type(path).__name__}.point does not accept CasADi expressions ({e}); "
                "give the path a casadi_point(s) method"
            ) from None
    try:
        f = ca.Function("path_point", [s], [ca.reshape(expr, 3, 1)])
        ok = all(
            np.allclose(np.asarray(f(float(v))).ravel(), np.asarray(path.point(float(v)), float).ravel(),
                        rtol=0.0, atol=1e-12)
            for v in check_at
        )
    except Exception:
        ok = False
    if not ok:
        raise ValueError(
            f"trajopt: the CasADi form of {type(path).__name__}.point does not reproduce path.point; "
            "give the path a casadi_point(s) method"
        )
    return f


def _capsules(obstacles) -> list[tuple[np.ndarray, np.ndarray, float]]:
    out = []
    for ob in obstacles:
        try:
            A, B, r = ob.capsule() if hasattr(ob, "capsule") else ob
        except NotImplementedError as e:
            raise ValueError(f"trajopt: obstacle {getattr(ob, 'name', ob)!r} has no capsule: {e}") from None
        out.append((np.asarray(A, float).reshape(3), np.asarray(B, float).reshape(3), float(r)))
    return out


def default_duration(waypoints: Waypoints, vmax: np.ndarray) -> float:
    """``max(nominal, sum_i max_j |dq_ij| / v_max_j)`` (s), see the module docstring."""
    nominal = float(waypoints.t[-1] - waypoints.t[0])
    at_limits = float(np.sum(np.max(np.abs(np.diff(waypoints.q, axis=0)) / vmax[None, :], axis=1)))
    return max(nominal, at_limits)


def _polynomial_data(waypoints: Waypoints, coefficients, degrees) -> tuple[np.ndarray, np.ndarray | None]:
    """Per waypoint: the polynomial degree (M,), and the given coefficients (M, m+1) or None."""
    m_wp = waypoints.n
    if coefficients is not None:
        coefs = [np.asarray(c, float).ravel() for c in coefficients]
        if len(coefs) != m_wp or any(c.size < 2 for c in coefs):
            raise ValueError(f"trajopt: coefficients must hold {m_wp} vectors (a0, a1, ...) of length >= 2")
        width = max(c.size for c in coefs)
        fixed = np.zeros((m_wp, width))
        for i, c in enumerate(coefs):
            fixed[i, : c.size] = c
        if not np.all(np.isfinite(fixed)):
            raise ValueError("trajopt: coefficients must be finite")
        return np.array([c.size - 1 for c in coefs]), fixed
    if degrees is None:
        return np.where(waypoints.region > 0, 3, 2), None
    deg = np.asarray(degrees, dtype=int).ravel()
    if deg.shape != (m_wp,) or np.any(deg < 1):
        raise ValueError(f"trajopt: degrees must be {m_wp} integers >= 1")
    return deg, None


# --------------------------------------------------------------------------- build once per structure
#: parameters of the cached NLP, in the order of the parameter vector ``p`` (sizes in :func:`_build`)
_PARAMETERS = ("h", "T", "vmax", "amax", "jmax", "r_link", "z_sh", "reach", "direction",
               "w_poly", "w_ref", "q_ref", "a0", "capsules")


@dataclass(frozen=True, eq=False)
class _Structure:
    """What fixes the NLP's shape (and so its CasADi graph): the cache key's readable part."""

    n_knots: int
    nq: int
    n_obstacles: int
    path_subsamples: int
    clearance_subsamples: int
    samples_per_link: int
    max_degree: int
    finite_joints: tuple[int, ...]

    def key(self) -> tuple:
        return (self.n_knots, self.nq, self.n_obstacles, self.path_subsamples, self.clearance_subsamples,
                self.samples_per_link, self.max_degree, self.finite_joints)


@dataclass(frozen=True, eq=False)
class _Problem:
    """A built NLP: the IPOPT solver and the functions to read its result, all of ``(x, p)``.

    ``lbg``/``ubg`` are the templates of the constraint bounds; the rows that depend on
    the call's numbers (position limits, clearance) are filled per call.
    """

    structure: _Structure
    solver: ca.Function
    parts: ca.Function
    g_fun: ca.Function
    lbg: np.ndarray
    ubg: np.ndarray
    rows_pos: tuple[slice, ...]
    rows_path: slice
    rows_clear: slice | None
    param_sizes: dict[str, int]
    n_variables: int
    n_constraints: int
    build_time_s: float
    uses: list = field(default_factory=lambda: [0])

    def parameters(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """The parameter vector ``p`` from named values (column-major like ``ca.vec``)."""
        out = []
        for name in _PARAMETERS:
            v = np.asarray(values[name], dtype=float).ravel(order="F")
            if v.size != self.param_sizes[name]:
                raise ValueError(f"trajopt: parameter {name} has {v.size} values, the NLP expects {self.param_sizes[name]}")
            out.append(v)
        return np.concatenate(out)


#: built NLPs by structure key (least recently used first); see :func:`cache_info`
_CACHE: OrderedDict[tuple, _Problem] = OrderedDict()
#: how many built NLPs are kept
CACHE_SIZE = 16


def clear_cache() -> None:
    """Forget every built NLP (the next call of each structure builds again)."""
    _CACHE.clear()


def cache_info() -> list[dict]:
    """One entry per cached NLP: its structure, build time (s) and how many solves used it."""
    return [{**{k: getattr(p.structure, k) for k in _Structure.__dataclass_fields__},
             "build_time_s": p.build_time_s, "uses": p.uses[0]} for p in _CACHE.values()]


def _function_key(f: ca.Function) -> str:
    """A digest of a CasADi function's full serialisation (its exact expression graph)."""
    return hashlib.sha1(f.serialize().encode()).hexdigest()


def _get_problem(arm, point_of: ca.Function, structure: _Structure, opts: dict) -> tuple[_Problem, bool]:
    """The cached NLP of this structure, arm kinematics, path and solver options, building it if needed.

    Returns ``(problem, reused)``.
    """
    kin = SymbolicKinematics(arm.model)
    chain = chain_points_function(kin, arm.tip_frame)
    key = (structure.key(), _function_key(chain), _function_key(point_of),
           tuple(sorted((k, repr(v)) for k, v in opts.items())))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key], True
    problem = _build(chain, point_of, structure, opts)
    _CACHE[key] = problem
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return problem, False


def _build(chain: ca.Function, point_of: ca.Function, st: _Structure, opts: dict) -> _Problem:
    """Build the NLP of the module docstring with every waypoint-dependent number a parameter."""
    start = time.perf_counter()
    K, nq, S, Sc = st.n_knots, st.nq, st.path_subsamples, st.clearance_subsamples
    m_deg, n_obs = st.max_degree, st.n_obstacles
    sizes = {"h": 1, "T": 1, "vmax": nq, "amax": nq, "jmax": nq, "r_link": 1, "z_sh": 1, "reach": 1,
             "direction": 1, "w_poly": 1, "w_ref": 1, "q_ref": nq * K, "a0": K, "capsules": 7 * n_obs}
    par = {name: ca.SX.sym(name, sizes[name]) for name in _PARAMETERS}
    h, T, r_link, z_sh, reach = par["h"], par["T"], par["r_link"], par["z_sh"], par["reach"]
    direction, w_poly, w_ref = par["direction"], par["w_poly"], par["w_ref"]
    q_ref = ca.reshape(par["q_ref"], nq, K)  # column k = knot k (the values are passed as q_ref.T)
    a0 = par["a0"]
    caps = ca.reshape(par["capsules"], 7, n_obs) if n_obs else ca.SX(7, 0)  # rows: A (3), B (3), r

    Q = ca.SX.sym("q", nq, K)
    V = ca.SX.sym("v", nq, K)  # qd / v_max
    A = ca.SX.sym("a", nq, K)  # qdd / a_max
    J = ca.SX.sym("j", nq, K - 1)  # jerk / j_max
    SIG = ca.SX.sym("sig", 1, K)
    SUB = ca.SX.sym("sub", S, K - 1) if S else ca.SX(0, K - 1)
    COEF = ca.SX.sym("coef", m_deg, K)  # a1..am of each knot's configuration polynomial
    vm, am, jm = par["vmax"], par["amax"], par["jmax"]
    qd = ca.diag(vm) @ V
    qdd = ca.diag(am) @ A
    jk = ca.diag(jm) @ J

    g, lbg, ubg = [], [], []

    def add(expr, lb, ub) -> slice:
        """Append constraints ``lb <= expr <= ub``; returns their rows in ``g``."""
        first = sum(e.numel() for e in g)
        expr = ca.vec(expr)
        g.append(expr)
        size = expr.numel()
        lbg.append(np.broadcast_to(np.asarray(lb, float), (size,)).ravel().copy())
        ubg.append(np.broadcast_to(np.asarray(ub, float), (size,)).ravel().copy())
        return slice(first, first + size)

    # exact integration of the constant jerk (linear equalities), scaled per joint
    q0_, v0_, a0_ = Q[:, :-1], qd[:, :-1], qdd[:, :-1]
    add(q0_ + v0_ * h + a0_ * h**2 / 2 + jk * h**3 / 6 - Q[:, 1:], 0.0, 0.0)
    add(ca.diag(1.0 / vm) @ (v0_ + a0_ * h + jk * h**2 / 2 - qd[:, 1:]), 0.0, 0.0)
    add(ca.diag(1.0 / am) @ (a0_ + jk * h - qdd[:, 1:]), 0.0, 0.0)
    # velocity: middle Bernstein coefficient of the quadratic qd on every interval
    add(ca.diag(1.0 / vm) @ (v0_ + a0_ * h / 2), -1.0, 1.0)
    # position: inner Bernstein coefficients of the cubic q (joints with finite limits; bounds per call)
    finite = list(st.finite_joints)
    rows_pos = []
    if finite:
        b1 = q0_ + v0_ * h / 3
        b2 = q0_ + 2 * v0_ * h / 3 + a0_ * h**2 / 6
        for b in (b1, b2):
            rows_pos.append(add(b[finite, :], -np.inf, np.inf))

    # instants with path and clearance constraints: the knots, and interior
    # sub-samples (``path_subsamples`` with the path equality, ``clearance_subsamples``
    # with the clearance). The first and last knot are fixed by bounds and checked
    # in smooth(): constraints on them would be constant rows, which make the equality
    # Jacobian rank deficient.
    cache: dict[tuple[int, int, int], ca.SX] = {}

    def chain_at(k: int, i: int, n_sub: int) -> ca.SX:
        """Chain points at ``tau_k + h i / (n_sub + 1)``."""
        key = (k, i, n_sub) if i else (k, 0, 0)
        if key not in cache:
            u = h * i / (n_sub + 1)
            qu = Q[:, k] + qd[:, k] * u + qdd[:, k] * u**2 / 2 + jk[:, k] * u**3 / 6 if i else Q[:, k]
            cache[key] = chain(qu)
        return cache[key]

    path_res = [chain_at(k, 0, 0)[:, -1] - point_of(SIG[0, k]) for k in range(1, K - 1)]
    path_res += [chain_at(k, i + 1, S)[:, -1] - point_of(SUB[i, k]) for k in range(K - 1) for i in range(S)]
    clear_points = [chain_at(k, 0, 0) for k in range(1, K - 1)]
    clear_points += [chain_at(k, i + 1, Sc) for k in range(K - 1) for i in range(Sc)]
    clear = [link_clearances(pts, caps, r_link, int(st.samples_per_link)) for pts in clear_points] if n_obs else []
    rows_path = add(ca.vertcat(*path_res), 0.0, 0.0)
    # monotone path parameter along the trajectory
    seq = []
    for k in range(K - 1):
        seq.append(SIG[0, k])
        seq.extend(SUB[i, k] for i in range(S))
    seq.append(SIG[0, K - 1])
    seq = ca.vertcat(*seq)
    add(direction * (seq[1:] - seq[:-1]), 0.0, np.inf)
    rows_clear = add(ca.vertcat(*clear), -np.inf, np.inf) if clear else None  # lower bound per call

    # objective
    f_jerk = ca.sumsqr(J) * h / (T * nq)
    res = []
    for k in range(K):
        pts = chain_at(k, 0, 0)
        c0, s0 = ca.cos(Q[0, k]), ca.sin(Q[0, k])
        X = c0 * pts[0, 1:] + s0 * pts[1, 1:]
        Z = pts[2, 1:] - z_sh
        Pz = a0[k] + sum(COEF[i - 1, k] * X**i for i in range(1, m_deg + 1))
        res.append(ca.vec(Z - Pz) / reach)
    res = ca.vertcat(*res)
    f_poly = ca.sumsqr(res) / res.numel()
    f_ref = ca.sumsqr(Q - q_ref) / (K * nq)
    f = f_jerk + w_poly * f_poly + w_ref * f_ref

    x = ca.vertcat(ca.vec(Q), ca.vec(V), ca.vec(A), ca.vec(J), ca.vec(SIG), ca.vec(SUB), ca.vec(COEF))
    p = ca.vertcat(*(par[name] for name in _PARAMETERS))
    G = ca.vertcat(*g)
    solver = ca.nlpsol("trajopt", "ipopt", {"x": x, "f": f, "g": G, "p": p}, opts)
    parts = ca.Function("parts", [x, p], [f_jerk, f_poly, f_ref])
    g_fun = ca.Function("g", [x, p], [G])
    return _Problem(structure=st, solver=solver, parts=parts, g_fun=g_fun, lbg=np.concatenate(lbg),
                    ubg=np.concatenate(ubg), rows_pos=tuple(rows_pos), rows_path=rows_path, rows_clear=rows_clear,
                    param_sizes=sizes, n_variables=int(x.numel()), n_constraints=int(G.numel()),
                    build_time_s=time.perf_counter() - start)


def smooth(
    waypoints: Waypoints,
    limits: JointLimits,
    *,
    dt_sample: float = 1e-3,
    arm=None,
    path=None,
    obstacles: Sequence = (),
    clearance: float = 0.0,
    polynomial_weight: float = 1e3,
    reference_weight: float = 1e-2,
    duration: float | None = None,
    n_knots: int | None = None,
    path_subsamples: int = 0,
    clearance_subsamples: int = 1,
    samples_per_link: int = 9,
    coefficients: Sequence | None = None,
    degrees: Sequence[int] | None = None,
    max_iter: int = 1000,
    solver_options: dict | None = None,
    **options,
) -> Trajectory:
    """Minimum-jerk whole-trajectory optimisation with the tip on ``path`` (see module docstring).

    Args:
        arm: the N-link planar arm (:func:`robots.nlink_arm`), required: its
            Pinocchio model gives the CasADi forward kinematics.
        path: the task path (``point(s)``, e.g. :class:`~planner.paths.SemicirclePath`), required.
        obstacles: obstacles with ``capsule()`` or ``(A, B, r)`` tuples (m).
        clearance: minimum modelled link-obstacle distance, m.
        polynomial_weight, reference_weight: weights of the soft terms (dimensionless).
        duration: ``T`` in s (default: :func:`default_duration`).
        n_knots: ``K`` (default 60, at least 4).
        path_subsamples: interior instants per interval where the tip is also held on the path
            (default 0: knots only; interior path equalities leave the optimiser about
            one degree of freedom per interval and make IPOPT converge very slowly).
        clearance_subsamples: interior instants per interval with clearance constraints.
        samples_per_link: points per link segment for the clearance constraints (>= 2).
        coefficients: optional per-waypoint IK polynomial coefficients (lowest order first).
        degrees: optional per-waypoint polynomial degree for the fitted polynomials.
        max_iter, solver_options: IPOPT settings (``solver_options`` are passed as ``ipopt.*``).

    ``info``: ``status``, ``iterations``, ``objective``, ``objective_jerk``,
    ``objective_polynomial``, ``objective_reference``, ``n_knots``,
    ``duration_s``, ``nominal_duration_s``, ``build_time_s`` (this call's NLP
    lookup and, when not reused, build), ``solve_time_s``, ``solver_reused``,
    ``solver_build_time_s`` (when the cached NLP was built), ``solver_uses``,
    ``knot_path_deviation_max_m``,
    ``model_clearance_min_m`` (of the smooth model, at the constrained
    instants; inf without obstacles), ``peak_velocity_ratio``,
    ``peak_acceleration_ratio``, ``peak_jerk_ratio``.

    Raises:
        ValueError: missing ``arm``/``path``, malformed options, end waypoints off the path.
        TrajoptError: IPOPT failed, or the result fails the independent checks.
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("trajopt", options)
    if arm is None or path is None:
        missing = [n for n, v in (("arm", arm), ("path", path)) if v is None]
        raise ValueError(f"trajopt needs the keyword option(s) {', '.join(missing)} (forward kinematics and task path)")
    if not getattr(arm, "is_planar_chain", False):
        raise ValueError("trajopt needs an N-link planar arm (robots.nlink_arm)")
    if arm.nq != waypoints.nq:
        raise ValueError(f"arm has {arm.nq} joints, the waypoints {waypoints.nq}")
    K = DEFAULT_KNOTS if n_knots is None else int(n_knots)
    if K < 4:
        raise ValueError(f"n_knots must be >= 4, got {n_knots}")
    S = int(path_subsamples)
    Sc = int(clearance_subsamples)
    if S < 0 or Sc < 0:
        raise ValueError("path_subsamples and clearance_subsamples must be >= 0")
    if int(samples_per_link) < 2:
        raise ValueError("samples_per_link must be >= 2")
    if polynomial_weight < 0 or reference_weight < 0:
        raise ValueError("weights must be >= 0")
    if not np.isfinite(clearance):
        raise ValueError("clearance must be finite")

    start = time.perf_counter()
    nq = waypoints.nq
    vmax = np.asarray(limits.velocity, float)
    amax = np.asarray(limits.acceleration, float)
    jmax = np.asarray(limits.jerk, float)
    lo = np.asarray(limits.lower, float)
    hi = np.asarray(limits.upper, float)
    nominal = float(waypoints.t[-1] - waypoints.t[0])
    T = default_duration(waypoints, vmax) if duration is None else float(duration)
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"duration must be positive, got {duration}")
    h = T / (K - 1)
    if dt_sample > h:
        raise ValueError(f"dt_sample ({dt_sample} s) must not exceed the knot step ({h} s)")
    capsules = _capsules(obstacles)
    s_first, s_last = float(waypoints.s[0]), float(waypoints.s[-1])
    point_of = symbolic_path_point(path, (s_first, 0.5 * (s_first + s_last), s_last))
    for label, q_end, s_end in (("first", waypoints.q[0], s_first), ("last", waypoints.q[-1], s_last)):
        gap = float(np.linalg.norm(arm.tip_position(q_end) - np.asarray(path.point(s_end), float)))
        if gap > ENDPOINT_TOL:
            raise ValueError(f"trajopt: the {label} waypoint's tip is {gap:.3g} m from path.point(s) (> {ENDPOINT_TOL} m)")
    direction = 1.0 if s_last >= s_first else -1.0
    s_lo, s_hi = min(s_first, s_last), max(s_first, s_last)

    # references at the knots (nominal time of each knot)
    tau = np.arange(K) * h
    t_nom = waypoints.t[0] + tau * (nominal / T)
    q_ref = np.column_stack([np.interp(t_nom, waypoints.t, waypoints.q[:, j]) for j in range(nq)])
    nearest = np.clip(np.rint((t_nom - waypoints.t[0]) / waypoints.dt).astype(int), 0, waypoints.n - 1)
    deg_wp, fixed_coef = _polynomial_data(waypoints, coefficients, degrees)
    deg_k = deg_wp[nearest]
    m_deg = int(np.max(deg_wp))

    # ---------------------------------------------------------------- the NLP: built once per structure
    opts = {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": 1e-6,
        "ipopt.constr_viol_tol": 1e-9,
        "ipopt.acceptable_tol": 1e-4,
        "ipopt.acceptable_constr_viol_tol": 1e-8,
        "ipopt.acceptable_iter": 10,
        "error_on_fail": False,
    }
    opts.update({(k if k.startswith("ipopt.") else f"ipopt.{k}"): v for k, v in (solver_options or {}).items()})
    finite = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi))
    structure = _Structure(n_knots=K, nq=nq, n_obstacles=len(capsules), path_subsamples=S,
                           clearance_subsamples=Sc, samples_per_link=int(samples_per_link), max_degree=m_deg,
                           finite_joints=tuple(int(j) for j in finite))
    t_build = time.perf_counter()
    problem, reused = _get_problem(arm, point_of, structure, opts)
    build_time = time.perf_counter() - t_build  # the lookup (and the build, when not reused)
    problem.uses[0] += 1
    a0_k = fixed_coef[nearest, 0] if fixed_coef is not None else np.zeros(K)
    cap_values = np.array([np.concatenate([Acap, Bcap, [r]]) for Acap, Bcap, r in capsules]).T.reshape(7, len(capsules))
    p_val = problem.parameters({
        "h": h, "T": T, "vmax": vmax, "amax": amax, "jmax": jmax, "r_link": float(arm.link_radius),
        "z_sh": float(arm.shoulder_height), "reach": float(arm.reach), "direction": direction,
        "w_poly": float(polynomial_weight), "w_ref": float(reference_weight), "q_ref": q_ref.T, "a0": a0_k,
        "capsules": cap_values,
    })
    lbg_all, ubg_all = problem.lbg.copy(), problem.ubg.copy()
    for rows in problem.rows_pos:
        lbg_all[rows] = np.tile(lo[finite], K - 1)
        ubg_all[rows] = np.tile(hi[finite], K - 1)
    rows_path, rows_clear = problem.rows_path, problem.rows_clear
    n_clear = 0 if rows_clear is None else rows_clear.stop - rows_clear.start
    if n_clear:
        lbg_all[rows_clear] = float(clearance)
    # bounds (column-major vec: joint index fastest)
    qlo = np.tile(np.where(np.isfinite(lo), lo, -np.inf), K)
    qhi = np.tile(np.where(np.isfinite(hi), hi, np.inf), K)
    qlo[:nq] = qhi[:nq] = waypoints.q[0]
    qlo[-nq:] = qhi[-nq:] = waypoints.q[-1]
    vlo, vhi = -np.ones(nq * K), np.ones(nq * K)
    for arr in (vlo, vhi):
        arr[:nq] = 0.0
        arr[-nq:] = 0.0
    alo, ahi = vlo.copy(), vhi.copy()
    jlo, jhi = -np.ones(nq * (K - 1)), np.ones(nq * (K - 1))
    slo, shi = np.full(K, s_lo), np.full(K, s_hi)
    slo[0] = shi[0] = s_first
    slo[-1] = shi[-1] = s_last
    sublo, subhi = np.full(S * (K - 1), s_lo), np.full(S * (K - 1), s_hi)
    # polynomial coefficients: free up to each knot's degree (zero above it), or fixed to the given ones
    if fixed_coef is not None:
        width = fixed_coef.shape[1]
        c_fix = np.zeros((K, m_deg))
        c_fix[:, : width - 1] = fixed_coef[nearest, 1:]
        clo = chi = c_fix.ravel()
        c_ws = c_fix
    else:
        free = np.arange(m_deg)[None, :] < deg_k[:, None]  # (K, m)
        clo = np.where(free, -np.inf, 0.0).ravel()
        chi = np.where(free, np.inf, 0.0).ravel()
        c_ws = np.zeros((K, m_deg))
        for k in range(K):
            c_ws[k, : deg_k[k]] = fit_coefficients(arm, q_ref[k], int(deg_k[k]))[1:]
    lbx = np.concatenate([qlo, vlo, alo, jlo, slo, sublo, clo])
    ubx = np.concatenate([qhi, vhi, ahi, jhi, shi, subhi, chi])

    # warm start: waypoints at the knots, finite differences clipped to the limits
    qd_ws = np.clip(np.gradient(q_ref, h, axis=0) / vmax, -1, 1)
    qd_ws[[0, -1]] = 0.0
    qdd_ws = np.clip(np.gradient(qd_ws * vmax, h, axis=0) / amax, -1, 1)
    qdd_ws[[0, -1]] = 0.0
    j_ws = np.clip(np.diff(qdd_ws * amax, axis=0) / h / jmax, -1, 1)
    s_knots = np.interp(t_nom, waypoints.t, waypoints.s)
    t_sub = (waypoints.t[0] + (tau[:-1, None] + h * np.arange(1, S + 1)[None, :] / (S + 1)) * (nominal / T))
    s_sub = np.interp(t_sub, waypoints.t, waypoints.s).T  # (S, K-1)
    x0 = np.concatenate([q_ref.ravel(), qd_ws.ravel(), qdd_ws.ravel(), j_ws.ravel(), s_knots,
                         s_sub.ravel(order="F"), c_ws.ravel()])
    x0 = np.clip(x0, lbx, ubx)


    # ---------------------------------------------------------------- solve
    t_solve = time.perf_counter()
    sol = problem.solver(x0=x0, p=p_val, lbx=lbx, ubx=ubx, lbg=lbg_all, ubg=ubg_all)
    solve_time = time.perf_counter() - t_solve
    st = problem.solver.stats()
    status = str(st.get("return_status", "unknown"))
    xs = np.asarray(sol["x"]).ravel()
    info = {
        "status": status,
        "iterations": int(st.get("iter_count", 0)),
        "objective": float(sol["f"]),
        "n_knots": K,
        "path_subsamples": S,
        "clearance_subsamples": Sc,
        "duration_s": T,
        "nominal_duration_s": nominal,
        "build_time_s": build_time,
        "solve_time_s": solve_time,
        "solver_reused": bool(reused),
        "solver_build_time_s": problem.build_time_s,
        "solver_uses": int(problem.uses[0]),
        "n_variables": problem.n_variables,
        "n_constraints": problem.n_constraints,
    }
    fj, fp, fr_ = (float(v) for v in problem.parts(xs, p_val))
    info.update(objective_jerk=fj, objective_polynomial=float(polynomial_weight) * fp,
                objective_reference=float(reference_weight) * fr_)
    if status not in ACCEPTED:
        raise TrajoptError(f"trajopt: IPOPT did not converge ({status}, {info['iterations']} iterations); "
                           "try a longer duration, more knots or a smaller clearance", status,
                           {**info, "x": xs})

    # ---------------------------------------------------------------- result
    n = nq * K
    q_k = xs[:n].reshape(K, nq)
    qd_k = xs[n : 2 * n].reshape(K, nq) * vmax
    qdd_k = xs[2 * n : 3 * n].reshape(K, nq) * amax
    j_k = xs[3 * n : 3 * n + nq * (K - 1)].reshape(K - 1, nq) * jmax
    sig_k = xs[3 * n + nq * (K - 1) : 3 * n + nq * (K - 1) + K]
    # the knot values come from the solver; the polynomial pieces are rebuilt from
    # (q_k, qd_k, qdd_k, j_k) so that the samples are continuous to rounding
    q_k[0], q_k[-1] = waypoints.q[0], waypoints.q[-1]
    c = np.stack([j_k / 6, qdd_k[:-1] / 2, qd_k[:-1], q_k[:-1]])  # (4, K-1, nq), descending powers
    breaks = waypoints.t[0] + tau
    breaks[-1] = waypoints.t[0] + T
    pp = PPoly(c, breaks, extrapolate=False)
    traj = Trajectory.from_ppoly(pp, dt_sample, method="trajopt")
    gv = np.asarray(problem.g_fun(xs, p_val)).ravel()
    knot_dev = max(float(np.linalg.norm(arm.tip_position(q_k[k]) - np.asarray(path.point(sig_k[k]), float)))
                   for k in range(K))
    ratios = {
        "peak_velocity_ratio": float(np.max(np.abs(traj.qd) / vmax)),
        "peak_acceleration_ratio": float(np.max(np.abs(traj.qdd) / amax)),
        "peak_jerk_ratio": float(np.max(np.abs(traj.qddd) / jmax)),
    }
    info.update(ratios)
    info["knot_path_deviation_max_m"] = knot_dev
    info["model_clearance_min_m"] = float(np.min(gv[rows_clear])) if n_clear else float("inf")
    info["path_residual_max_m"] = float(np.max(np.abs(gv[rows_path])))
    # landing: the pieces integrate to the next knot up to the equality tolerance
    end_gap = float(np.max(np.abs(pp(breaks[-1]) - waypoints.q[-1])))
    info["end_gap_rad"] = end_gap
    problems = [f"{k} {v:.9g} > 1" for k, v in ratios.items() if v > 1 + LIMIT_RTOL]
    qs = traj.q
    fin = np.isfinite(lo) & np.isfinite(hi)
    if np.any(qs[:, fin] < lo[fin] - LIMIT_RTOL) or np.any(qs[:, fin] > hi[fin] + LIMIT_RTOL):
        problems.append("position limits")
    if knot_dev > KNOT_DEVIATION_TOL:
        problems.append(f"knot path deviation {knot_dev:.3g} m > {KNOT_DEVIATION_TOL} m")
    if n_clear and info["model_clearance_min_m"] < clearance - 1e-7:
        problems.append(f"model clearance {info['model_clearance_min_m']:.6g} m < {clearance} m")
    if end_gap > 1e-7:
        problems.append(f"end gap {end_gap:.3g} rad")
    if problems:
        raise TrajoptError(f"trajopt: IPOPT reported {status} but the result fails its checks: {'; '.join(problems)}",
                           "check_failed", info)
    elapsed = time.perf_counter() - start
    return Trajectory(t=traj.t, q=traj.q, qd=traj.qd, qdd=traj.qdd, qddd=traj.qddd, method="trajopt",
                      compute_time_s=elapsed, info=info, pp=pp)
