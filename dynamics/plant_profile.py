"""What the plant models beyond rigid bodies, by profile: a record without MuJoCo, so that a RunConfig (and
every process that only reads one) never imports it."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.parameters import ActuatorParams, FrictionParams, TransmissionParams

if TYPE_CHECKING:
    from vhfi.dynamics.robot_file import RobotFile

PROFILES = ("hardware", "nominal")


@dataclasses.dataclass(frozen=True)
class PlantProfile:
    """What the plant models beyond rigid bodies."""

    name: str = "hardware"
    actuator: ActuatorParams = ActuatorParams()
    transmission: TransmissionParams = TransmissionParams()
    friction: FrictionParams = FrictionParams()

    @classmethod
    def for_robot(cls, robot: "RobotFile", name: str = "hardware") -> "PlantProfile":
        """The profile with a robot file's actuator, transmission and friction (one value per robot)."""
        def group(params_cls, key: str):
            return params_cls(**{f.name: _typed(f, robot.uniform(key, f.name)) for f in dataclasses.fields(params_cls)})

        return cls(name, group(ActuatorParams, "actuator"), group(TransmissionParams, "transmission"),
                   group(FrictionParams, "friction"))  # fmt: skip

    def __post_init__(self) -> None:
        if self.name not in PROFILES:
            raise ConfigError(f"unknown plant profile {self.name!r}; valid profiles: {', '.join(PROFILES)}")

    @property
    def has_rotors(self) -> bool:
        return self.name == "hardware"

    @property
    def quantized_encoders(self) -> bool:
        return self.name == "hardware"


def _typed(field: dataclasses.Field, value: float):
    """A robot file's number as the field's type (encoder counts are integers)."""
    return int(value) if field.type in (int, "int") else value
