"""What the plant models beyond rigid bodies, by profile: a record without MuJoCo, so that a RunConfig (and
every process that only reads one) never imports it."""

from __future__ import annotations

import dataclasses

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.parameters import ActuatorParams, FrictionParams, TransmissionParams

PROFILES = ("hardware", "nominal")


@dataclasses.dataclass(frozen=True)
class PlantProfile:
    """What the plant models beyond rigid bodies."""

    name: str = "hardware"
    actuator: ActuatorParams = ActuatorParams()
    transmission: TransmissionParams = TransmissionParams()
    friction: FrictionParams = FrictionParams()

    def __post_init__(self) -> None:
        if self.name not in PROFILES:
            raise ConfigError(f"unknown plant profile {self.name!r}; valid profiles: {', '.join(PROFILES)}")

    @property
    def has_rotors(self) -> bool:
        return self.name == "hardware"

    @property
    def quantized_encoders(self) -> bool:
        return self.name == "hardware"
