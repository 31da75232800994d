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
* clearance: at every knot and at ``clearance_subsamples`` (default 1)
  interior instants per interval, for every obstacle capsule ``(A, B, r)``
  (:meth:`planner.model.obstacles.Sphere.capsule` etc.) and every link segment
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

Solver. :class:`TrajectoryOptimizer` builds the NLP once per problem
structure and solves it many times with new numbers (DESIGN section 4). The
structure is what shapes the expression graph: ``n_knots``, ``nq``, the
number of obstacle capsules, ``path_subsamples``, ``clearance_subsamples``,
``samples_per_link``, the highest polynomial degree, which joints have
finite position limits, the arm's symbolic kinematics and the path's CasADi
form. Everything that depends on the waypoints is a parameter or a bound:
the knot step ``h`` and the duration ``T``, the velocity/acceleration/jerk
limits, the reference configurations ``q_ref``, the fixed ``a_0`` of given
coefficients, the obstacle capsules ``(A, B, r)``, the link radius,
shoulder height and reach, the weights and the direction of the path
parameter (parameters ``p``); the start and end states, position limits and
clearance (bounds); the warm start (``x0``).

The graph is an MX graph over small SX functions of one instant (tip,
sampled clearances, polynomial residual of one configuration) mapped over
the knots and sub-samples, so its size, its exact derivatives and their
generated C code grow with one instant's expressions, not with ``K`` times
them. With a C compiler (``$CC``, ``cc`` or ``gcc``) the NLP's functions and
derivatives (``generate_dependencies``) are compiled into a shared library
that IPOPT calls; without one (or when compiling fails) CasADi's virtual
machine evaluates them. By default a structure solves with the virtual
machine, or with a compiled library already in the cache; with
``POLYSHAPE_TRAJOPT_COMPILE=1`` the first construction leaves the compiler
to a detached background process (minutes and many GB of compiler memory
for the comparison's problem), so that the next construction finds the
library. Both persist across runs in
:func:`planner.core.cache.cache_dir` ``/trajopt`` (the compiled library, or the
serialised solver), keyed by a digest of the structure, the kinematics and
path graphs, the IPOPT options, the CasADi and Pinocchio versions, the
compiler and :data:`FORMAT_VERSION`: a change to any of them builds anew.
The solve is then by IPOPT. Anything but ``Solve_Succeeded`` or
``Solved_To_Acceptable_Level`` raises :class:`TrajoptError`; after a success
the limits are re-checked on the ``dt_sample`` grid (relative
``LIMIT_RTOL``) and the knot deviation from the path is measured with
Pinocchio, and a violation also raises. :func:`smooth` is the one-call form
(build or load, then solve) with the common signature of the smoothing
methods.

Path genericity. ``path.point`` is called with a CasADi symbol; if it
cannot take one (the project's :class:`~planner.model.paths.SemicirclePath` uses
NumPy), a :class:`SemicirclePath` is written out explicitly
(``(R cos s, R sin s, z)``); any other path must accept CasADi expressions
or have a ``casadi_point(s)`` method.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
from scipy.interpolate import PPoly

from planner.core.cache import cache_dir
from planner.ik.polynomial import fit_coefficients
from planner.model.obstacles import capsule_parameters, link_clearances
from planner.model.kinematics import SymbolicKinematics, chain_points_function
from planner.model.paths import SemicirclePath
from planner.smoothing.raw import check_inputs, reject_options
from planner.model.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits
from planner.core.errors import InvalidSetting, SolverError

#: relative tolerance of the limit check on the sampled result
LIMIT_RTOL = 1e-6
#: the first/last waypoint's tip must lie this close to the path (m)
ENDPOINT_TOL = 1e-6
#: knot deviation from the path above which a "successful" solve is rejected (m)
KNOT_DEVIATION_TOL = 1e-6
#: IPOPT statuses accepted as a solution
ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
DEFAULT_KNOTS = 60


class TrajoptError(SolverError):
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


def _capsules(obstacles) -> list[tuple[np.ndarray, np.ndarray, float]]:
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


def _polynomial_data(waypoints: Waypoints, coefficients, degrees) -> tuple[np.ndarray, np.ndarray | None]:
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


# --------------------------------------------------------------------------- build once per structure
#: bump when the NLP's formulation changes: persisted solvers of another format are never read
FORMAT_VERSION = 1
#: blocks of the parameter vector ``p``, in order
_PARAMETERS = ("h", "T", "vmax", "amax", "jmax", "r_link", "z_sh", "reach", "direction",
               "w_poly", "w_ref", "q_ref", "a0", "capsules")
#: blocks of the decision vector ``x``, in order: knot states (scaled), jerks (scaled), path parameters, coefficients
_VARIABLES = ("q", "v", "a", "j", "sig", "sub", "coef")
#: blocks of the constraint vector ``g``, in order
_CONSTRAINTS = ("q_step", "v_step", "a_step", "v_mid", "pos_b1", "pos_b2", "path", "monotone", "clearance")
#: set to "1" to make ``compiled=None`` compile in the background (opt-in: compiling the comparison's problem
#: took about 2 minutes and up to 19 GB of compiler memory on the 24 GB machine, measured); default interpreted
COMPILE_ENV = "POLYSHAPE_TRAJOPT_COMPILE"
#: flags of the C compiler for the generated derivatives
CFLAGS = ("-O1",)
#: what is written to the cache directory besides the solver
_AUX = ("pack_x", "unpack_x", "pack_p", "pack_g", "g_blocks", "parts")


@dataclass(frozen=True)
class TrajoptStructure:
    """What fixes the NLP's shape (and so its CasADi graph); see the module docstring."""

    n_knots: int
    nq: int
    n_obstacles: int
    path_subsamples: int
    clearance_subsamples: int
    samples_per_link: int
    max_degree: int
    finite_joints: tuple[int, ...]


def c_compiler() -> str | None:
    """The C compiler for the NLP's derivatives: ``$CC``, else ``cc`` or ``gcc`` on the PATH; None without one."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _compiler_id(cc: str) -> str:
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout.splitlines()[0]
    except (OSError, IndexError, subprocess.SubprocessError):
        return cc


def _digest(f: ca.Function) -> str:
    """A digest of a CasADi function's serialisation (its exact expression graph)."""
    return hashlib.sha1(f.serialize().encode()).hexdigest()


def _write_atomic(path: Path, write) -> None:
    """``write(tmp_name)`` then rename onto ``path`` (concurrent runs never read half a file)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".part")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _symbolic(chain: ca.Function, point_of: ca.Function, st: TrajoptStructure) -> tuple[dict, dict]:
    """The NLP of the module docstring as an MX graph over mapped one-instant SX functions.

    Returns ``(nlp, aux)``: ``nlp = {x, p, f, g}`` and the auxiliary functions
    of :data:`_AUX` (named packing and unpacking of ``x``, ``p`` and ``g``,
    the constraint blocks and the objective's parts).
    """
    K, nq, S, Sc = st.n_knots, st.nq, st.path_subsamples, st.clearance_subsamples
    m_deg, n_obs, spl = st.max_degree, st.n_obstacles, int(st.samples_per_link)
    p_sizes = {"h": 1, "T": 1, "vmax": nq, "amax": nq, "jmax": nq, "r_link": 1, "z_sh": 1, "reach": 1,
               "direction": 1, "w_poly": 1, "w_ref": 1, "q_ref": nq * K, "a0": K, "capsules": 7 * n_obs}
    par = {name: ca.MX.sym(name, p_sizes[name]) for name in _PARAMETERS}
    p = ca.vertcat(*(par[n] for n in _PARAMETERS))
    shapes = {"q": (nq, K), "v": (nq, K), "a": (nq, K), "j": (nq, K - 1), "sig": (1, K), "sub": (S, K - 1),
              "coef": (m_deg, K)}
    x = ca.MX.sym("x", sum(r * c for r, c in shapes.values()))
    offs = np.cumsum([0] + [r * c for r, c in shapes.values()]).tolist()
    blocks = {n: ca.reshape(b, *shapes[n]) for n, b in zip(_VARIABLES, ca.vertsplit(x, offs))}
    Q, V, A, J, SIG, SUB, COEF = (blocks[n] for n in _VARIABLES)
    h, T, r_link, z_sh, reach = par["h"], par["T"], par["r_link"], par["z_sh"], par["reach"]
    q_ref = ca.reshape(par["q_ref"], nq, K)  # column k = knot k (the values are passed as q_ref.T)
    caps = ca.reshape(par["capsules"], 7, n_obs) if n_obs else ca.MX(7, 0)  # rows: A (3), B (3), r
    vm, am, jm = par["vmax"], par["amax"], par["jmax"]
    qd, qdd, jk = ca.diag(vm) @ V, ca.diag(am) @ A, ca.diag(jm) @ J

    # one instant, as small SX functions mapped below
    qs = ca.SX.sym("q", nq)
    pts = chain(qs)
    tip_f = ca.Function("tip", [qs], [pts[:, -1]])
    caps_s, rl_s = ca.SX.sym("caps", 7, n_obs), ca.SX.sym("r_link")
    clear_f = ca.Function("clear", [qs, caps_s, rl_s], [link_clearances(pts, caps_s, rl_s, spl)]) if n_obs else None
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
    if n_obs:
        clear = [clear_f.map(K - 2)(inner, caps, r_link)]
        clear += [clear_f.map(K - 1)(at((i + 1) / (Sc + 1)), caps, r_link) for i in range(Sc)]
        G["clearance"] = ca.vertcat(*(ca.vec(c) for c in clear))
    else:
        G["clearance"] = ca.MX(0, 1)
    G = {n: ca.vec(G[n]) for n in _CONSTRAINTS}
    g = ca.vertcat(*G.values())

    f_jerk = ca.sumsqr(J) * h / (T * nq)
    res = poly_f.map(K)(Q, COEF, ca.reshape(par["a0"], 1, K), z_sh, reach)
    f_poly = ca.sumsqr(res) / (res.shape[0] * K)
    f_ref = ca.sumsqr(Q - q_ref) / (K * nq)
    f = f_jerk + par["w_poly"] * f_poly + par["w_ref"] * f_ref

    xb = {n: ca.MX.sym(n, *shapes[n]) for n in _VARIABLES}
    gb = {n: ca.MX.sym(n, G[n].shape[0]) for n in _CONSTRAINTS}
    aux = {
        "pack_x": ca.Function("pack_x", list(xb.values()), [ca.vertcat(*(ca.vec(b) for b in xb.values()))],
                              list(_VARIABLES), ["x"]),
        "unpack_x": ca.Function("unpack_x", [x], [blocks[n] for n in _VARIABLES], ["x"], list(_VARIABLES)),
        "pack_p": ca.Function("pack_p", [par[n] for n in _PARAMETERS], [p], list(_PARAMETERS), ["p"]),
        "pack_g": ca.Function("pack_g", list(gb.values()), [ca.vertcat(*gb.values())], list(_CONSTRAINTS), ["g"]),
        "g_blocks": ca.Function("g_blocks", [x, p], list(G.values()), ["x", "p"], list(_CONSTRAINTS)),
        "parts": ca.Function("parts", [x, p], [f_jerk, f_poly, f_ref], ["x", "p"], ["jerk", "polynomial", "reference"]),
    }
    return {"x": x, "p": p, "f": f, "g": g}, aux


class TrajectoryOptimizer:
    """Build once per problem structure, solve many times: the whole-trajectory NLP of the module docstring.

    Args:
        arm: the N-link planar arm (:func:`robots.nlink_arm`); its Pinocchio
            model gives the CasADi forward kinematics.
        path: the task path (``point(s)``, see :func:`symbolic_path_point`).
        n_knots: ``K`` (at least 4).
        n_obstacles: number of obstacle capsules the solves will pass.
        path_subsamples, clearance_subsamples, samples_per_link: as for :func:`smooth`.
        max_degree: highest configuration-polynomial degree of the waypoints (3: one critical point).
        finite_joints: joints with finite position limits (default: those of ``arm.limits``).
        max_iter, solver_options: IPOPT settings (``solver_options`` are passed as ``ipopt.*``).
        compiled: True: compile the NLP's functions and derivatives with the C
            compiler now (a minute or two of ``cc -O1``), falling back to
            CasADi's virtual machine when there is no compiler or compiling
            fails; False: the virtual machine; None (default): the compiled
            library from the cache directory when there is one, else the
            virtual machine, and, only when ``$POLYSHAPE_TRAJOPT_COMPILE`` is
            ``1``, a detached, niced compiler process builds the library for
            the next construction.
        persist: read and write built solvers in :func:`planner.core.cache.cache_dir` ``/trajopt``.
        check_at: path parameters where the CasADi path must reproduce ``path.point``.

    Attributes:
        structure: the :class:`TrajoptStructure`.
        compiled: whether IPOPT calls compiled code.
        compile_pending: a background compile of this structure was started.
        loaded: whether the solver came from the cache directory.
        build_time_s: wall time of the construction (build or load), s.
        uses: solves so far.
    """

    def __init__(self, arm, path, *, n_knots: int = DEFAULT_KNOTS, n_obstacles: int = 0, path_subsamples: int = 0,
                 clearance_subsamples: int = 1, samples_per_link: int = 9, max_degree: int = 3,
                 finite_joints: Sequence[int] | None = None, max_iter: int = 1000, solver_options: dict | None = None,
                 compiled: bool | None = None, persist: bool = True, check_at: Sequence[float] = (0.0,)):
        start = time.perf_counter()
        if arm is None or path is None:
            raise InvalidSetting("TrajectoryOptimizer needs the arm (forward kinematics) and the task path")
        if not getattr(arm, "is_planar_chain", False):
            raise InvalidSetting("trajopt needs an N-link planar arm (robots.nlink_arm)")
        if int(n_knots) < 4:
            raise InvalidSetting(f"n_knots must be >= 4, got {n_knots}")
        if int(path_subsamples) < 0 or int(clearance_subsamples) < 0:
            raise InvalidSetting("path_subsamples and clearance_subsamples must be >= 0")
        if int(samples_per_link) < 2:
            raise InvalidSetting("samples_per_link must be >= 2")
        lo, hi = np.asarray(arm.limits.lower, float), np.asarray(arm.limits.upper, float)
        if finite_joints is None:
            finite_joints = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi))
        self.arm, self.path = arm, path
        self.structure = TrajoptStructure(
            n_knots=int(n_knots), nq=int(arm.nq), n_obstacles=int(n_obstacles), path_subsamples=int(path_subsamples),
            clearance_subsamples=int(clearance_subsamples), samples_per_link=int(samples_per_link),
            max_degree=int(max_degree), finite_joints=tuple(int(j) for j in finite_joints))
        self.options = {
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
        self.options.update({(k if k.startswith("ipopt.") else f"ipopt.{k}"): v
                             for k, v in (solver_options or {}).items()})
        self.point_of = symbolic_path_point(path, check_at)
        self._chain = chain_points_function(SymbolicKinematics(arm.model), arm.tip_frame)
        cc = c_compiler()
        self.compile_error: str | None = None
        self.compile_pending = False
        if compiled is None:  # auto: use a compiled library when there is one, else compile it in the background
            mode = "auto" if cc is not None and os.environ.get(COMPILE_ENV, "0") == "1" else "interpreted"
        elif compiled:
            mode = "compiled" if cc is not None else "interpreted"
            if cc is None:
                self.compile_error = "no C compiler ($CC, cc, gcc) found"
        else:
            mode = "interpreted"
        folder = cache_dir("trajopt") if persist else None
        key_c = self._key(True, cc) if cc is not None else None
        key_i = self._key(False, None)
        self.loaded = False
        self.compiled = False
        if mode != "interpreted" and folder is not None and self._load(folder, key_c, True):
            self.key, self.loaded = key_c, True
        elif mode == "compiled":
            self.key = key_c
            self._build(folder, key_c, True, cc)
        else:
            self.key = key_i
            if folder is not None and self._load(folder, key_i, False):
                self.loaded = True
            else:
                self._build(folder, key_i, False, cc)
            if mode == "auto" and folder is not None:
                self.compile_pending = self._compile_in_background(cc, folder, key_c)
        self.uses = 0
        self.build_time_s = time.perf_counter() - start

    # ------------------------------------------------------------------ build / load
    def _key(self, compiled: bool, cc: str | None) -> str:
        parts = {
            "format": FORMAT_VERSION, "structure": asdict(self.structure), "chain": _digest(self._chain),
            "path": _digest(self.point_of), "options": sorted((k, repr(v)) for k, v in self.options.items()),
            "casadi": ca.__version__, "pinocchio": pin.__version__,
            "compiler": _compiler_id(cc) if compiled and cc else None,
        }
        return hashlib.sha1(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:20]

    @staticmethod
    def _files(folder: Path, key: str, compiled: bool) -> dict[str, Path]:
        files = {name: folder / f"{key}.{name}.casadi" for name in _AUX}
        files["solver"] = folder / (f"{key}.nlp.so" if compiled else f"{key}.solver.casadi")
        files["meta"] = folder / f"{key}.json"
        return files

    def _load(self, folder: Path, key: str, compiled: bool) -> bool:
        files = self._files(folder, key, compiled)
        if not all(f.exists() for f in files.values()):
            return False
        try:
            meta = json.loads(files["meta"].read_text())
            aux = {name: ca.Function.load(str(files[name])) for name in _AUX}
            solver = (ca.nlpsol("trajopt", "ipopt", str(files["solver"]), self.options) if compiled
                      else ca.Function.load(str(files["solver"])))
        except Exception:  # a damaged or foreign entry: build anew
            return False
        self._set(solver, aux, meta["n_variables"], meta["n_constraints"], compiled)
        self.original_build_time_s = float(meta.get("build_time_s", float("nan")))
        return True

    def _build(self, folder: Path | None, key: str, compiled: bool, cc: str | None) -> None:
        start = time.perf_counter()
        nlp, aux = _symbolic(self._chain, self.point_of, self.structure)
        solver = ca.nlpsol("trajopt", "ipopt", nlp, self.options)
        n_x, n_g = int(nlp["x"].numel()), int(nlp["g"].numel())
        so = None
        if compiled:
            try:
                so = self._compile(solver, cc, folder, key)
                solver = ca.nlpsol("trajopt", "ipopt", str(so), self.options)
            except Exception as e:  # noqa: BLE001 - any compiler trouble: interpreted fallback
                self.compile_error = f"{type(e).__name__}: {e}"[:500]
                so, compiled = None, False
        self._set(solver, aux, n_x, n_g, compiled)
        self.original_build_time_s = time.perf_counter() - start
        if folder is None:
            return
        files = self._files(folder, key, compiled)
        try:
            for name in _AUX:
                _write_atomic(files[name], lambda tmp, f=aux[name]: f.save(tmp))
            if not compiled:
                _write_atomic(files["solver"], lambda tmp: solver.save(tmp))
            meta = {"structure": asdict(self.structure), "n_variables": n_x, "n_constraints": n_g,
                    "build_time_s": self.original_build_time_s, "compiled": compiled,
                    "casadi": ca.__version__, "pinocchio": pin.__version__, "format": FORMAT_VERSION}
            _write_atomic(files["meta"], lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=1)))
        except (OSError, RuntimeError):
            pass  # not persisted: the next run builds again

    @staticmethod
    def _generate(solver: ca.Function, work: Path, key: str) -> Path:
        """The C source of the NLP's functions and derivatives (``generate_dependencies``) in ``work``."""
        c_file = work / f"trajopt_{key}.c"
        cwd = os.getcwd()
        os.chdir(work)  # generate_dependencies takes a bare file name and writes into the working directory
        try:
            solver.generate_dependencies(c_file.name, {"with_header": False})
        finally:
            os.chdir(cwd)
        return c_file

    def _compile(self, solver: ca.Function, cc: str, folder: Path | None, key: str) -> Path:
        """Compile the NLP into a shared library (in ``folder`` or a temp dir), waiting for the compiler."""
        work = Path(tempfile.mkdtemp(prefix="trajopt-cc-"))
        try:
            c_file = self._generate(solver, work, key)
            out_dir = folder if folder is not None else Path(tempfile.mkdtemp(prefix="trajopt-so-"))
            so = out_dir / f"{key}.nlp.so"
            tmp_so = out_dir / f"{so.name}.{os.getpid()}.part"
            subprocess.run([cc, *CFLAGS, "-fPIC", "-shared", str(c_file), "-o", str(tmp_so), "-lm"],
                           check=True, capture_output=True, timeout=1800)
            os.replace(tmp_so, so)
            return so
        finally:
            shutil.rmtree(work, ignore_errors=True)

    def _compile_in_background(self, cc: str, folder: Path, key: str) -> bool:
        """Start the C compiler on this NLP in a detached process that drops ``<key>.nlp.so`` into the cache.

        The auxiliary functions and metadata are written now under ``key``,
        so that the next construction (this run or a later one) loads the
        compiled library once it exists. Returns whether a compile was started
        (not when one is already running, younger than an hour).
        """
        lock = folder / f"{key}.compiling"
        try:
            if lock.exists() and time.time() - lock.stat().st_mtime < 3600:
                return False
            lock.write_text(str(os.getpid()))
            files = self._files(folder, key, True)
            for name in _AUX:
                _write_atomic(files[name], lambda tmp, f=self._aux[name]: f.save(tmp))
            meta = {"structure": asdict(self.structure), "n_variables": self.n_variables,
                    "n_constraints": self.n_constraints, "build_time_s": self.original_build_time_s,
                    "compiled": True, "casadi": ca.__version__, "pinocchio": pin.__version__,
                    "format": FORMAT_VERSION}
            _write_atomic(files["meta"], lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=1)))
            work = Path(tempfile.mkdtemp(prefix="trajopt-cc-"))
            c_file = self._generate(self.solver, work, key)
        except (OSError, RuntimeError) as e:
            self.compile_error = f"{type(e).__name__}: {e}"[:500]
            lock.unlink(missing_ok=True)
            return False
        so = files["solver"]
        part = f"{so}.bg.part"
        q = shlex.quote
        script = (f"{q(cc)} {' '.join(CFLAGS)} -fPIC -shared {q(str(c_file))} -o {q(part)} -lm "
                  f"&& mv -f {q(part)} {q(str(so))}; rm -f {q(part)} {q(str(lock))}; rm -rf {q(str(work))}")
        subprocess.Popen(["nice", "-n", "10", "sh", "-c", script] if shutil.which("nice") else ["sh", "-c", script],
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
        return True

    def _set(self, solver, aux, n_x, n_g, compiled) -> None:
        self.solver, self.n_variables, self.n_constraints, self.compiled = solver, n_x, n_g, compiled
        self._pack_x, self._unpack_x, self._pack_p = aux["pack_x"], aux["unpack_x"], aux["pack_p"]
        self._pack_g, self._g_blocks, self._parts = aux["pack_g"], aux["g_blocks"], aux["parts"]
        self._aux = aux
        self._g_sizes = {n: self._pack_g.size1_in(i) for i, n in enumerate(_CONSTRAINTS)}

    # ------------------------------------------------------------------ solve
    def solve(self, waypoints: Waypoints, limits: JointLimits, *, dt_sample: float = 1e-3, obstacles: Sequence = (),
              clearance: float = 0.0, polynomial_weight: float = 1e3, reference_weight: float = 1e-2,
              duration: float | None = None, coefficients: Sequence | None = None,
              degrees: Sequence[int] | None = None) -> Trajectory:
        """Solve for ``waypoints`` within ``limits`` (see :func:`smooth` for the arguments and ``info``).

        Raises:
            ValueError: inputs that do not fit the built structure, end waypoints off the path.
            TrajoptError: IPOPT failed, or the result fails the independent checks.
        """
        check_inputs(waypoints, limits, dt_sample)
        st, arm, path = self.structure, self.arm, self.path
        if arm.nq != waypoints.nq:
            raise InvalidSetting(f"arm has {arm.nq} joints, the waypoints {waypoints.nq}")
        if polynomial_weight < 0 or reference_weight < 0:
            raise InvalidSetting("weights must be >= 0")
        if not np.isfinite(clearance):
            raise InvalidSetting("clearance must be finite")
        start = time.perf_counter()
        K, nq, S = st.n_knots, st.nq, st.path_subsamples
        vmax = np.asarray(limits.velocity, float)
        amax = np.asarray(limits.acceleration, float)
        jmax = np.asarray(limits.jerk, float)
        lo = np.asarray(limits.lower, float)
        hi = np.asarray(limits.upper, float)
        finite = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi))
        if tuple(int(j) for j in finite) != st.finite_joints:
            raise InvalidSetting(f"trajopt: joints with finite limits {finite.tolist()} differ from the built "
                             f"structure's {list(st.finite_joints)}")
        capsules = _capsules(obstacles)
        if len(capsules) != st.n_obstacles:
            raise InvalidSetting(f"trajopt: built for {st.n_obstacles} obstacle(s), got {len(capsules)}")
        nominal = float(waypoints.t[-1] - waypoints.t[0])
        T = default_duration(waypoints, vmax) if duration is None else float(duration)
        if not (np.isfinite(T) and T > 0):
            raise InvalidSetting(f"duration must be positive, got {duration}")
        h = T / (K - 1)
        if dt_sample > h:
            raise InvalidSetting(f"dt_sample ({dt_sample} s) must not exceed the knot step ({h} s)")
        s_first, s_last = float(waypoints.s[0]), float(waypoints.s[-1])
        for label, q_end, s_end in (("first", waypoints.q[0], s_first), ("last", waypoints.q[-1], s_last)):
            gap = float(np.linalg.norm(arm.tip_position(q_end) - np.asarray(path.point(s_end), float)))
            if gap > ENDPOINT_TOL:
                raise InvalidSetting(f"trajopt: the {label} waypoint's tip is {gap:.3g} m from path.point(s) "
                                 f"(> {ENDPOINT_TOL} m)")
        direction = 1.0 if s_last >= s_first else -1.0
        s_lo, s_hi = min(s_first, s_last), max(s_first, s_last)

        # references at the knots (nominal time of each knot)
        tau = np.arange(K) * h
        t_nom = waypoints.t[0] + tau * (nominal / T)
        q_ref = np.column_stack([np.interp(t_nom, waypoints.t, waypoints.q[:, j]) for j in range(nq)])
        nearest = np.clip(np.rint((t_nom - waypoints.t[0]) / waypoints.dt).astype(int), 0, waypoints.n - 1)
        deg_wp, fixed_coef = _polynomial_data(waypoints, coefficients, degrees)
        deg_k = deg_wp[nearest]
        m_deg = st.max_degree
        if int(np.max(deg_wp)) != m_deg:
            raise InvalidSetting(f"trajopt: the waypoints' highest polynomial degree {int(np.max(deg_wp))} differs "
                             f"from the built structure's {m_deg}")
        a0_k = fixed_coef[nearest, 0] if fixed_coef is not None else np.zeros(K)
        cap_values = np.array([np.concatenate([A, B, [r]]) for A, B, r in capsules]).reshape(-1, 7).T
        p_val = self._pack_p(
            h=h, T=T, vmax=vmax, amax=amax, jmax=jmax, r_link=float(arm.link_radius),
            z_sh=float(arm.shoulder_height), reach=float(arm.reach), direction=direction,
            w_poly=float(polynomial_weight), w_ref=float(reference_weight), q_ref=q_ref.ravel(), a0=a0_k,
            capsules=cap_values.ravel(order="F"))["p"]

        # constraint bounds by block
        zeros = {n: np.zeros(self._g_sizes[n]) for n in _CONSTRAINTS}
        lb_pos, ub_pos = np.tile(lo[finite], K - 1), np.tile(hi[finite], K - 1)
        lbg = self._pack_g(**{**zeros, "v_mid": -1.0 + zeros["v_mid"], "pos_b1": lb_pos, "pos_b2": lb_pos,
                              "clearance": float(clearance) + zeros["clearance"]})["g"]
        ubg = self._pack_g(**{**zeros, "v_mid": 1.0 + zeros["v_mid"], "pos_b1": ub_pos, "pos_b2": ub_pos,
                              "monotone": np.inf + zeros["monotone"], "clearance": np.inf + zeros["clearance"]})["g"]
        # variable bounds by block (columns = knots)
        q_lo = np.tile(np.where(np.isfinite(lo), lo, -np.inf)[:, None], (1, K))
        q_hi = np.tile(np.where(np.isfinite(hi), hi, np.inf)[:, None], (1, K))
        q_lo[:, 0] = q_hi[:, 0] = waypoints.q[0]
        q_lo[:, -1] = q_hi[:, -1] = waypoints.q[-1]
        rest_lo, rest_hi = -np.ones((nq, K)), np.ones((nq, K))
        rest_lo[:, [0, -1]] = rest_hi[:, [0, -1]] = 0.0
        sig_lo, sig_hi = np.full((1, K), s_lo), np.full((1, K), s_hi)
        sig_lo[0, 0] = sig_hi[0, 0] = s_first
        sig_lo[0, -1] = sig_hi[0, -1] = s_last
        # polynomial coefficients: free up to each knot's degree (zero above it), or fixed to the given ones
        if fixed_coef is not None:
            width = fixed_coef.shape[1]
            c_fix = np.zeros((m_deg, K))
            c_fix[: width - 1, :] = fixed_coef[nearest, 1:].T
            c_lo = c_hi = c_ws = c_fix
        else:
            free = np.arange(m_deg)[:, None] < deg_k[None, :]  # (m, K)
            c_lo, c_hi = np.where(free, -np.inf, 0.0), np.where(free, np.inf, 0.0)
            c_ws = np.zeros((m_deg, K))
            for k in range(K):
                c_ws[: deg_k[k], k] = fit_coefficients(arm, q_ref[k], int(deg_k[k]))[1:]
        lbx = self._pack_x(q=q_lo, v=rest_lo, a=rest_lo, j=-np.ones((nq, K - 1)), sig=sig_lo,
                           sub=np.full((S, K - 1), s_lo), coef=c_lo)["x"]
        ubx = self._pack_x(q=q_hi, v=rest_hi, a=rest_hi, j=np.ones((nq, K - 1)), sig=sig_hi,
                           sub=np.full((S, K - 1), s_hi), coef=c_hi)["x"]

        # warm start: waypoints at the knots, finite differences clipped to the limits
        qd_ws = np.clip(np.gradient(q_ref, h, axis=0) / vmax, -1, 1)
        qd_ws[[0, -1]] = 0.0
        qdd_ws = np.clip(np.gradient(qd_ws * vmax, h, axis=0) / amax, -1, 1)
        qdd_ws[[0, -1]] = 0.0
        j_ws = np.clip(np.diff(qdd_ws * amax, axis=0) / h / jmax, -1, 1)
        s_knots = np.interp(t_nom, waypoints.t, waypoints.s)
        t_sub = waypoints.t[0] + (tau[:-1, None] + h * np.arange(1, S + 1)[None, :] / (S + 1)) * (nominal / T)
        s_sub = np.interp(t_sub, waypoints.t, waypoints.s).T  # (S, K-1)
        x0 = self._pack_x(q=q_ref.T, v=qd_ws.T, a=qdd_ws.T, j=j_ws.T, sig=s_knots[None, :], sub=s_sub,
                          coef=c_ws)["x"]
        x0 = np.clip(np.asarray(x0).ravel(), np.asarray(lbx).ravel(), np.asarray(ubx).ravel())

        # ---------------------------------------------------------------- solve
        t_solve = time.perf_counter()
        sol = self.solver(x0=x0, p=p_val, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        solve_time = time.perf_counter() - t_solve
        self.uses += 1
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        xs = sol["x"]
        info = {
            "status": status,
            "iterations": int(stats.get("iter_count", 0)),
            "objective": float(sol["f"]),
            "n_knots": K,
            "path_subsamples": S,
            "clearance_subsamples": st.clearance_subsamples,
            "duration_s": T,
            "nominal_duration_s": nominal,
            "solve_time_s": solve_time,
            "compiled": self.compiled,
            "solver_loaded": self.loaded,
            "solver_build_time_s": self.build_time_s,
            "solver_uses": self.uses,
            "n_variables": self.n_variables,
            "n_constraints": self.n_constraints,
        }
        if self.compile_error:
            info["compile_error"] = self.compile_error
        parts = self._parts(x=xs, p=p_val)
        info.update(objective_jerk=float(parts["jerk"]),
                    objective_polynomial=float(polynomial_weight) * float(parts["polynomial"]),
                    objective_reference=float(reference_weight) * float(parts["reference"]))
        if status not in ACCEPTED:
            raise TrajoptError(f"trajopt: IPOPT did not converge ({status}, {info['iterations']} iterations); "
                               "try a longer duration, more knots or a smaller clearance", status,
                               {**info, "x": np.asarray(xs).ravel()})

        # ---------------------------------------------------------------- result
        var = {k: np.asarray(v) for k, v in self._unpack_x(x=xs).items()}  # (rows, knots) each
        q_k = var["q"].T.copy()
        qd_k = var["v"].T * vmax
        qdd_k = var["a"].T * amax
        j_k = var["j"].T * jmax
        sig_k = var["sig"].ravel()
        # the knot values come from the solver; the polynomial pieces are rebuilt from
        # (q_k, qd_k, qdd_k, j_k) so that the samples are continuous to rounding
        q_k[0], q_k[-1] = waypoints.q[0], waypoints.q[-1]
        c = np.stack([j_k / 6, qdd_k[:-1] / 2, qd_k[:-1], q_k[:-1]])  # (4, K-1, nq), descending powers
        breaks = waypoints.t[0] + tau
        breaks[-1] = waypoints.t[0] + T
        pp = PPoly(c, breaks, extrapolate=False)
        traj = Trajectory.from_ppoly(pp, dt_sample, method="trajopt")
        gb = {k: np.asarray(v).ravel() for k, v in self._g_blocks(x=xs, p=p_val).items()}
        knot_dev = max(float(np.linalg.norm(arm.tip_position(q_k[k]) - np.asarray(path.point(sig_k[k]), float)))
                       for k in range(K))
        ratios = {
            "peak_velocity_ratio": float(np.max(np.abs(traj.qd) / vmax)),
            "peak_acceleration_ratio": float(np.max(np.abs(traj.qdd) / amax)),
            "peak_jerk_ratio": float(np.max(np.abs(traj.qddd) / jmax)),
        }
        info.update(ratios)
        info["knot_path_deviation_max_m"] = knot_dev
        info["model_clearance_min_m"] = float(np.min(gb["clearance"])) if gb["clearance"].size else float("inf")
        info["path_residual_max_m"] = float(np.max(np.abs(gb["path"]))) if gb["path"].size else 0.0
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
        if gb["clearance"].size and info["model_clearance_min_m"] < clearance - 1e-7:
            problems.append(f"model clearance {info['model_clearance_min_m']:.6g} m < {clearance} m")
        if end_gap > 1e-7:
            problems.append(f"end gap {end_gap:.3g} rad")
        if problems:
            raise TrajoptError(f"trajopt: IPOPT reported {status} but the result fails its checks: "
                               f"{'; '.join(problems)}", "check_failed", info)
        info["compute_s"] = time.perf_counter() - start
        return Trajectory(t=traj.t, q=traj.q, qd=traj.qd, qdd=traj.qdd, qddd=traj.qddd, method="trajopt",
                          compute_time_s=info["compute_s"], info=info, pp=pp)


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
    compiled: bool | None = None,
    **options,
) -> Trajectory:
    """Minimum-jerk whole-trajectory optimisation with the tip on ``path`` (see module docstring).

    The one-call form: a :class:`TrajectoryOptimizer` of the waypoints'
    structure (loaded from the cache directory when it was built before),
    then one solve. Code that solves the same structure repeatedly should
    keep the optimizer instead.

    Args:
        arm: the N-link planar arm (:func:`robots.nlink_arm`), required: its
            Pinocchio model gives the CasADi forward kinematics.
        path: the task path (``point(s)``, e.g. :class:`~planner.model.paths.SemicirclePath`), required.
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
        compiled: see :class:`TrajectoryOptimizer`.

    ``info``: ``status``, ``iterations``, ``objective``, ``objective_jerk``,
    ``objective_polynomial``, ``objective_reference``, ``n_knots``,
    ``duration_s``, ``nominal_duration_s``, ``build_time_s`` (this call's
    construction: build, or load from the cache directory), ``solve_time_s``,
    ``compiled``, ``solver_loaded``, ``solver_build_time_s``, ``solver_uses``,
    ``knot_path_deviation_max_m``, ``model_clearance_min_m`` (of the smooth
    model, at the constrained instants; inf without obstacles),
    ``peak_velocity_ratio``, ``peak_acceleration_ratio``, ``peak_jerk_ratio``.

    Raises:
        ValueError: missing ``arm``/``path``, malformed options, end waypoints off the path.
        TrajoptError: IPOPT failed, or the result fails the independent checks.
    """
    check_inputs(waypoints, limits, dt_sample)
    reject_options("trajopt", options)
    if arm is None or path is None:
        missing = [n for n, v in (("arm", arm), ("path", path)) if v is None]
        raise InvalidSetting(f"trajopt needs the keyword option(s) {', '.join(missing)} (forward kinematics and task path)")
    if not getattr(arm, "is_planar_chain", False):
        raise InvalidSetting("trajopt needs an N-link planar arm (robots.nlink_arm)")
    if arm.nq != waypoints.nq:
        raise InvalidSetting(f"arm has {arm.nq} joints, the waypoints {waypoints.nq}")
    K = DEFAULT_KNOTS if n_knots is None else int(n_knots)
    if K < 4:
        raise InvalidSetting(f"n_knots must be >= 4, got {n_knots}")
    if polynomial_weight < 0 or reference_weight < 0:
        raise InvalidSetting("weights must be >= 0")
    if not np.isfinite(clearance):
        raise InvalidSetting("clearance must be finite")
    start = time.perf_counter()
    deg_wp, _ = _polynomial_data(waypoints, coefficients, degrees)
    lo, hi = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
    s_first, s_last = float(waypoints.s[0]), float(waypoints.s[-1])
    opt = TrajectoryOptimizer(
        arm, path, n_knots=K, n_obstacles=len(_capsules(obstacles)), path_subsamples=path_subsamples,
        clearance_subsamples=clearance_subsamples, samples_per_link=samples_per_link,
        max_degree=int(np.max(deg_wp)), finite_joints=np.flatnonzero(np.isfinite(lo) & np.isfinite(hi)),
        max_iter=max_iter, solver_options=solver_options, compiled=compiled,
        check_at=(s_first, 0.5 * (s_first + s_last), s_last))
    tr = opt.solve(waypoints, limits, dt_sample=dt_sample, obstacles=obstacles, clearance=clearance,
                   polynomial_weight=polynomial_weight, reference_weight=reference_weight, duration=duration,
                   coefficients=coefficients, degrees=degrees)
    tr.info["build_time_s"] = opt.build_time_s
    tr.info["solver_reused"] = opt.loaded
    elapsed = time.perf_counter() - start
    return Trajectory(t=tr.t, q=tr.q, qd=tr.qd, qdd=tr.qdd, qddd=tr.qddd, method="trajopt",
                      compute_time_s=elapsed, info=tr.info, pp=tr.pp)
