"""The study's arm in the browser, one module per job (see :mod:`asqrl.study.arm.view`), with the relay beside
them (:mod:`asqrl.study.arm.relay`)."""

from .model import ArmModel, ArmSession
from .view import ArmView

__all__ = ["ArmModel", "ArmSession", "ArmView"]
