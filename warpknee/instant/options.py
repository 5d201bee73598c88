"""The instant's options: modelling choices (how each knee angle is taken, what a rotation out of the muscles' reach does) and the iteration's controls; no FE here."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from warpknee.knee.options import KneeRunOptions
from warpknee.msk.optimize import (
    OptimizationOptions,
)

COMPONENTS = ("flexion", "adduction", "internal")


@dataclass
class DriverOptions:
    """Settings of the iteration; ``run`` holds the FE solver's."""

    mode: str = "global"
    tolerance_Nm: float = 0.1  # on every unbalanced JCS moment
    max_iterations: int = 20
    rotation_step_deg: float = 1.0  # largest rotation per FE increment: larger ones slide and cut back
    force_step_N: float = 250.0  # largest change of any applied force per FE increment
    optimizer: str = "slsqp"  # or "cvxpy"; where SLSQP does not converge, cvxpy solves the step
    # share of the optimiser's change in muscle forces applied per iteration. It starts at
    # ``relaxation`` and halves (down to ``min_relaxation``) whenever the largest unbalanced
    # moment grows: the knee's passive moments respond to the muscle forces, and at loaded
    # instants the undamped iteration overshoots and oscillates
    relaxation: float = 1.0
    min_relaxation: float = 0.25
    # and doubles again (up to ``relaxation``) after this many iterations in a row that lowered
    # it (0: never, the default). A share left at its floor makes the iteration crawl (each
    # iteration then removes only that share of what is left: the measured trial's 75 % went
    # 0.99, 0.79, 0.61, 0.46, ... down to 0.115 N m at the 20-iteration limit), but with
    # recovery after 2 the same instant went back to oscillating (0.31, 0.62, 0.50, 0.21, 0.37
    # N m) and its steps to cutbacks and traverses, so recovery stays an option
    relaxation_recovery: int = 0
    # and, after an iteration that lowered the unbalanced moments without turning them (their
    # vectors within ``steady_cosine`` of parallel), the share that would have removed them at
    # that rate: a step with share w that leaves the ratio r of the moments says the knee
    # answers with a gain of (1 - r) / w, so w / (1 - r) removes the rest (up to
    # ``relaxation``). The measured trial's 75 % crawled at r = 0.8 with w at its floor of 0.25
    # (0.99, 0.79, 0.61, ... 0.115 N m), its moments keeping their direction to a cosine of
    # 0.999; 0 or less: off
    steady_cosine: float = 0.95
    # the iteration's knee moment arms: every muscle's from the linearised FE knee (its
    # geometric arm plus the contacts' and ligaments' response); False: geometric arms for the
    # tibial muscles, as METHOD 5 has them (the reported muscle moments always use those)
    effective_lever_arms: bool = True
    # a muscle step that load control cannot finish keeps the equilibrium it reached, with that
    # share of the step's change in forces, if it got at least this far (the next iteration
    # goes on from there); below it, or for the other steps, the step is traversed
    least_step_share: float = 0.25
    # a step to the closest reachable demand is taken while the iteration still makes progress:
    # the instant stops with the InfeasibleDemandError once this many iterations in a row have
    # not brought the largest unbalanced moment below out_of_reach_progress times its smallest
    # value so far. The shortfall moves between the knee's equations as its state changes
    # (toe-off: adduction, then internal rotation), so comparing one step's shortfall with the
    # last one's stops live iterations; an iteration that creeps towards its closest reach
    # (toe-off: 0.936, 0.935 N m) makes no progress
    out_of_reach_patience: int = 2
    out_of_reach_progress: float = 0.9
    rotate_first: bool = False  # rotate the unloaded joint, then prestrain (the order is immaterial at equilibrium)
    # the knee adduction prescribed: "prescribed", the gait data's; "passive", this knee's own
    # at the instant's flexion and internal rotation (``passive_path_deg``). Gait data's
    # adduction is the subject's knee's, or another model's estimate of it (the cohorts'
    # COMAK angles): prescribed on this knee, a misfit of a few degrees lifts a compartment
    # off, and at 25 % of stance 2.2 deg of it put the knee out of the muscles' reach;
    # "free", not prescribed at all: the tibia's adduction is left free through the instant,
    # the knee's contacts and ligaments balance the adduction moment, the muscle problem drops
    # that knee equation, and the angle is a result
    adduction: str = "prescribed"
    # the knee internal rotation, likewise: "passive" takes this knee's own at the instant's
    # flexion (and adduction, where that is prescribed). At toe-off (38 deg of flexion) the
    # cohort's 3 deg lies about 7 deg external of this knee's path, and internal rotation
    # was out of the muscles' reach by 1.7 N m; "free" as for the adduction
    internal_rotation: str = "prescribed"
    # what a stance study does with an instant that stops because a prescribed knee rotation's
    # moment is out of the muscles' reach (the InfeasibleDemandError on the knee adduction or
    # internal rotation equation): "release", solve it on from its last state with that
    # rotation free, the knee balancing its moment (``released_options``; the record says so);
    # "stop", keep the stopped instant. The cohorts' angles are the subject's knee's, or
    # another model's estimate of it: on this knee they can lie off its passive path by more
    # than the muscles can pull back (normal cohort, 25 % and 100 % of stance: 4.5 and 1.3 N m
    # short at internal rotation), where the instant has no solution with the angle held
    out_of_reach: str = "release"
    # a warm start's carried-over state leaves the tissues out of equilibrium on this mesh (the
    # simplified knee's strains in the refined knee's materials: 7 to 10 kN on the tibia at 25
    # and 75 % of stance). Its first solve is posed at the instant's loads at once; where that
    # fails, the imbalance is added to the loads and shed over this many increments, which can
    # cut back (0: never). Shed from the start, the refined 75 % instant in local mode was
    # still in that solve after 22 minutes alone on the 2 cores; posed at once it took 20
    # Newton iterations (869 s, sharing the cores three ways)
    warm_release_increments: int = 4
    run: KneeRunOptions = field(default_factory=KneeRunOptions)
    optimization: OptimizationOptions = field(default_factory=OptimizationOptions)


# the instant's field of each knee angle the driver may take from the knee's passive path
INSTANT_ANGLE_FIELDS = {"adduction": "knee_adduction_deg", "internal": "knee_internal_deg"}


ANGLE_CHOICES = ("prescribed", "passive", "free")  # DriverOptions.adduction, .internal_rotation


def _angles_taken(options: DriverOptions, how_taken: str) -> tuple[str, ...]:
    """The knee angles ("adduction", "internal") whose option in ``options`` is ``how_taken``."""
    names = []
    for name, option in (("adduction", "adduction"), ("internal", "internal_rotation")):
        how = getattr(options, option)
        if how not in ANGLE_CHOICES:
            raise ValueError(f"driver: {option} must be one of {', '.join(ANGLE_CHOICES)}, got {how!r}")
        if how == how_taken:
            names.append(name)
    return tuple(names)


def passive_angles(options: DriverOptions) -> tuple[str, ...]:
    """The knee angles ("adduction", "internal") ``options`` take from the knee's passive path."""
    return _angles_taken(options, "passive")


def free_angles(options: DriverOptions) -> tuple[str, ...]:
    """The knee angles ("adduction", "internal") ``options`` leave free through the instant."""
    return _angles_taken(options, "free")


def held_rotations(options: DriverOptions) -> tuple[int, ...]:
    """The tibia's JCS rotations (columns of COMPONENTS) an instant holds: the flexion always,
    the others unless ``options`` leave them free."""
    free = free_angles(options)
    return tuple(i for i, name in enumerate(COMPONENTS) if name not in free)


OUT_OF_REACH_CHOICES = ("release", "stop")  # DriverOptions.out_of_reach


# the knee equation of each rotation an instant may release, and the option that holds it
RELEASABLE = {"knee adduction": ("adduction", "adduction"), "knee internal": ("internal", "internal_rotation")}


def released_options(options: DriverOptions, rotation: str) -> DriverOptions:
    """``options`` with the knee ``rotation`` ("adduction", "internal") left free."""
    option = {name: opt for name, opt in RELEASABLE.values()}[rotation]
    return replace(options, **{option: "free"})


def prestrain_options(options: DriverOptions) -> DriverOptions:
    """Options for solving a study's shared prestrain: the passive path's angles are not needed
    for it (it is solved at the reference pose), but the rotations held must be the instants'."""
    return replace(
        options,
        adduction="prescribed" if options.adduction == "passive" else options.adduction,
        internal_rotation="prescribed" if options.internal_rotation == "passive" else options.internal_rotation,
    )
