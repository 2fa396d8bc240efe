"""A camera path: keyframes of the eye and the target, interpolated in time.

A scene file's ``[camera_path]`` table (docs/scenes.md) gives the keyframe ``times`` (seconds,
increasing) and, for each, an ``eye`` and/or a ``target`` position; ``render(scene, time)``
places the camera at ``time`` on the path (``place_camera``) before anything is drawn, so an
animation (``softpond render --frames``) or a sweep over ``time`` flies the camera. Before the
first keyframe and after the last the camera holds the end's position; ``up``, the lens and the
planes stay the ``[camera]`` table's.

Interpolation, in float64 with ``+``, ``-``, ``*``, ``/`` in a fixed order (Python floats: the
same bits on every machine, docs/reproducibility.md):

- ``linear``: ``p = p_i + s * (p_{i+1} - p_i)`` with ``s = (t - t_i) / (t_{i+1} - t_i)``;
- ``catmull-rom``: the cubic Hermite segment through ``p_i`` and ``p_{i+1}`` with the tangents
  ``m_i = (p_{i+1} - p_{i-1}) / (t_{i+1} - t_{i-1})`` (one-sided at the ends), which passes
  through every keyframe exactly and has a continuous velocity (non-uniform keyframe times too).
"""

from __future__ import annotations

import bisect
import dataclasses
from dataclasses import dataclass

from . import checks
from .errors import SceneError
from .checks import show_value

MAX_KEYS = 4096
INTERPOLATIONS = ("linear", "catmull-rom")


@checks.described(f"an increasing list of 1 to {MAX_KEYS} numbers (seconds)")
def _times(v):
    if not isinstance(v, (list, tuple)) or not 1 <= len(v) <= MAX_KEYS:
        raise checks.Bad(_times.desc)
    try:
        out = tuple(checks.finite(x) for x in v)
    except checks.Bad:
        raise checks.Bad(_times.desc) from None
    if any(not a < b for a, b in zip(out, out[1:])):
        raise checks.Bad(_times.desc)
    return out


@checks.described("a list of positions (lists of 3 numbers), one per time")
def _points(v):
    if not isinstance(v, (list, tuple)) or not 1 <= len(v) <= MAX_KEYS:
        raise checks.Bad(_points.desc)
    try:
        return tuple(checks.vector(3)(p) for p in v)
    except checks.Bad:
        raise checks.Bad(_points.desc) from None


# The scene file's [camera_path] table (config.SCHEMA) and what each key means (config.FILE_KEYS).
SCHEMA = {"times": _times, "eye": _points, "target": _points, "interpolation": checks.choice(*INTERPOLATIONS)}
FILE_KEYS = {
    ("camera_path", "times"): (None, "keyframe times in seconds; before the first and after the last the camera "
                                     "holds the end's position"),
    ("camera_path", "eye"): (None, "the eye at each keyframe time (none: [camera] eye at every time)"),
    ("camera_path", "target"): (None, "the point looked at at each keyframe time (none: [camera] target)"),
    ("camera_path", "interpolation"): ("catmull-rom", "between keyframes: straight lines, or the Catmull-Rom "
                                                      "spline through every keyframe"),
}


class PathError(SceneError):
    """A camera path that is not one: ``key`` is the key to blame, ``expected`` what would fit."""

    def __init__(self, key: str, expected: str):
        super().__init__(f"camera_path {key}: {expected}")
        self.key, self.expected = key, expected


@dataclass(frozen=True)
class CameraPath:
    """Keyframes of the eye and/or the target (``None``: the scene camera's) at ``times``."""

    times: tuple[float, ...]
    eye: tuple[tuple[float, float, float], ...] | None = None
    target: tuple[tuple[float, float, float], ...] | None = None
    interpolation: str = "catmull-rom"

    def __post_init__(self):
        problem = _problem(self)
        if problem:
            raise PathError(*problem)

    def at(self, time: float) -> tuple[tuple | None, tuple | None]:
        """(eye, target) at ``time`` (None where the path does not move it)."""
        return _sample(self.times, self.eye, time, self.interpolation), _sample(self.times, self.target, time,
                                                                               self.interpolation)


def _problem(path: CameraPath) -> tuple[str, str] | None:
    """What is wrong with a path as a whole, as (key, "expected ..."), or None."""
    for key, check in SCHEMA.items():
        value = getattr(path, key)
        if value is None and key in ("eye", "target"):
            continue
        try:
            check(value)
        except checks.Bad as e:
            return key, f"expected {e.expected}, got {show_value(value)}"
    if path.eye is None and path.target is None:
        return "times", "expected eye or target beside it (the path moves at least one)"
    for key in ("eye", "target"):
        pts = getattr(path, key)
        if pts is not None and len(pts) != len(path.times):
            return key, f"expected {len(path.times)} positions (one per time), got {len(pts)}"
    return None


def from_table(src: str, table: dict) -> CameraPath | None:
    """The path of a checked ``[camera_path]`` table (``config`` checked each key); None when
    the table is empty; SceneError naming ``src`` and the key for what involves several keys."""
    if not table:
        return None
    if "times" not in table:
        raise SceneError(f"{src}: [camera_path] {next(iter(table))}: only valid together with times")
    try:
        return CameraPath(table["times"], table.get("eye"), table.get("target"),
                          table.get("interpolation", "catmull-rom"))
    except PathError as e:
        raise SceneError(f"{src}: [camera_path] {e.key}: {e.expected}") from None


def _lerp(a, b, s: float) -> tuple:
    return tuple(x + s * (y - x) for x, y in zip(a, b))


def _sample(times, points, t: float, interpolation: str):
    if points is None:
        return None
    n = len(times)
    if n == 1 or t <= times[0]:
        return tuple(points[0])
    if t >= times[-1]:
        return tuple(points[-1])
    i = bisect.bisect_right(times, t) - 1  # times[i] <= t < times[i + 1]
    t0, t1 = times[i], times[i + 1]
    h = t1 - t0
    s = (t - t0) / h
    p0, p1 = points[i], points[i + 1]
    if interpolation == "linear":
        return _lerp(p0, p1, s)
    m0, m1 = _tangent(times, points, i), _tangent(times, points, i + 1)
    s2 = s * s
    s3 = s2 * s
    h00 = 2.0 * s3 - 3.0 * s2 + 1.0
    h10 = s3 - 2.0 * s2 + s
    h01 = 3.0 * s2 - 2.0 * s3
    h11 = s3 - s2
    return tuple(h00 * a + h10 * h * ma + h01 * b + h11 * h * mb for a, ma, b, mb in zip(p0, m0, p1, m1))


def _tangent(times, points, i: int) -> tuple:
    """The Catmull-Rom tangent at keyframe ``i``: the central difference, one-sided at the ends."""
    lo, hi = max(i - 1, 0), min(i + 1, len(times) - 1)
    dt = times[hi] - times[lo]
    return tuple((b - a) / dt for a, b in zip(points[lo], points[hi]))


def place_camera(scene, time: float):
    """``scene`` with its camera at ``time`` on its ``camera_path`` (and no path left, so placing
    again changes nothing); the scene itself when it has none. SceneError when the camera at
    that time is not a valid camera (``validate.camera_problem``: target on the eye, up along
    the view)."""
    path = getattr(scene, "camera_path", None)
    if path is None:
        return scene
    from .validate import camera_problem

    eye, target = path.at(time)
    cam = dataclasses.replace(scene.camera, **({"eye": eye} if eye is not None else {}),
                              **({"target": target} if target is not None else {}))
    problem = camera_problem(cam, ("eye", "target"))
    if problem:
        raise SceneError(f"camera_path at t={time!r}: {problem[0]}: {problem[1]}")
    return dataclasses.replace(scene, camera=cam, camera_path=None)
