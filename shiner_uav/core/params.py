"""Parameters of the shiner rule, eq. (2)-(4) of the paper."""

from __future__ import annotations

import msgspec

from shiner_uav.config import require_non_negative, require_positive


class RuleParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The rule's constants, in metres and steps (one step lasts the caller's dt).

    c1            speed gain (1/step): sigma_m = c1 * (c2_m + brightness), eq. (3)
    c2_m          speed offset (m): sigma at zero brightness is c1 * c2_m
    radius_m      neighbourhood radius r (m), inclusive
    weight        social weight w >= 0, eq. (4)
    spacing_m     hammer distance s (m): neighbours closer than this repel
    environment   False: sigma is the constant sigma_const_m instead of eq. (3)
    social        False: w is taken as 0, the heading is angle(Z)
    sigma_const_m sigma (m) used when environment is off
    """

    c1: float
    c2_m: float
    radius_m: float
    weight: float
    spacing_m: float
    environment: bool = True
    social: bool = True
    sigma_const_m: float = 0.05

    def __post_init__(self) -> None:
        require_positive(self, "c1")
        require_non_negative(self, "c2_m", "radius_m", "weight", "spacing_m", "sigma_const_m")

    @property
    def effective_weight(self) -> float:
        """w as the rule uses it: 0 when the social factor is off."""
        return self.weight if self.social else 0.0

    def with_factors(self, factors: str) -> RuleParams:
        """A copy with the factors switched: "both", "env" or "social"."""
        if factors not in ("both", "env", "social"):
            raise ValueError(f"factors must be both, env or social, got {factors!r}")
        return msgspec.structs.replace(
            self, environment=factors in ("both", "env"), social=factors in ("both", "social")
        )
