"""Numba's disk cache never serves machine code compiled from sources that have since changed."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import textwrap

USER = """
import pathlib
import numba
from vhfi.boards.jit_cache import flush_stale_caches
from dep import GAIN

@numba.njit(cache=True)
def law(x):
    return GAIN * x

{guard}
print(law(1.0))
"""


def run_user(folder) -> str:
    out = subprocess.run([sys.executable, str(folder / "user.py")], capture_output=True, text=True, cwd=folder,
                         env={"PYTHONPATH": str(folder), "PATH": "/usr/bin:/bin"})  # fmt: skip
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def write_package(folder, guard: bool) -> None:
    line = "flush_stale_caches(globals(), (pathlib.Path(__file__).resolve().parent,))" if guard else ""
    (folder / "user.py").write_text(textwrap.dedent(USER.format(guard=line)))
    (folder / "dep.py").write_text("GAIN = 2.0\n")


def test_an_edit_to_a_compiled_in_module_is_seen_through_the_cache(tmp_path):
    write_package(tmp_path, guard=True)
    assert run_user(tmp_path) == "2.0"
    assert list((tmp_path / "__pycache__").glob("user.law-*.nbi")), "the function was not cached"
    assert run_user(tmp_path) == "2.0"  # from the cache
    (tmp_path / "dep.py").write_text("GAIN = 3.0\n")  # user.py itself is unchanged
    assert run_user(tmp_path) == "3.0"


def test_without_the_guard_numba_serves_the_stale_constant(tmp_path):
    """The hazard the guard exists for: numba keys its cache on the function's own file only."""
    write_package(tmp_path, guard=False)
    assert run_user(tmp_path) == "2.0"
    (tmp_path / "dep.py").write_text("GAIN = 3.0\n")
    assert run_user(tmp_path) == "2.0"


def test_the_board_loops_are_cached_and_guarded():
    """The 40 kHz loops load from disk (a warm fleet starts in seconds) and each has a sources stamp."""
    from vhfi.boards import tick
    from vhfi.boards.jit_cache import BOARDS_FOLDER, sources_digest
    from vhfi.nodes.dataplane import atomics, loops, mailbox

    dataplane = pathlib.Path(loops.__file__).resolve().parent
    folders = {tick: (BOARDS_FOLDER,), loops: (BOARDS_FOLDER, dataplane), mailbox: (BOARDS_FOLDER, dataplane),
               atomics: (dataplane,)}  # fmt: skip

    for module, names in ((tick, ("board_tick", "boards_tick")), (loops, ("board_run",)),
                          (mailbox, ("take_laws", "take_arms", "put_sample", "log_swap", "monotonic_ns")),
                          (atomics, ("publish", "wait_at_least", "sleep_until_at_least"))):  # fmt: skip
        for name in names:
            dispatcher = getattr(module, name)
            assert dispatcher._cache.__class__.__name__ == "FunctionCache", f"{module.__name__}.{name} is not cached"
            stamp = pathlib.Path(dispatcher._cache.cache_path) / f"{module.__name__}.{name}.sources"
            assert stamp.read_text() == sources_digest(folders[module]), f"{module.__name__}.{name} is not guarded"
