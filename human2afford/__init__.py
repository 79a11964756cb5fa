"""Human2Afford: pose-centred affordance data from human videos (RoboPCA's data pipeline)."""

__version__ = "0.1.0"
