"""The instant's options: modelling choices (how each knee angle is taken, what a rotation out of
the muscles' reach does) and the iteration's controls; no FE here."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from warpknee.knee.options import KneeRunOptions
from warpknee.msk.optimize import OptimizationOptions

COMPONENTS = ("flexion", "adduction", "internal")


MODES = ("local", "global")  # METHOD section 5
OPTIMIZERS = ("slsqp", "cvxpy")
ANGLE_CHOICES = ("prescribed", "passive", "free")  # DriverOptions.adduction, .internal_rotation
OUT_OF_REACH_CHOICES = ("release", "stop")  # DriverOptions.out_of_reach


@dataclass
class DriverOptions:
    """The iteration at one instant (``[instant]`` of a configuration file); ``run`` holds the
    knee solve's options and ``optimization`` the muscle problem's. Moments N m, forces N."""

    # which equations the muscles balance: "local", the knee and ankle; "global", the hip too
    mode: str = field(default="global", metadata={"choices": MODES})
    tolerance_Nm: float = 0.1  # converged when every unbalanced JCS moment is below this
    max_iterations: int = 20  # muscle iterations before the instant stops unconverged
    rotation_step_deg: float = 1.0  # largest rotation per FE increment: larger ones slide and cut back
    force_step_N: float = 250.0  # largest change of any applied force per FE increment
    # the muscle problem's solver; where SLSQP does not converge, cvxpy solves the step
    optimizer: str = field(default="slsqp", metadata={"choices": OPTIMIZERS})
    # share of the optimiser's change in muscle forces applied per iteration; it halves, down to
    # min_relaxation, whenever the largest unbalanced moment grows (the undamped iteration oscillates)
    relaxation: float = field(default=1.0, metadata={"range": (0.0, 1.0)})
    min_relaxation: float = field(default=0.25, metadata={"range": (0.0, 1.0)})  # the share's floor
    # doubles the share again after this many iterations in a row that lowered the moments (0: never)
    relaxation_recovery: int = 0
    # after an iteration that lowered the unbalanced moments without turning them (their vectors
    # within this cosine), take the share that removes them at that rate (0 or less: off)
    steady_cosine: float = 0.95
    # the knee moment arms of the iteration from the linearised FE knee (the geometric arm plus
    # the contacts' and ligaments' response); false: geometric arms for the tibial muscles (METHOD 5)
    effective_lever_arms: bool = True
    # an instant whose muscle steps to the closest reachable demand have not progressed this many
    # iterations in a row stops with the InfeasibleDemandError
    out_of_reach_patience: int = 2
    # the knee adduction: "prescribed", the gait data's; "passive", this knee's own at the instant's
    # flexion (docs/stance.md); "free", balanced by the knee, the angle a result
    adduction: str = field(default="prescribed", metadata={"choices": ANGLE_CHOICES})
    # the knee internal rotation, with the same choices as the adduction
    internal_rotation: str = field(default="prescribed", metadata={"choices": ANGLE_CHOICES})
    # an instant stopped because a held rotation's moment is out of the muscles' reach: "release",
    # go on with that rotation free, balanced by the knee (its record says so); "stop", keep it stopped
    out_of_reach: str = field(default="release", metadata={"choices": OUT_OF_REACH_CHOICES})
    run: KneeRunOptions = field(default_factory=KneeRunOptions)
    optimization: OptimizationOptions = field(default_factory=OptimizationOptions)


# the instant's field of each knee angle the driver may take from the knee's passive path
INSTANT_ANGLE_FIELDS = {"adduction": "knee_adduction_deg", "internal": "knee_internal_deg"}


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
