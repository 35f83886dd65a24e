"""The filter's Jacobian policies (:class:`slam.ekf.EkfSlam`'s ``jacobians``), in a module
without numpy so that a command line can offer them without loading the filter."""

from __future__ import annotations

from typing import Literal

#: where the filter evaluates its Jacobians: at the current estimate, or FEJ (slam.ekf)
JacobianPolicy = Literal["standard", "fej"]
JACOBIAN_POLICIES: tuple[JacobianPolicy, ...] = ("standard", "fej")
#: the library's default policy (chosen by measurement: docs/slam.md, "Which policy")
DEFAULT_JACOBIANS: JacobianPolicy = "fej"
