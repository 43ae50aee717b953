"""The core imports neither matplotlib, Zenoh nor torch; neither does `vhfi --help`.

Each check runs in a fresh interpreter under `python -X importtime`, so a failure names the chain of
imports that pulled the heavy package in (core module first).
"""

from __future__ import annotations

import subprocess
import sys
import typing

import pytest

FORBIDDEN = ("matplotlib", "zenoh", "torch")
MARK = "loaded-heavy:"  # the probe's verdict line, apart from whatever the script prints
CORE = (
    "vhfi.schema",
    "vhfi.boards",
    "vhfi.boards.config",
    "vhfi.boards.state",
    "vhfi.boards.bank",
    "vhfi.boards.tick",
    "vhfi.dynamics.robot",
    "vhfi.dynamics.parameters",
    "vhfi.dynamics.plant_model",
    "vhfi.dynamics.plant",
    "vhfi.dynamics.reference",
    "vhfi.dynamics.linearizer",
    "vhfi.dynamics.metrics",
    "vhfi.dynamics.run_config",
    "vhfi.dynamics.controllers.inverse_dynamics",
    "vhfi.dynamics.inprocess.executor",
)
HELP = "from vhfi.nodes.cli.main import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"


class Imported(typing.NamedTuple):
    depth: int  # 0: imported by the script itself
    name: str


def _import_log(stderr: str) -> list[Imported]:
    """`-X importtime` lines, in the order imports finished: a module comes after everything it imported."""
    out = []
    for line in stderr.splitlines():
        if not line.startswith("import time:") or "imported package" in line:
            continue
        field = line.split("|", 2)[2]
        indent = len(field) - len(field.lstrip(" "))
        out.append(Imported((indent - 1) // 2, field.strip()))
    return out


def _chain(log: list[Imported], i: int) -> list[str]:
    """The modules whose import led to log[i], outermost first."""
    names, depth = [log[i].name], log[i].depth
    for entry in log[i + 1:]:
        if entry.depth < depth:
            names.append(entry.name)
            depth = entry.depth
            if depth == 0:
                break
    return names[::-1]


def _heavy_imports(script: str) -> list[str]:
    """One line per forbidden package the script loads: the chain that loaded it."""
    probe = f"{script}\nimport sys\nprint({MARK!r}, *(m for m in {FORBIDDEN!r} if m in sys.modules))\n"
    done = subprocess.run([sys.executable, "-X", "importtime", "-c", probe], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"the import failed:\n{done.stderr[-3000:]}"
    loaded = [line for line in done.stdout.splitlines() if line.startswith(MARK)][-1].split()[1:]
    log = _import_log(done.stderr)
    chains = []
    for package in loaded:
        first = next((i for i, e in enumerate(log) if e.name == package), None)
        chains.append(f"{package}: " + (" -> ".join(_chain(log, first)) if first is not None else "(chain not logged)"))
    return chains


def test_importing_the_core_loads_no_matplotlib_zenoh_or_torch():
    chains = _heavy_imports("\n".join(f"import {m}" for m in CORE))
    assert not chains, "the core pulls in heavy packages:\n  " + "\n  ".join(chains)


def test_vhfi_help_loads_no_matplotlib_zenoh_or_torch():
    chains = _heavy_imports(HELP)
    assert not chains, "`vhfi --help` pulls in heavy packages:\n  " + "\n  ".join(chains)


@pytest.mark.parametrize("stderr, expected", [
    ("import time: self [us] | cumulative | imported package\n"
     "import time:        10 |         10 |     torch._C\n"
     "import time:        20 |         30 |   torch\n"
     "import time:         5 |         35 | vhfi.dynamics.policy\n",
     ["vhfi.dynamics.policy", "torch", "torch._C"]),
])  # fmt: skip
def test_chain_reads_importtime_nesting(stderr, expected):
    log = _import_log(stderr)
    assert _chain(log, 0) == expected
