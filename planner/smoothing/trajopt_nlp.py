"""The NLP of ``trajopt`` (whole-trajectory optimisation, end effector on the task path): its structure and graph.

Representation. A uniform time grid of ``K`` knots ``tau_k = t_0 + k h``,
``h = T / (K - 1)`` over the duration ``T`` (s). The decision variables are
the knot states ``(q_k, qd_k, qdd_k)`` (rad, rad/s, rad/s^2) and one
constant jerk ``j_k`` (rad/s^3) per interval, integrated exactly:

    qdd(tau_k + u) = qdd_k + j_k u
    qd(tau_k + u)  = qd_k + qdd_k u + j_k u^2 / 2
    q(tau_k + u)   = q_k + qd_k u + qdd_k u^2 / 2 + j_k u^3 / 6,     0 <= u <= h,

with the continuity equations ``(q, qd, qdd)(tau_k + h) = (q, qd, qdd)_{k+1}``.
The result is therefore a C2 piecewise cubic whose ``PPoly`` is the exact
representation of the returned :class:`~planner.model.trajectory.Trajectory`.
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
* clearance: at every interior knot and at ``clearance_subsamples`` (default 1)
  interior instants per interval (the *constrained instants*), for each of
  the ``n_obstacles`` obstacle capsules ``(A, B, r)`` given *to that instant*
  (:meth:`planner.model.obstacles.Sphere.capsule` etc.; each instant has its
  own set, so a caller with many obstacles gives every instant the ones
  nearest its nominal pose, see
  :meth:`~planner.smoothing.trajopt_solver.TrajectoryOptimizer.solve`) and
  every link segment (joint ``i`` to joint ``i+1``, capsule radius
  ``r_link``), at ``samples_per_link`` equally spaced points ``p`` of the
  segment: ``dist(p, [A, B]) - r - r_link >= clearance`` (m). This is a
  sampled, smooth model of the exact (coal) distance; the obstacle capsules
  contain the obstacles, so the model is conservative for a column, and
  sampling (in time and along the link) can miss a little;
* known geometry (:class:`planner.model.known.KnownGeometry`, when the
  structure has it), at the same instants: the floor, ``z_i - floor_z -
  r_link >= clearance`` at the joints ``1..N`` and the tip (the links are
  straight, so the joints bound the chain against a plane), and the arm's
  base capsule ``(A_b, B_b, r_b)``, cleared by the links from joint 1 on:
  ``dist(P_j, [A_b, B_b]) - r_b - r_link >= clearance`` for the joints
  ``j >= 1`` and ``dist(E, link) - r_b - r_link >= clearance`` for the base
  axis' ends ``E`` and the links from joint 1. Exact for the planar chain:
  its links lie in a vertical plane that holds the base axis, two coplanar
  segments that do not cross are nearest at an end of one of them, and they
  cannot cross while these hold (the motion starts clear and is continuous).

Objective (dimensionless), minimised:

    J = (1 / (T nq)) sum_k h sum_j (j_kj / j_max,j)^2                  (mean squared normalised jerk)
      + polynomial_weight * mean_{k, i} ((Z_i(q_k) - P_k(X_i(q_k))) / L)^2   (configuration polynomial, soft)
      + reference_weight  * mean_{k, j} (q_kj - q_ref,kj)^2               (rad^2, soft)

where the first term is the exact integral of the squared jerk (it is
piecewise constant); ``(X_i, Z_i)`` are the in-plane coordinates
(:mod:`planner.model.shape`) of the pitch joints ``2..N`` and the tip at knot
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

Structure. :class:`planner.smoothing.trajopt_solver.TrajectoryOptimizer` builds the NLP once per problem
structure (:class:`TrajoptStructure`) and solves it many times with new numbers (DESIGN section 4). The
structure is what shapes the expression graph: ``n_knots``, ``nq``, the
number of obstacle capsules and of spheres per link of each constrained
instant, whether the floor and the base are constrained,
``path_subsamples``, ``clearance_subsamples``, ``samples_per_link``, the
highest polynomial degree, which joints have finite position limits, the
arm's symbolic kinematics and the path's CasADi form. Everything that
depends on the waypoints is a parameter or a bound: the knot step ``h`` and
the duration ``T``, the velocity/acceleration/jerk limits, the reference
configurations ``q_ref``, the fixed ``a_0`` of given coefficients, each
instant's obstacle capsules ``(A, B, r)`` and spheres ``(c, rho)``, the
floor height and the base capsule, the link radius,
shoulder height and reach, the weights and the direction of the path
parameter (parameters ``p``); the start and end states, position limits and
clearance (bounds); the warm start (``x0``).

The graph (:func:`build_nlp`) is an MX graph over small SX functions of one instant (tip,
sampled clearances, polynomial residual of one configuration) mapped over
the knots and sub-samples, so its size, its exact derivatives and their
generated C code grow with one instant's expressions, not with ``K`` times
them. Its Hessian of the Lagrangian (``hess_lag``, for the interpreted solver)
is assembled by blocks: the clearance, sphere, floor and base constraints
depend on x only through the constrained instants' configurations, linear in
x, so their part is ``M' H_z M`` with ``H_z`` made of one-instant SX Hessians
(exact; the same matrix as CasADi's AD of the whole graph, in about a third of
its time for the comparison's problem).

Path genericity. ``path.point`` is called with a CasADi symbol; if it
cannot take one (the project's :class:`~planner.model.paths.SemicirclePath` uses
NumPy), a :class:`SemicirclePath` is written out explicitly
(``(R cos s, R sin s, z)``); any other path must accept CasADi expressions
or have a ``casadi_point(s)`` method.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner.core.errors import InvalidSetting
from planner.model.obstacles import capsule_parameters, link_clearances, segment_point_distance
from planner.model.paths import SemicirclePath
from planner.model.trajectory import Waypoints

#: blocks of the parameter vector ``p``, in order
PARAMETERS = ("h", "T", "vmax", "amax", "jmax", "r_link", "z_sh", "reach", "direction",
              "w_poly", "w_ref", "q_ref", "a0", "capsules", "pairs", "floor_z", "base")
#: blocks of the decision vector ``x``, in order: knot states (scaled), jerks (scaled), path parameters, coefficients
VARIABLES = ("q", "v", "a", "j", "sig", "sub", "coef")
#: blocks of the constraint vector ``g``, in order
CONSTRAINTS = ("q_step", "v_step", "a_step", "v_mid", "pos_b1", "pos_b2", "path", "monotone", "clearance", "spheres",
               "floor", "base")
#: the auxiliary functions :func:`build_nlp` returns besides the NLP (named packing, constraint blocks, objective
#: parts), kept in the cache beside a built solver; ``build_nlp`` also returns ``hess_lag``, the structured Hessian
#: of the Lagrangian (:func:`_structured_hessian`), which a built solver holds
AUX = ("pack_x", "unpack_x", "pack_p", "pack_g", "g_blocks", "parts")


@dataclass(frozen=True)
class TrajoptStructure:
    """What fixes the NLP's shape (and so its CasADi graph); see the module docstring.

    ``n_obstacles`` is the number of obstacle capsules *per constrained instant*, ``spheres_per_link`` the
    number of spheres each link is held clear of at each constrained instant; ``floor`` and ``base`` whether
    the known floor and the arm's base capsule are constrained.
    """

    n_knots: int
    nq: int
    n_obstacles: int
    path_subsamples: int
    clearance_subsamples: int
    samples_per_link: int
    max_degree: int
    finite_joints: tuple[int, ...]
    floor: bool = False
    base: bool = False
    spheres_per_link: int = 0

    @property
    def n_instants(self) -> int:
        """Constrained instants: the ``K - 2`` interior knots, then ``K - 1`` per clearance sub-sample."""
        return (self.n_knots - 2) + (self.n_knots - 1) * self.clearance_subsamples


def symbolic_path_point(path, check_at: Sequence[float] = (0.0,)):
    """``s (CasADi scalar) -> 3x1`` point of ``path`` (see the module docstring).

    Order: ``path.casadi_point``; the explicit formula of a
    :class:`~planner.model.paths.SemicirclePath`; ``path.point`` called on a CasADi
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
            raise InvalidSetting(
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
        raise InvalidSetting(
            f"trajopt: the CasADi form of {type(path).__name__}.point does not reproduce path.point; "
            "give the path a casadi_point(s) method"
        )
    return f


def capsules(obstacles) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The obstacles' capsules, checked by :func:`planner.model.obstacles.capsule_parameters` (finite, within MAX_EXTENT)."""
    out = []
    for ob in obstacles:
        try:
            A, B, r = ob.capsule() if hasattr(ob, "capsule") else ob
        except NotImplementedError as e:
            raise InvalidSetting(f"trajopt: obstacle {getattr(ob, 'name', ob)!r} has no capsule: {e}") from None
        out.append((np.asarray(A, float).reshape(3), np.asarray(B, float).reshape(3), float(r)))
    capsule_parameters(out)
    return out


def default_duration(waypoints: Waypoints, vmax: np.ndarray) -> float:
    """``max(nominal, sum_i max_j |dq_ij| / v_max_j)`` (s), see the module docstring."""
    nominal = float(waypoints.t[-1] - waypoints.t[0])
    at_limits = float(np.sum(np.max(np.abs(np.diff(waypoints.q, axis=0)) / vmax[None, :], axis=1)))
    return max(nominal, at_limits)


def polynomial_data(waypoints: Waypoints, coefficients, degrees) -> tuple[np.ndarray, np.ndarray | None]:
    """Per waypoint: the polynomial degree (M,), and the given coefficients (M, m+1) or None."""
    m_wp = waypoints.n
    if coefficients is not None:
        coefs = [np.asarray(c, float).ravel() for c in coefficients]
        if len(coefs) != m_wp or any(c.size < 2 for c in coefs):
            raise InvalidSetting(f"trajopt: coefficients must hold {m_wp} vectors (a0, a1, ...) of length >= 2")
        width = max(c.size for c in coefs)
        fixed = np.zeros((m_wp, width))
        for i, c in enumerate(coefs):
            fixed[i, : c.size] = c
        if not np.all(np.isfinite(fixed)):
            raise InvalidSetting("trajopt: coefficients must be finite")
        return np.array([c.size - 1 for c in coefs]), fixed
    if degrees is None:
        return np.where(waypoints.region > 0, 3, 2), None
    deg = np.asarray(degrees, dtype=int).ravel()
    if deg.shape != (m_wp,) or np.any(deg < 1):
        raise InvalidSetting(f"trajopt: degrees must be {m_wp} integers >= 1")
    return deg, None



def floor_clearances(pts, floor_z, link_radius):
    """``z_j - floor_z - r_link`` (m) of the chain points ``j >= 1`` (pts: (3, L + 1), CasADi): the links'
    clearance to the floor plane (straight links: their ends bound them)."""
    return ca.vec(pts[2, 1:]) - floor_z - link_radius


def base_clearances(pts, base, link_radius):
    """The links' clearances (m) to the base capsule ``base = (A_b, B_b, r_b)`` (7,) from joint 1 on (module
    docstring): the joints to the axis ``[A_b, B_b]``, the axis' ends to the links; their minimum is the exact
    clearance for a planar chain, whose links lie in a vertical plane holding the axis."""
    A_b, B_b, r_b = base[0:3], base[3:6], base[6]
    n_links = pts.shape[1] - 1
    d = [segment_point_distance(pts[:, j], A_b, B_b) for j in range(1, n_links + 1)]
    d += [segment_point_distance(e, pts[:, j], pts[:, j + 1]) for e in (A_b, B_b) for j in range(1, n_links)]
    return ca.vertcat(*d) - r_b - link_radius


#: the constraint blocks that depend on x only through the constrained instants' configurations
INSTANT_BLOCKS = ("clearance", "spheres", "floor", "base")


def _structured_hessian(x, p, f, G: dict, instants: list, instant_hessians) -> ca.Function:
    """The Hessian of the Lagrangian ``lam_f f + lam_g' g`` in x (upper triangle, IPOPT's ``hess_lag``), exact,
    computed by blocks: the objective and the blocks other than :data:`INSTANT_BLOCKS` by CasADi's AD in x; the
    instant blocks through the configurations ``z_i`` of the constrained instants, on which they depend one
    instant at a time and which are linear in x (``z = M x``, ``M`` a function of the parameters only): their
    Hessian is ``M' H_z M`` with ``H_z`` block diagonal, one (nq, nq) block per instant made by the one-instant
    SX Hessians of ``instant_hessians`` (about a third of the time of CasADi's AD of the whole graph for the
    comparison's problem, which colours the coupled knot variables instead)."""
    sizes = [int(G[n].numel()) for n in CONSTRAINTS]
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", sum(sizes))
    lam = dict(zip(CONSTRAINTS, ca.vertsplit(lam_g, np.cumsum([0] + sizes).tolist())))
    rest = lam_f * f + sum((ca.dot(lam[n], ca.vec(G[n])) for n in CONSTRAINTS if n not in INSTANT_BLOCKS
                            and sizes[CONSTRAINTS.index(n)]), ca.MX(0))
    h = ca.hessian(rest, x)[0]
    blocks = [b for grp in instant_hessians(instants, lam) for b in ca.horzsplit(grp, int(grp.shape[0]))]
    if blocks:
        z_of_x = ca.vertcat(*(ca.vec(qi) for qi in instants))
        m = ca.jacobian(z_of_x, x)
        h = h + ca.mtimes([m.T, ca.diagcat(*blocks), m])
    return ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.triu(h)], ["x", "p", "lam_f", "lam_g"],
                       ["triu_hess_gamma_x_x"])


def build_nlp(chain: ca.Function, point_of: ca.Function, st: TrajoptStructure) -> tuple[dict, dict]:
    """The NLP of the module docstring as an MX graph over mapped one-instant SX functions.

    Returns ``(nlp, aux)``: ``nlp = {x, p, f, g}`` and the auxiliary functions
    of :data:`AUX` (named packing and unpacking of ``x``, ``p`` and ``g``,
    the constraint blocks and the objective's parts) and ``hess_lag``, the
    Hessian of the Lagrangian for IPOPT (:func:`_structured_hessian`).
    """
    K, nq, S, Sc = st.n_knots, st.nq, st.path_subsamples, st.clearance_subsamples
    m_deg, n_obs, spl = st.max_degree, st.n_obstacles, int(st.samples_per_link)
    p_sizes = {"h": 1, "T": 1, "vmax": nq, "amax": nq, "jmax": nq, "r_link": 1, "z_sh": 1, "reach": 1,
               "direction": 1, "w_poly": 1, "w_ref": 1, "q_ref": nq * K, "a0": K,
               "capsules": 7 * n_obs * st.n_instants, "pairs": 0, "floor_z": 1, "base": 7}
    n_links = int(chain.size2_out(0)) - 1  # chain points (3, L + 1)
    per_link = int(st.spheres_per_link)
    n_pairs = per_link * n_links
    p_sizes["pairs"] = 4 * n_pairs * st.n_instants
    par = {name: ca.MX.sym(name, p_sizes[name]) for name in PARAMETERS}
    p = ca.vertcat(*(par[n] for n in PARAMETERS))
    shapes = {"q": (nq, K), "v": (nq, K), "a": (nq, K), "j": (nq, K - 1), "sig": (1, K), "sub": (S, K - 1),
              "coef": (m_deg, K)}
    x = ca.MX.sym("x", sum(r * c for r, c in shapes.values()))
    offs = np.cumsum([0] + [r * c for r, c in shapes.values()]).tolist()
    blocks = {n: ca.reshape(b, *shapes[n]) for n, b in zip(VARIABLES, ca.vertsplit(x, offs))}
    Q, V, A, J, SIG, SUB, COEF = (blocks[n] for n in VARIABLES)
    h, T, r_link, z_sh, reach = par["h"], par["T"], par["r_link"], par["z_sh"], par["reach"]
    q_ref = ca.reshape(par["q_ref"], nq, K)  # column k = knot k (the values are passed as q_ref.T)
    # rows: A (3), B (3), r; columns: n_obs per constrained instant, the instants in order
    caps = ca.reshape(par["capsules"], 7, n_obs * st.n_instants) if n_obs else ca.MX(7, 0)
    vm, am, jm = par["vmax"], par["amax"], par["jmax"]
    qd, qdd, jk = ca.diag(vm) @ V, ca.diag(am) @ A, ca.diag(jm) @ J

    # one instant, as small SX functions mapped below
    qs = ca.SX.sym("q", nq)
    pts = chain(qs)
    tip_f = ca.Function("tip", [qs], [pts[:, -1]])
    caps_s, rl_s = ca.SX.sym("caps", 7, n_obs), ca.SX.sym("r_link")
    clear_f = ca.Function("clear", [qs, caps_s, rl_s], [link_clearances(pts, caps_s, rl_s, spl)]) if n_obs else None
    fz_s, base_s = ca.SX.sym("floor_z"), ca.SX.sym("base", 7, 1)
    floor_f = ca.Function("floor", [qs, fz_s, rl_s], [floor_clearances(pts, fz_s, rl_s)])
    base_f = ca.Function("base", [qs, base_s, rl_s], [base_clearances(pts, base_s, rl_s)])
    # the spheres of one instant: column l * per_link + m = (centre c (3), radius rho) of link l's m-th
    # sphere; exact sphere-to-link clearance, one per (link, sphere) pair
    pair_s = ca.SX.sym("pairs", 4, max(n_pairs, 1))
    pair_d = [segment_point_distance(pair_s[0:3, c], pts[:, c // per_link], pts[:, c // per_link + 1])
              - pair_s[3, c] - rl_s for c in range(n_pairs)]
    pair_f = ca.Function("pairs", [qs, pair_s, rl_s], [ca.vertcat(*pair_d)]) if n_pairs else None
    coef_s, a0_s, z_s, reach_s = ca.SX.sym("coef", m_deg), ca.SX.sym("a0"), ca.SX.sym("z_sh"), ca.SX.sym("reach")
    Xp = ca.cos(qs[0]) * pts[0, 1:] + ca.sin(qs[0]) * pts[1, 1:]
    Zp = pts[2, 1:] - z_s
    Pz = a0_s + sum(coef_s[i - 1] * Xp**i for i in range(1, m_deg + 1))
    poly_f = ca.Function("poly_res", [qs, coef_s, a0_s, z_s, reach_s], [ca.vec(Zp - Pz) / reach_s])

    def at(u: float):
        """Configurations at ``tau_k + u h`` (0 < u < 1) on every interval, (nq, K-1)."""
        return Q[:, :-1] + qd[:, :-1] * (u * h) + qdd[:, :-1] * (u * h) ** 2 / 2 + jk * (u * h) ** 3 / 6

    G = {}
    q0_, v0_, a0_ = Q[:, :-1], qd[:, :-1], qdd[:, :-1]
    # exact integration of the constant jerk (linear equalities), scaled per joint
    G["q_step"] = q0_ + v0_ * h + a0_ * h**2 / 2 + jk * h**3 / 6 - Q[:, 1:]
    G["v_step"] = ca.diag(1.0 / vm) @ (v0_ + a0_ * h + jk * h**2 / 2 - qd[:, 1:])
    G["a_step"] = ca.diag(1.0 / am) @ (a0_ + jk * h - qdd[:, 1:])
    # velocity: middle Bernstein coefficient of the quadratic qd on every interval
    G["v_mid"] = ca.diag(1.0 / vm) @ (v0_ + a0_ * h / 2)
    # position: inner Bernstein coefficients of the cubic q (joints with finite limits)
    fin = list(st.finite_joints)
    G["pos_b1"] = (q0_ + v0_ * h / 3)[fin, :] if fin else ca.MX(0, 1)
    G["pos_b2"] = (q0_ + 2 * v0_ * h / 3 + a0_ * h**2 / 6)[fin, :] if fin else ca.MX(0, 1)
    # the tip on the path at the interior knots and at the path sub-samples (the end knots are fixed by bounds)
    inner = Q[:, 1:-1]
    path = [tip_f.map(K - 2)(inner) - point_of.map(K - 2)(SIG[:, 1:-1])]
    path += [tip_f.map(K - 1)(at((i + 1) / (S + 1))) - point_of.map(K - 1)(SUB[i, :]) for i in range(S)]
    G["path"] = ca.vertcat(*(ca.vec(r) for r in path))
    # monotone path parameter along the trajectory: sig_0, sub_0.., sig_1, ...
    seq = ca.vertcat(ca.vec(ca.vertcat(SIG[:, :-1], SUB)), SIG[:, -1])
    G["monotone"] = par["direction"] * (seq[1:] - seq[:-1])
    # the constrained instants (module docstring): interior knots, then each clearance sub-sample
    instants = [inner] + [at((i + 1) / (Sc + 1)) for i in range(Sc)]
    widths = [K - 2] + [K - 1] * Sc

    # the blocks of the constrained instants: (name, one-instant function, its other arguments for a group of
    # instants from column c0 to c1 of the instant order) in CONSTRAINTS order
    pair_cols = ca.reshape(par["pairs"], 4, n_pairs * st.n_instants) if n_pairs else None
    per_instant = [("clearance", clear_f, lambda c0, c1: [caps[:, n_obs * c0:n_obs * c1], r_link]) if n_obs else None,
                   ("spheres", pair_f, lambda c0, c1: [pair_cols[:, n_pairs * c0:n_pairs * c1], r_link])
                   if n_pairs else None,
                   ("floor", floor_f, lambda c0, c1: [par["floor_z"], r_link]) if st.floor else None,
                   ("base", base_f, lambda c0, c1: [par["base"], r_link]) if st.base else None]
    per_instant = [b for b in per_instant if b is not None]
    starts = np.cumsum([0] + widths).tolist()

    def instant_blocks(insts) -> dict:
        """The blocks of the constrained instants (clearance, spheres, floor, base) at configurations ``insts``
        (one (nq, width) matrix per group of ``widths``), each a column instant by instant."""
        out = {n: ca.MX(0, 1) for n in INSTANT_BLOCKS}
        for name, fun, args in per_instant:
            out[name] = ca.vertcat(*(ca.vec(fun.map(w)(qi, *args(starts[i], starts[i + 1])))
                                     for i, (qi, w) in enumerate(zip(insts, widths))))
        return out

    def instant_hessians(insts, lam: dict) -> list:
        """Per group of instants, the Hessians ``d2 (lam' g_i) / dq_i^2`` of every instant block at the
        configurations ``insts`` summed over the blocks, each (nq, nq): (nq, nq * width) per group. One-instant
        SX Hessians (exact), mapped over the instants; ``lam``: each block's multipliers (instant-major)."""
        out = [ca.MX.zeros(nq, nq * w) for w in widths]
        for name, fun, args in per_instant:
            rows = int(fun.size1_out(0))
            ins = [ca.SX.sym(f"a{k}", fun.sparsity_in(k)) for k in range(fun.n_in())]
            lam_s = ca.SX.sym("lam", rows)
            hess = ca.Function(f"hess_{name}", [*ins, lam_s], [ca.hessian(ca.dot(lam_s, fun(*ins)), ins[0])[0]])
            for i, (qi, w) in enumerate(zip(insts, widths)):
                lam_i = ca.reshape(lam[name][rows * starts[i]:rows * starts[i + 1]], rows, w)
                out[i] += ca.densify(hess.map(w)(qi, *args(starts[i], starts[i + 1]), lam_i))
        return out

    G.update(instant_blocks(instants))
    G = {n: ca.vec(G[n]) for n in CONSTRAINTS}
    g = ca.vertcat(*G.values())

    f_jerk = ca.sumsqr(J) * h / (T * nq)
    res = poly_f.map(K)(Q, COEF, ca.reshape(par["a0"], 1, K), z_sh, reach)
    f_poly = ca.sumsqr(res) / (res.shape[0] * K)
    f_ref = ca.sumsqr(Q - q_ref) / (K * nq)
    f = f_jerk + par["w_poly"] * f_poly + par["w_ref"] * f_ref

    xb = {n: ca.MX.sym(n, *shapes[n]) for n in VARIABLES}
    gb = {n: ca.MX.sym(n, G[n].shape[0]) for n in CONSTRAINTS}
    aux = {
        "pack_x": ca.Function("pack_x", list(xb.values()), [ca.vertcat(*(ca.vec(b) for b in xb.values()))],
                              list(VARIABLES), ["x"]),
        "unpack_x": ca.Function("unpack_x", [x], [blocks[n] for n in VARIABLES], ["x"], list(VARIABLES)),
        "pack_p": ca.Function("pack_p", [par[n] for n in PARAMETERS], [p], list(PARAMETERS), ["p"]),
        "pack_g": ca.Function("pack_g", list(gb.values()), [ca.vertcat(*gb.values())], list(CONSTRAINTS), ["g"]),
        "g_blocks": ca.Function("g_blocks", [x, p], list(G.values()), ["x", "p"], list(CONSTRAINTS)),
        "parts": ca.Function("parts", [x, p], [f_jerk, f_poly, f_ref], ["x", "p"], ["jerk", "polynomial", "reference"]),
    }
    aux["hess_lag"] = _structured_hessian(x, p, f, G, instants, instant_hessians)
    return {"x": x, "p": p, "f": f, "g": g}, aux
