"""A minimal launcher for the orphan test: supervise a fleet file's fake nodes until told to stop."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from vhfi.nodes.fleet.spec import NodeSpec, load_fleet
from vhfi.nodes.fleet.supervisor import Supervisor

FAKE_NODE = Path(__file__).with_name("fake_node.py")


def command_for(node: NodeSpec) -> list[str]:
    return [sys.executable, str(FAKE_NODE), str(node.args.get("fake", "ready"))]


def main(fleet_path: str, run_dir: str) -> int:
    with Supervisor(load_fleet(fleet_path), command_for, Path(run_dir)) as sup:
        restore = sup.install_signal_handlers()
        try:
            sup.start()
            while not sup.stop_requested:
                for ev in sup.poll():
                    print(ev.message, flush=True)
                time.sleep(0.05)
            sup.poll()  # performs the requested stop
        finally:
            restore()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
