"""One error root: every exception class vhfi defines derives from VhfiError, config problems and refused
runtime data are two separate branches, and the key errors carry their fields as attributes."""

from __future__ import annotations

import importlib
import inspect
import pathlib
import pickle
import pkgutil

import pytest

from vhfi.schema.errors import ConfigError, DecodeError, RejectedData, UnknownKeysError, VhfiError

PACKAGES = ("vhfi.schema", "vhfi.boards", "vhfi.dynamics", "vhfi.nodes")

# Classes another slice of issue 12 reparents; each entry must still be an offender (remove it once fixed).
PENDING: dict[str, str] = {}


def exception_classes() -> dict[str, type]:
    """Every exception class defined at the top of a module of the vhfi package (each module imported)."""
    found = {}
    for package in PACKAGES:
        pkg = importlib.import_module(package)
        for info in pkgutil.walk_packages(pkg.__path__, f"{package}."):
            if info.name.rsplit(".", 1)[-1] == "__main__":  # running it is the CLI
                continue
            module = importlib.import_module(info.name)
            for obj in vars(module).values():
                if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == module.__name__:
                    found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


@pytest.fixture(scope="module")
def classes() -> dict[str, type]:
    return exception_classes()


def test_every_exception_class_derives_from_the_one_root(classes):
    assert len(classes) >= 20, f"the module walk found too few exception classes: {sorted(classes)}"
    offenders = sorted(name for name, cls in classes.items() if not issubclass(cls, VhfiError))
    assert sorted(set(offenders) - set(PENDING)) == [], "not derived from VhfiError (schema/errors.py)"
    fixed = sorted(set(PENDING) - set(offenders))
    assert fixed == [], f"fixed now: remove them from PENDING: {fixed}"


def test_config_and_rejected_data_are_separate_branches(classes):
    assert not issubclass(RejectedData, ConfigError) and not issubclass(ConfigError, RejectedData)
    assert issubclass(DecodeError, RejectedData)
    both = [name for name, cls in classes.items() if issubclass(cls, ConfigError) and issubclass(cls, RejectedData)]
    assert both == []
    # Callers that catch ValueError keep working on both branches.
    assert issubclass(ConfigError, ValueError) and issubclass(RejectedData, ValueError)


def test_config_error_composes_its_message_from_its_fields():
    err = ConfigError(field="kp", value=-1.0, expected="a finite number > 0 [1/s^2]")
    assert (err.field, err.value, err.expected) == ("kp", -1.0, "a finite number > 0 [1/s^2]")
    assert str(err) == "kp: got -1.0, expected a finite number > 0 [1/s^2]"
    assert ConfigError("as written").field is None and str(ConfigError("as written")) == "as written"


def test_run_config_errors_name_the_field_and_the_value():
    from vhfi.dynamics.run_config import RunConfig

    with pytest.raises(ConfigError) as info:
        RunConfig(kp=-5.0)
    assert (info.value.field, info.value.value) == ("kp", -5.0) and "> 0" in info.value.expected
    with pytest.raises(ConfigError) as info:
        RunConfig(mode="fast")
    assert (info.value.field, info.value.value) == ("mode", "fast") and "interp" in info.value.expected
    with pytest.raises(UnknownKeysError) as info:
        RunConfig.from_table({"kpp": 1.0, "zz": 2}, 2.0)
    assert info.value.unknown == ("kpp", "zz") and "kp" in info.value.valid and info.value.where == "[run]"


def test_decode_error_carries_its_reason_and_field():
    from vhfi.schema.codec import decode

    with pytest.raises(DecodeError) as info:
        decode(b"\xc1 not msgpack")
    assert isinstance(info.value, RejectedData) and info.value.reason == "malformed"


def test_fleet_run_error_carries_where_and_problem(tmp_path):
    from vhfi.nodes.fleet.launcher import FleetRunError, fleet_up

    path = pathlib.Path(__file__).resolve().parents[1] / "deploy" / "bolt-three-hosts.toml"
    with pytest.raises(FleetRunError) as info:
        fleet_up(str(path), host="nowhere", run_dir=str(tmp_path / "run"), quiet=True)
    err = info.value
    assert err.where.endswith("bolt-three-hosts.toml") and err.problem.startswith("--host 'nowhere'")
    assert str(err) == f"{err.where}: {err.problem}"
    assert not (tmp_path / "run").exists()  # the preflight fails before anything is made


@pytest.mark.parametrize("err", [
    ConfigError(field="kp", value=-1.0, expected="> 0"),
    UnknownKeysError("[run]", ["kpp"], ["kp", "mode"]),
    DecodeError("bad shape", reason="shape", field="A"),
    RejectedData("non-finite A", reason="non_finite"),
])  # fmt: skip
def test_errors_pickle_with_their_fields(err):
    """Sweeps run in worker processes: an error must cross back with its fields."""
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is type(err) and str(back) == str(err) and vars(back) == vars(err)
