"""The settings every gated associator shares, in one place.

docs/slam_association.md section 2: all associators use the same prediction (field of view
widened by ``widen_sigma``), the same individual gate, the same new-landmark (augment) gate
and, where they test joint compatibility, the same joint gate and the same JCBB node budget.
``nn``, ``jcbb``, ``lsda`` and ``lsda-literal`` take these as keyword options
(``make_associator(name, **options)``) through :class:`GatedAssociator`; the defaults live in
:class:`AssociationSettings` only.

Every gate is given as a probability (``gate_p``, ``augment_p``, ``joint_p``): the chi-square
value is derived (:attr:`AssociationSettings.gate`, :attr:`AssociationSettings.augment_gate`).
``fov=None`` means no field of view (every map landmark is predicted), here and in
:func:`~slam.association.prediction.predict_landmarks`; the default is ``SensorFov()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypedDict, Unpack, cast

from slam.association.prediction import chi2_gate
from slam.errors import SlamError
from slam.models.observation import SensorFov
from slam.sensor import FieldOfView

#: JCBB's default node budget (``jcbb``, and ``lsda``'s JCBB fallback)
DEFAULT_NODE_BUDGET = 10_000
#: options renamed: old name -> new name (a clear error instead of a silent default)
RENAMED_OPTIONS = {
    "gate": "gate_p (a probability; the chi-square value is derived)",
    "augment_gate": "augment_p (a probability; the chi-square value is derived)",
    "jcbb_node_budget": "node_budget",
}


class AssociationSettingsError(SlamError, ValueError):
    """An association setting out of its range."""


@dataclass(frozen=True, kw_only=True)
class AssociationSettings:
    """``seed`` of any randomised step; ``fov`` the sensor's field of view (None: none, every
    landmark predicted); ``gate_p`` the probability of the individual gate and ``augment_p``
    of the new-landmark gate (chi2 with 2 degrees of freedom); ``joint_p`` the probability of
    the joint-compatibility gate chi2(2k, joint_p); ``widen_sigma`` how many sigmas the field
    of view is widened for the prediction; ``node_budget`` the JCBB search's node budget."""

    seed: int = 0
    fov: FieldOfView | None = field(default_factory=SensorFov)
    gate_p: float = 0.99
    augment_p: float = 0.999
    joint_p: float = 0.99
    widen_sigma: float = 3.0
    node_budget: int = DEFAULT_NODE_BUDGET

    def __post_init__(self) -> None:
        object.__setattr__(self, "seed", int(self.seed))
        for name in ("gate_p", "augment_p", "joint_p"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 < float(v) < 1.0):
                raise AssociationSettingsError(
                    f"{name} must be a probability in (0, 1), got {v!r}"
                )
        if self.augment_p < self.gate_p:
            raise AssociationSettingsError(
                f"augment_p ({self.augment_p}) must be >= gate_p ({self.gate_p}): the "
                "new-landmark gate lies outside the individual gate"
            )
        if not (math.isfinite(self.widen_sigma) and self.widen_sigma >= 0.0):
            raise AssociationSettingsError(
                f"widen_sigma must be finite and >= 0, got {self.widen_sigma!r}"
            )
        if int(self.node_budget) != self.node_budget or self.node_budget < 1:
            raise AssociationSettingsError(
                f"node_budget must be an integer >= 1, got {self.node_budget!r}"
            )
        object.__setattr__(self, "node_budget", int(self.node_budget))

    @property
    def gate(self) -> float:
        """The individual gate, chi2.ppf(gate_p, 2) (9.2103 at 0.99)."""
        return chi2_gate(2, self.gate_p)

    @property
    def augment_gate(self) -> float:
        """The new-landmark gate, chi2.ppf(augment_p, 2) (13.8155 at 0.999)."""
        return chi2_gate(2, self.augment_p)


class GateOptions(TypedDict, total=False):
    """The shared keyword options of an associator without a joint test (``nn``)."""

    seed: int
    fov: FieldOfView | None
    gate_p: float
    augment_p: float
    widen_sigma: float


class JointGateOptions(GateOptions, total=False):
    """:class:`GateOptions`, the joint-compatibility probability and the JCBB node budget."""

    joint_p: float
    node_budget: int


def check_option_names(cls_name: str, given: set[str], known: frozenset[str]) -> None:
    """``TypeError`` for an option not in ``known`` (naming the new name of a renamed one)."""
    unknown = sorted(given - known)
    if unknown:
        hint = RENAMED_OPTIONS.get(unknown[0])
        extra = f" (renamed: use {hint})" if hint else ""
        raise TypeError(f"{cls_name}() got an unexpected keyword argument {unknown[0]!r}{extra}")


class GatedAssociator:
    """Base of the associators that share :class:`AssociationSettings` (``self.settings``).
    A subclass takes its own keyword options and passes the shared ones on with
    ``super().__init__(**options)``; ``name`` is the method name of :mod:`slam.association`."""

    name: ClassVar[str]
    #: False for an associator without a joint test: ``joint_p`` and ``node_budget`` are
    #: then not options
    takes_joint_p: ClassVar[bool] = True

    def __init__(self, **options: Unpack[JointGateOptions]) -> None:
        known = (JointGateOptions if self.takes_joint_p else GateOptions).__optional_keys__
        check_option_names(type(self).__name__, set(options), known)
        self.settings = AssociationSettings(**cast(dict[str, Any], options))
