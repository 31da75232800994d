"""Smoothing of IK joint waypoints into joint trajectories, one module per method.

Every method has the signature

    smooth(waypoints: Waypoints, limits: JointLimits, *, dt_sample: float = 1e-3, **options) -> Trajectory

* ``raw``: the waypoints at the nominal step (the reference with the spikes);
* ``timestep``: paper remedy 1, longer steps where the limits demand;
* ``linearise``: paper remedy 2 (eqs. 3-4), linear profiles in obstacle regions;
* ``ruckig``: Ruckig tracking the waypoint stream online (jerk-limited);
* ``toppra``: time-optimal path parameterisation;
* ``trajopt``: whole-trajectory CasADi/IPOPT optimisation (minimum jerk, tip on
  the task path, soft configuration polynomial, hard clearance and limits);
  it needs the keyword options ``arm`` and ``path``.

A method is a :class:`SmoothingMethod`. The **options it declares** are its
keyword-only parameters after ``dt_sample``, with their defaults
(:func:`options_of`); it refuses any other (``ValueError``). Of these,
:func:`planner.runs.comparison.method_options` fills ``arm``, ``path``,
``obstacles`` and ``clearance`` from the scenario for every method that
declares them. :func:`register` adds a method under a name, so that
:func:`smooth` and the comparison (``methods=[name]``) run it.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

from planner.smoothing import linearise, raw, ruckig, timestep, toppra, trajopt
from planner.model.trajectory import Trajectory, Waypoints
from robots.arm import JointLimits
from planner.core.errors import InvalidSetting, InvalidType


@runtime_checkable
class SmoothingMethod(Protocol):
    """A smoothing method: waypoints and joint limits in, a :class:`~planner.model.trajectory.Trajectory` out.

    ``waypoints``: the IK waypoints (time stamps, configurations); ``limits``: the arm's joint limits;
    ``dt_sample``: the sample step of the returned trajectory, s. The other keyword-only parameters are
    the options it declares (:func:`options_of`).
    """

    def __call__(self, waypoints: Waypoints, limits: JointLimits, *, dt_sample: float = 1e-3,
                 **options: Any) -> Trajectory: ...


METHODS: dict[str, SmoothingMethod] = {
    "raw": raw.smooth,
    "timestep": timestep.smooth,
    "linearise": linearise.smooth,
    "ruckig": ruckig.smooth,
    "toppra": toppra.smooth,
    "trajopt": trajopt.smooth,
}


def method(name: str) -> SmoothingMethod:
    """The method registered as ``name`` (ValueError naming the available ones)."""
    try:
        return METHODS[name]
    except KeyError:
        raise InvalidSetting(f"unknown smoothing method {name!r}; available: {sorted(METHODS)}") from None


def smooth(name: str, waypoints: Waypoints, limits: JointLimits, **kw) -> Trajectory:
    """Run the method ``name`` of :data:`METHODS`."""
    return method(name)(waypoints, limits, **kw)


def options_of(method_or_name: str | Callable[..., Trajectory]) -> dict[str, Any]:
    """The options a method declares: its keyword-only parameters other than ``dt_sample``, with their
    defaults (``inspect.Parameter.empty`` for one without), in declaration order."""
    m = method(method_or_name) if isinstance(method_or_name, str) else method_or_name
    return {p.name: p.default for p in inspect.signature(m).parameters.values()
            if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name != "dt_sample"}


def register(name: str, smoother: Callable[..., Trajectory], *, replace: bool = False) -> SmoothingMethod:
    """Add ``smoother`` to :data:`METHODS` as ``name`` and return it.

    It must take ``(waypoints, limits)`` positionally and ``dt_sample`` by keyword
    (:class:`SmoothingMethod`); ``replace=True`` lets it take the place of a method of that name.
    """
    if not isinstance(name, str) or not name:
        raise InvalidSetting(f"a smoothing method needs a non-empty name, got {name!r}")
    if name in METHODS and not replace:
        raise InvalidSetting(f"a smoothing method {name!r} is already registered (replace=True to replace it)")
    if not callable(smoother):
        raise InvalidType(f"smoothing method {name!r} is not callable: {smoother!r}")
    params = list(inspect.signature(smoother).parameters.values())
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    takes_dt = any(p.name == "dt_sample" and p.kind is not p.POSITIONAL_ONLY for p in params) or \
        any(p.kind is p.VAR_KEYWORD for p in params)
    if len(positional) < 2 or not takes_dt:
        raise InvalidType(f"smoothing method {name!r} must be smooth(waypoints, limits, *, dt_sample=..., **options)")
    METHODS[name] = smoother
    return smoother


def unregister(name: str) -> SmoothingMethod:
    """Remove the method ``name`` from :data:`METHODS` and return it."""
    m = method(name)
    del METHODS[name]
    return m


__all__ = ["METHODS", "SmoothingMethod", "method", "options_of", "register", "smooth", "unregister", "raw",
           "timestep", "linearise", "ruckig", "toppra", "trajopt"]
