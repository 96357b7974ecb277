"""Object classes: which team carries an object, from its perceived size and declared mass (pure).

    >>> choose_team("auto", (0.08, 0.02, 0.18), 0.3, squeeze_min_n=8.0).n_robots
    1
    >>> choose_team("auto", (0.5, 0.35, 0.25), 1.2, squeeze_min_n=8.0).strategy
    'flat'

A task asks for a grasp strategy or leaves it to the coordinator (``auto``, the default):

* an object narrow enough to pass between one gripper's open fingers and short enough for
  them to reach its centre (:func:`coordinator.grasps.pinch_fits`), and within one arm's
  payload (``ONE_ROBOT_MAX_MASS_KG``) or of unknown mass, is pinched and carried by **one**
  robot (``pinch``);
* anything else by **two**, pressing pads on opposite faces (``flat``, the grasp that holds the
  most), when its mass, if declared, is within what they hold;
* a heavier one is refused with what the grasps hold.

A strategy asked for explicitly is checked the same way and refused with the reason if the
object does not fit it. Whether a team can reach the object at all is the robots' bids' to say.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast, get_args

from numpy.typing import ArrayLike

from common.errors import ComanipError
from common.messages import GraspStrategy
from coordinator.grasps import (
    ONE_ROBOT_MAX_MASS_KG,
    PINCH_MAX_DEPTH_M,
    PINCH_MAX_SIDE_M,
    Strategy,
    check_size,
    hold_capacity_kg,
    pinch_fits,
    team_size,
)

REQUESTED: tuple[str, ...] = get_args(GraspStrategy)


class TeamRefusedError(ComanipError):
    """The object cannot be carried with the grasp asked for, or by the fleet's teams at all."""


@dataclass(frozen=True)
class TeamChoice:
    strategy: Strategy
    n_robots: int
    why: str  # for the task's log and event


def min_team_size(requested: str) -> int:
    """The fewest robots a task asking for ``requested`` may need before its object is seen."""
    return 1 if requested == "auto" else team_size(requested)


def heaviest_kg(requested: str, squeeze_min_n: float) -> float:
    """The heaviest object a task asking for ``requested`` may carry [kg]."""
    if requested == "auto":
        return max(hold_capacity_kg(s, squeeze_min_n) for s in ("flat", "two-finger", "pinch"))
    return hold_capacity_kg(requested, squeeze_min_n)


def _describe(size: ArrayLike) -> str:
    l, w, h = (float(v) for v in check_size(size))
    return f"{l:.3f} x {w:.3f} x {h:.3f} m"


def choose_team(
    requested: str, size_lwh: ArrayLike, mass_kg: float | None, *, squeeze_min_n: float
) -> TeamChoice:
    """The grasp and team size for an object of ``size_lwh`` (l, w, h) [m] and declared
    ``mass_kg`` (None: unknown); raises :class:`TeamRefusedError` with the reason."""
    if requested not in REQUESTED:
        raise TeamRefusedError(f"grasp strategy {requested!r} is not valid: use one of {REQUESTED}")
    size = _describe(size_lwh)
    fits = pinch_fits(size_lwh)
    one = ONE_ROBOT_MAX_MASS_KG
    mass = "of unknown mass" if mass_kg is None else f"of {mass_kg:g} kg"
    if requested == "pinch" and not fits:
        raise TeamRefusedError(
            f"the object ({size}) does not fit one gripper: a pinch takes a side of at most "
            f"{PINCH_MAX_SIDE_M:.3f} m with the other at most {PINCH_MAX_DEPTH_M:.3f} m"
        )
    if requested == "pinch" or (
        requested == "auto" and fits and (mass_kg is None or mass_kg <= one)
    ):
        if mass_kg is not None and mass_kg > one:
            raise TeamRefusedError(
                f"the object of {mass_kg:g} kg is too heavy for one robot: one arm carries at "
                f"most {one:.2f} kg"
            )
        return TeamChoice("pinch", 1, f"one robot pinches the object ({size}, {mass})")
    strategy = cast(Strategy, "flat" if requested == "auto" else requested)
    cap = hold_capacity_kg(strategy, squeeze_min_n)
    if mass_kg is not None and mass_kg > cap:
        flat = hold_capacity_kg("flat", squeeze_min_n)
        hint = f"; a flat grasp holds {flat:.2f} kg" if mass_kg <= flat else ""
        raise TeamRefusedError(
            f"the object of {mass_kg:g} kg is too heavy for a {strategy} grasp by two robots: "
            f"it holds at most {cap:.2f} kg{hint}"
        )
    if requested != "auto":
        return TeamChoice(strategy, 2, f"two robots, {strategy} as asked ({size}, {mass})")
    why = (
        f"heavier than one arm's {one:.2f} kg"
        if fits
        else f"larger than one gripper takes: a side up to {PINCH_MAX_SIDE_M:.3f} m, the other "
        f"up to {PINCH_MAX_DEPTH_M:.3f} m"
    )
    return TeamChoice(strategy, 2, f"two robots press its faces ({size}, {mass}: {why})")
