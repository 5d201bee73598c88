"""Gait inputs: cohorts of instants and the distal wrench on the knee."""

from warpknee.gait.cohort import Cohort, Instant, load_cohort

__all__ = ["Cohort", "Instant", "load_cohort"]
