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
    from vhfi.boards import stage, tick
    from vhfi.boards.jit_cache import BOARDS_FOLDER, sources_digest
    from vhfi.dynamics.inprocess import fused
    from vhfi.dynamics.plant import DYNAMICS_FOLDER
    from vhfi.dynamics import imu
    from vhfi.nodes.dataplane import atomics, imu_loop, loops, mailbox

    dataplane = pathlib.Path(loops.__file__).resolve().parent
    inprocess = pathlib.Path(fused.__file__).resolve().parent
    folders = {tick: (BOARDS_FOLDER,), stage: (BOARDS_FOLDER,), loops: (BOARDS_FOLDER, DYNAMICS_FOLDER, dataplane),
               mailbox: (BOARDS_FOLDER, dataplane), atomics: (dataplane,),
               fused: (BOARDS_FOLDER, DYNAMICS_FOLDER, inprocess), imu: (BOARDS_FOLDER, DYNAMICS_FOLDER),
               imu_loop: (BOARDS_FOLDER, DYNAMICS_FOLDER, dataplane)}  # fmt: skip

    for module, names in ((tick, ("board_tick", "boards_tick")), (stage, ("stage_law", "stage_arm", "law_pending")),
                          (loops, ("board_run", "_plant_run", "wait_for_tick")), (fused, ("_run_segment",)),
                          (imu, ("imu_measure",)), (imu_loop, ("imu_run", "_samples_at", "_measure", "_sends_at")),
                          (mailbox, ("take_laws", "take_arms", "put_sample", "log_swap", "monotonic_ns")),
                          (atomics, ("publish", "wait_at_least", "sleep_until_at_least"))):  # fmt: skip
        for name in names:
            dispatcher = getattr(module, name)
            assert dispatcher._cache.__class__.__name__ == "FunctionCache", f"{module.__name__}.{name} is not cached"
            stamp = pathlib.Path(dispatcher._cache.cache_path) / f"{module.__name__}.{name}.sources"
            assert stamp.read_text() == sources_digest(folders[module]), f"{module.__name__}.{name} is not guarded"


WARM_START = """
import json, pathlib, sys
import numpy as np
from vhfi.boards.bank import BoardBank
from vhfi.boards.config import FirmwareConfig
from vhfi.boards import stage, tick
from vhfi.dynamics.inprocess import fused
from vhfi.dynamics.plant import Plant
from vhfi.nodes.dataplane import loops, mailbox
from vhfi.nodes.dataplane.layout import PlantShm, link_fields, plant_fields, ring_link
from vhfi.nodes.dataplane.shm import ShmRegion

folder = pathlib.Path(sys.argv[1])
bank = BoardBank(FirmwareConfig(joint_index=((0, 3), (1, 2), (4, 5))))
bank.request_arm(0)
bank.install_law(0, np.zeros((2, 12)), np.zeros(2), apply_tick=0, seq=0)
bank.tick(0, np.zeros(6), np.zeros(6))
mb = mailbox.Mailbox(12)
mailbox.take_laws(0, 0, False, mb.memory, bank.mem)
mailbox.take_arms(0, 0, mb.memory, bank.mem)
timespec = np.zeros(2, dtype=np.int64)
mailbox.put_sample(mb.memory, True, 0, 0, 0, -1, np.zeros(4), np.zeros(2), timespec, 1)
mailbox.log_swap(mb.memory, 0, 0, 0, timespec)
plant = ShmRegion(folder / "plant", plant_fields(6, 3), owner=True)
links = [ShmRegion(folder / f"link{b}", link_fields(6, 3, 1), owner=True) for b in range(3)]
loops.board_run(0, -1, False, 20, loops.new_run_state(40), plant=PlantShm.of(plant), fw=bank.mem,
                inl=ring_link(links[2]), outl=ring_link(links[0]), mb=mb.memory)
# The plant's loop and the in-process segment loop call mj_step by symbol, which is what lets them be cached.
handles = fused.PlantHandles.of(Plant())
loops.plant_loop()(0, 0, handles, PlantShm.of(plant), np.ones(3, dtype=np.int64))
fused.FusedLoop(Plant(), bank).run(0, 1)
called = {"tick": (tick, ["boards_tick"]), "stage": (stage, ["stage_law", "stage_arm"]),
          "mailbox": (mailbox, ["take_laws", "take_arms", "put_sample", "log_swap"]),
          "loops": (loops, ["board_run", "_plant_run"]), "fused": (fused, ["_run_segment"])}
print(json.dumps({f"{m}.{n}": [sum(getattr(mod, n).stats.cache_hits.values()),
                                sum(getattr(mod, n).stats.cache_misses.values())]
                  for m, (mod, names) in called.items() for n in names}))
for r in (plant, *links):
    r.close()
"""


def test_a_second_process_loads_the_named_tuple_loops_from_the_cache(tmp_path):
    """The loops take NamedTuples (FirmwareMemory, RingLink, MailboxMemory, PlantShm) and a record: numba must
    cache them by type, so that the board processes of a fleet start without compiling."""
    import json

    script = tmp_path / "warm.py"
    script.write_text(WARM_START)

    def start() -> dict:
        out = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout.strip().splitlines()[-1])

    start()  # compiles what the cache lacks
    second = start()
    assert {name: misses for name, (hits, misses) in second.items() if misses or not hits} == {}, second
