"""Statistics for studies with people: mixed models as lme4/lmerTest/emmeans compute them, and R as the check.

:mod:`asqrl.stats.mixed` is the Python engine; :mod:`asqrl.stats.r_engine` runs the
same model in R. Nothing here knows of studies.
"""

from .mixed import fit_lmm

__all__ = ["fit_lmm"]
