"""Where on the body a bumper contact was, from what the robot knows when it fires.

The bumper is one switch: it says that the body touched something, not where. A contact
that repeats (the robot backs off 0.1 m and drives into the same edge again, every eight
steps) comes from an edge no IR beam and no camera column sees: the blind wedges beside the
beams, or the camera's first half metre. The bumper is the one sensor that saw it, so the
shield keeps the contact (controller/safety/near_field.py, NearField.touch) as an arc of
points on the rim, carried with the robot's motion, and vetoes forward into it until the
robot has turned clear. This module picks the arc (docs/controller.md, "Contacts"):

- the half of the body that led the motion at contact: the front when driving forward or
  turning in place, the back when reversing;
- within it, the bearing of the nearest kept near-field return within `touch_range` of the
  rim (what was seen there is what was hit), with a narrow arc (±SEEN_ARC);
- else the whole leading half (±`arc`, 80°: a forward step cannot touch at 90°): nothing
  says where. Which side's IR is nearer
  does not tell: in the evaluation the body touched on the side whose IR read clear as often
  as on the other, since what a side beam sees, the near field keeps and the shield avoids.

And the turn that clears it: away from the arc's side, or toward the freer side (IR and camera)
when the arc is centred. Pure numpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.actions import LEFT, RIGHT

SEEN_ARC = math.radians(30.0)       # half-width of an arc centred on a seen return
ARC_STEP = math.radians(10.0)       # the arc's points


@dataclass(frozen=True)
class ContactArc:
    bearings: np.ndarray     # radians on the rim, robot frame (0 ahead, left positive)
    turn: int                # LEFT or RIGHT: the turn in place that clears it
    why: str


def _side_distances(ir: np.ndarray, ranges: np.ndarray | None, sections: tuple[tuple[int, int], tuple[int, int]],
                    ) -> tuple[float, float]:
    """The nearest return on the left and on the right: side IR (REP 117: -Inf is 0, +Inf and
    NaN nothing) and the camera's side sections."""
    r = np.where(np.asarray(ir, dtype=np.float64) == -np.inf, 0.0, np.asarray(ir, dtype=np.float64))
    r = np.where(np.isfinite(r), r, np.inf)
    left, right = float(r[0]), float(r[2])
    if ranges is not None:
        (l0, l1), (r0, r1) = sections
        left, right = min(left, float(np.min(ranges[l0:l1]))), min(right, float(np.min(ranges[r0:r1])))
    return left, right


def touched_arc(linear: float, angular: float, seen: np.ndarray, ir: np.ndarray, ranges: np.ndarray | None,
                sections: tuple[tuple[int, int], tuple[int, int]], robot_radius: float, touch_range: float,
                arc: float) -> ContactArc:
    """The arc of the rim a contact most likely was on.

    `linear`, `angular`: the command the robot was driving when the bumper fired. `seen`:
    NearField.points ([N, 3] x, y, age in the robot frame). `ir`: left, centre, right (REP 117).
    `ranges`: the fused camera ranges (column 0 the left) or None. `sections`: the left and
    right camera sections. `touch_range`: m beyond the rim a seen return may be and still be
    what was hit. `arc`: the half-width (radians) of the arc when nothing locates the contact.
    """
    back = linear < 0.0 and abs(linear) > 1e-6
    front = math.pi if back else 0.0
    left, right = _side_distances(ir, ranges, sections)
    freer = LEFT if left >= right else RIGHT
    pts = np.asarray(seen, dtype=np.float64).reshape(-1, 3)
    x, y = pts[:, 0], pts[:, 1]
    dist = np.hypot(x, y)
    leading = (x < 0.0) if back else (x > 0.0)
    close = leading & (dist <= robot_radius + touch_range)
    if close.any():
        k = int(np.flatnonzero(close)[np.argmin(dist[close])])
        centre = math.atan2(float(y[k]), float(x[k]))
        half, why = SEEN_ARC, "a return seen there"
    else:
        centre, half, why = front, arc, "nothing seen there: the leading half"
    n = max(1, int(round(2 * half / ARC_STEP)) + 1)
    bearings = centre + np.linspace(-half, half, n)
    on_left = math.sin(centre) > 1e-6
    on_right = math.sin(centre) < -1e-6
    turn = RIGHT if on_left else LEFT if on_right else freer
    return ContactArc(bearings, turn, why)
