"""How a RunConfig field is declared as a run option: its help, unit and flag, and how a fleet file's [run]
table or a CLI string becomes its value. RunConfig is the single source; the CLI's flags (nodes/cli/run_flags.py)
and the [run] parser (RunConfig.from_table) are generated from its fields, never listed again by hand."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from vhfi.dynamics.errors import ConfigError, UnknownKeysError
from vhfi.dynamics.attitude_reference import AttitudeReference
from vhfi.dynamics.disturbance import PushParams
from vhfi.dynamics.imu import ImuRunParams
from vhfi.dynamics.mpc_params import MpcParams
from vhfi.dynamics.parameters import SafetyParams
from vhfi.dynamics.robot import BoardMap

OPTION = "vhfi.option"  # the dataclasses.field metadata key


@dataclasses.dataclass(frozen=True)
class OptionSpec:
    """What the CLI and the fleet file need to know about one RunConfig field."""

    help: str
    unit: str | None = None  # e.g. "1/s^2", "ticks of 25 us"; shown in --help as "[unit]"
    flag: str | None = None  # None: "--" + the field name with dashes
    parse: Callable[[Any], Any] | None = None  # a nested field's value from a [run] value or a CLI string
    cli_type: Callable[[str], Any] | None = None  # a scalar's CLI string to its value (None: the default's type)
    show: Callable[[Any], str] = str  # the default as --help shows it (and as a CLI string)
    default_text: str | None = None  # --help's words for a default that is derived (e.g. settle_s)
    run_key: bool = True  # False: the fleet file sets it elsewhere (duration_s: [fleet] duration_s)


def option(default: Any, help: str, **spec: Any) -> Any:
    """A RunConfig field that is also a CLI flag and a [run] key (see OptionSpec for the keywords)."""
    return dataclasses.field(default=default, metadata={OPTION: OptionSpec(help, **spec)})


class RunOption(NamedTuple):
    name: str  # the field, and its [run] key
    default: Any
    spec: OptionSpec

    @property
    def flag(self) -> str:
        return self.spec.flag or "--" + self.name.replace("_", "-")

    def from_table(self, value: Any) -> Any:
        """A [run] value as the field's value: nested fields parsed, scalars as given (RunConfig checks them)."""
        return self.spec.parse(value) if self.spec.parse is not None else value

    def from_cli(self, text: str) -> Any:
        """A flag's string as the field's value."""
        if self.spec.parse is not None:
            return self.spec.parse(text)
        return self.cli_type(text)

    @property
    def cli_type(self) -> Callable[[str], Any]:
        """What turns the flag's string into a scalar's value (a bool's default type would read 'false' as True)."""
        if self.spec.cli_type is not None:
            return self.spec.cli_type
        if isinstance(self.default, bool):
            return parse_bool
        return type(self.default) if self.default is not None else str

    def help_text(self, default: Any = None) -> str:
        """--help's line; default: a command's own default, shown instead of the field's."""
        unit = f" [{self.spec.unit}]" if self.spec.unit else ""
        if default is None:
            default = self.spec.default_text or (self.spec.show(self.default) if self.default is not None else "none")
        return f"{self.spec.help}{unit} (default: {default})"


def run_options(cls) -> tuple[RunOption, ...]:
    """Every field of cls, each declared with option(); a field without one is an error."""
    out = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(OPTION)
        if spec is None:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with run_options.option()")
        out.append(RunOption(f.name, f.default, spec))
    return tuple(out)


def kwargs_from_table(cls, table: Mapping[str, Any], where: str = "[run]") -> dict[str, Any]:
    """A fleet file's [run] table as keyword arguments of cls; an unknown key names every valid one."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where} must be a table of run options, got {type(table).__name__}",
                          field=where, value=table, expected="a table")  # fmt: skip
    options = {o.name: o for o in run_options(cls) if o.spec.run_key}
    unknown = set(table) - set(options)
    if unknown:
        raise UnknownKeysError(where, unknown, options)
    return {k: options[k].from_table(v) for k, v in table.items()}


# Values of the nested fields, from a [run] sub-table or a CLI string.


def safety_from(value: Mapping | str) -> SafetyParams:
    """[run.safety] = {law_timeout_s = 0.02}, or the flag's 'law_timeout_s=0.02,safe_mode=zero'."""
    return _params_from(SafetyParams, value, "safety", "law_timeout_s=0.02")


def mpc_from(value: Mapping | str) -> MpcParams:
    """[run.mpc] = {horizon_nodes = 20, frame_weight = 1e3}, or the flag's 'horizon_nodes=20,frame_weight=1e3'."""
    return _params_from(MpcParams, value, "mpc", "horizon_nodes=20")


def push_from(value: Mapping | str) -> PushParams:
    """[run.push] = {fz_n = 20.0, start_s = 1.0}, or the flag's 'fz_n=20,start_s=1,duration_s=0.01'."""
    return _params_from(PushParams, value, "push", "fz_n=20,start_s=1,duration_s=0.01")


def imu_from(value: Mapping | str) -> ImuRunParams:
    """[run.imu] = {seed = 3}, or the flag's 'seed=3,dropout_start_s=1,dropout_s=0.05'."""
    return _params_from(ImuRunParams, value, "imu", "seed=3,dropout_start_s=1,dropout_s=0.05")


def attitude_from(value: Mapping | str) -> AttitudeReference:
    """[run.attitude] = {axis = "pitch"}, or the flag's 'axis=pitch,amplitude_rad=0.17,frequency_hz=0.5'."""
    return _params_from(AttitudeReference, value, "attitude", "axis=pitch,amplitude_rad=0.17,frequency_hz=0.5")


def show_changed(params) -> str:
    """Only what differs from the defaults (a CLI string that gives the same parameters)."""
    default = type(params)()
    return ",".join(f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in dataclasses.asdict(params).items()
                    if v != getattr(default, k))  # fmt: skip



def _params_from(cls, value: Mapping | str, name: str, example: str):
    """A dataclass of parameters from a [run.<name>] table or a --<name> flag's 'k=v,k2=v2' items."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    flag, table_name = f"--{name}", f"[run.{name}]"
    if isinstance(value, str):
        table = {}
        for key, text in _key_values(value, flag, example):
            if key not in fields:
                raise UnknownKeysError(flag, [key], fields)
            default = fields[key].default
            if isinstance(default, str):
                table[key] = text
            elif isinstance(default, bool):
                table[key] = _bool(key, text)
            elif isinstance(default, int):
                table[key] = _int(key, text)
            else:
                table[key] = _number(key, text)
        value = table
    if not isinstance(value, Mapping):
        raise ConfigError(f"{table_name} must be a table with keys {', '.join(fields)}, got {type(value).__name__}",
                          field=table_name, value=value, expected=f"a table with keys {', '.join(fields)}")  # fmt: skip
    unknown = set(value) - set(fields)
    if unknown:
        raise UnknownKeysError(table_name, unknown, fields)
    return cls(**value)


IMU_SAFETY = ("imu_stale_s", "imu_stale_action")  # shown only when changed: they matter to a floating robot only


def show_safety(safety: SafetyParams) -> str:
    default = SafetyParams()
    return ",".join(f"{k}={v}" for k, v in dataclasses.asdict(safety).items()
                    if v is not None and (k not in IMU_SAFETY or v != getattr(default, k)))  # fmt: skip


def board_map_from(value: str | list) -> BoardMap:
    """'FL_HAA,FR_HAA;FL_HFE,FL_KFE;FR_HFE,FR_KFE' (board 0 first), or in a fleet file a list of joint lists.

    Its names are checked against the run's robot by RunConfig (a map alone does not know the robot)."""
    if isinstance(value, str):
        boards = tuple(tuple(n.strip() for n in part.split(",") if n.strip()) for part in value.split(";"))
    elif isinstance(value, (list, tuple)) and all(isinstance(b, (list, tuple)) for b in value):
        boards = tuple(tuple(str(n) for n in b) for b in value)
    else:
        boards = None
    if boards is not None:
        return BoardMap(boards, joints=tuple(dict.fromkeys(n for b in boards for n in b)))
    raise ConfigError(field="board_map", value=value,
                      expected="'J,J;J,J;J,J' (joints per board, board 0 first) or a list of joint lists")  # fmt: skip


def show_board_map(board_map: BoardMap) -> str:
    return ";".join(",".join(b) for b in board_map.boards)


ParamValue = bool | int | float | str
ControllerParams = tuple[tuple[str, ParamValue], ...]  # sorted by name: hashable, so RunConfig stays comparable


def controller_params_from(value: Mapping | str) -> ControllerParams:
    """[run.controller_params] = {gain = 2.0, label = "a"}, or the flag's 'gain=2.0,label=a'.

    From the flag, a value reads as a bool (true, false), an int, a float, or else as the text itself.
    """
    if isinstance(value, str):
        value = {key: _scalar(text) for key, text in _key_values(value, "--controller-param", "gain=2.0")}
    if not isinstance(value, Mapping):
        raise ConfigError(f"[run.controller_params] must be a table of name = value, got {type(value).__name__}",
                          field="[run.controller_params]", value=value, expected="a table")  # fmt: skip
    for key, item in value.items():
        if not isinstance(key, str) or not isinstance(item, (bool, int, float, str)):
            raise ConfigError(f"[run.controller_params] {key!r} = {item!r}: a parameter is a bool, number or string",
                              field="[run.controller_params]", value=item, expected="a bool, number or string")  # fmt: skip
    return tuple(sorted(value.items()))


def show_controller_params(params: ControllerParams) -> str:
    return ",".join(f"{k}={v}" for k, v in params)


def _scalar(text: str) -> ParamValue:
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _key_values(text: str, flag: str, example: str) -> list[tuple[str, str]]:
    """A flag's 'k=v,k2=v2' as (key, text) pairs; an item without '=' or a key is a ConfigError naming flag."""
    pairs = []
    for item in (p.strip() for p in text.split(",") if p.strip()):
        key, sep, value = (part.strip() for part in item.partition("="))
        if not sep or not key:
            raise ConfigError(field=flag, value=item, expected=f"KEY=VALUE items, e.g. {example}")
        pairs.append((key, value))
    return pairs


def parse_bool(text: str) -> bool:
    """A flag's or an axis's 'true' or 'false' (bool("false") is True, so never the type itself); ValueError else."""
    if text not in ("true", "false"):
        raise ValueError(f"expected true or false, got {text!r}")
    return text == "true"


parse_bool.__name__ = "true/false"  # how argparse and the map's errors name the values expected


def _bool(key: str, text: str) -> bool:
    try:
        return parse_bool(text)
    except ValueError:
        raise ConfigError(field=key, value=text, expected="true or false") from None


def _int(key: str, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ConfigError(field=key, value=text, expected="an integer") from None


def _number(key: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(field=key, value=text, expected="a number") from None
