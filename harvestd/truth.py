"""The true figures of one approach, from the plant's ground truth (``ports.PlantTruth``, which
only the simulated robot has); the approach error the robot measures is ``motion.MotionResult``'s.

Both are taken when the detach starts (the approach over: servos commanded to zero, the
carriage arrived), base frame, metres:

- ``true_error``: the tube mouth where the plant comes to rest (the servos' lag and the
  gearboxes' backlash played out; ``PlantTruth.rest_mouth_m``) against the planner's target;
- ``tube_to_apple``: the tube mouth as it is then against where it should be on the true apple,
  its true centre then (it may sway) brought back along the tube axis by its true radius and
  the planner's stand-off (``planner.mouth_target``): the detection's error and the arm's
  together, what the vacuum meets. The apple is the one on the tree nearest the planner's
  estimate of its centre, within ``planner.merge_distance_m`` (the planner's "one apple"); for
  a pick sent to a point, nearest the point, within that and ``POINT_REACH_M`` more. None if
  no apple is there (a retry after the apple fell: nothing to aim at), or the mouth's place on
  it needs a joint past its limits.
"""

from __future__ import annotations

from harvestd.control.kinematics import ArmModel
from harvestd.planner import mouth_target
from harvestd.ports import PlantTruth
from harvestd.records import XYZ, Miss

# For a pick sent to a point: how much further than the merge distance its apple's centre may
# be (the point is the mouth's, an apple's radius and the stand-off in front of the centre).
POINT_REACH_M = 0.06


def true_error(truth: PlantTruth, target: XYZ) -> Miss:
    """The mouth at rest against ``target``."""
    return Miss.between(truth.rest_mouth_m(), target)


def tube_to_apple(
    truth: PlantTruth, model: ArmModel, standoff_m: float, aimed_at: XYZ, within_m: float
) -> Miss | None:
    """The mouth now against where it should be on the true apple nearest ``aimed_at`` (within
    ``within_m``)."""
    apple = truth.apple_near(aimed_at, within_m)
    if apple is None:
        return None
    wanted = mouth_target(model, apple.centre_m, apple.radius_m, standoff_m)
    if isinstance(wanted, str):
        return None
    point = wanted.point
    return Miss.between(truth.tube_mouth_m(), (point.x_m, point.y_m, point.z_m))
