"""The `vhfi` command: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import importlib
import sys

from vhfi.schema.errors import VhfiError


class _FilledOnUse(argparse.ArgumentParser):
    """An experiment command's parser, whose flags are added when that command is parsed: they are generated
    from RunConfig, and importing it loads MuJoCo, which `vhfi --help` must not."""

    def __init__(self, *args, fill=None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._fill = fill

    def parse_known_args(self, args=None, namespace=None):
        if self._fill is not None:
            fill, self._fill = self._fill, None
            fill(self)
        return super().parse_known_args(args, namespace)


# The ID experiments run the inverse-dynamics controller: a controller or policy flag there would run
# another one under the ID experiment's name.
# A floating robot's options: `experiment run` has them (controller stand); the foot experiments do not.
STAND_ONLY = ("attitude", "imu")
ID_FIXED = ("controller", "controller_params", "policy_path", "mpc", *STAND_ONLY)
# `experiment mpc` names its controllers itself and sweeps the rate; Kp is its ID comparison's (--id-kp).
MPC_FIXED = ("controller", "controller_params", "policy_path", "controller_rate_hz", "kp", *STAND_ONLY)


def _experiment_options(*extra: tuple[tuple, dict], **run_flags):
    """The fill of an experiment parser: the generated run flags, --workers, --json, then the command's own."""

    def fill(p: argparse.ArgumentParser) -> None:
        from vhfi.nodes.cli.run_flags import add_run_flags

        add_run_flags(p, **run_flags)  # one flag per RunConfig field (run_flags.py)
        p.add_argument("--workers", type=int, default=None, help="parallel runs (default: up to 2 cores)")
        p.add_argument("--json", default=None, help="write machine-readable results here")
        for args, kwargs in extra:
            p.add_argument(*args, **kwargs)

    return fill


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vhfi", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_FilledOnUse)

    exp = sub.add_parser("experiment", help="run the paper's experiments in-process")
    exp_sub = exp.add_subparsers(dest="experiment", required=True, parser_class=_FilledOnUse)
    exp_sub.add_parser("id", help="inverse-dynamics circle tracking, Kp sweep (paper Fig. 2, 3)",
                       fill=_experiment_options((("--out",), {"default": "out/experiment-id",
                                                              "help": "folder for the figures"}),
                                                (("--fig3-kp",), {"type": float, "default": 500.0,
                                                                  "help": "Kp of the velocity-error figure"}),
                                                exclude=ID_FIXED))  # fmt: skip
    exp_sub.add_parser("rl", help="learned torque policy, zoh against interp (paper Fig. 4)",
                       fill=_experiment_options((("--out",), {"default": "out/experiment-rl",
                                                              "help": "folder for the figures"}),
                                                exclude=("controller", "controller_params", "mpc", *STAND_ONLY),
                                                required=("policy_path",),
                                                defaults={"controller_rate_hz": 200.0}))  # the paper's policy rate  # fmt: skip
    exp_sub.add_parser("mpc", help="MPC at several rates, zoh / riccati / interp, beside ID and RL",
                       fill=_experiment_options((("--out",), {"default": "out/experiment-mpc",
                                                              "help": "folder for the figure"}),
                                                (("--rate",), {"default": "25,50,100,200,500",
                                                               "help": "comma-separated MPC rates [Hz]"}),
                                                (("--id-kp",), {"type": float, "default": 1000.0,
                                                                "help": "ID at this Kp [1/s^2] at every rate, zoh and "
                                                                        "interp, for comparison (0: none)"}),
                                                (("--rl-policy",), {"default": "policies/circle",
                                                                    "help": "RL with this policy at 200 Hz, zoh and "
                                                                            "interp, for comparison ('': none)"}),
                                                exclude=MPC_FIXED,
                                                defaults={"mode": "zoh,riccati,interp", "duration_s": 5.0}))  # fmt: skip
    exp_sub.add_parser("map", help="stability boundary: the largest Kp that tracks, over a grid of settings",
                       fill=_experiment_options((("--axis",), {"action": "append", "default": [],
                                                               "help": "NAME=V1,V2,...: a run option or plant "
                                                                       "parameter to sweep (repeatable)"}),
                                                (("--out",), {"default": "out/experiment-map",
                                                              "help": "folder for the figure"}),
                                                (("--cluster",), {"default": None,
                                                                  "help": "run on Dask: tcp://SCHEDULER:8786, or "
                                                                          "local:N for a LocalCluster of N workers "
                                                                          "(default: this machine's process pool)"}),
                                                defaults={"duration_s": 2.0}))  # fmt: skip
    sub.add_parser("analyze", help="the stability boundary predicted by the closed loop's linear model",
                   fill=_experiment_options((("--axis",), {"action": "append", "default": [],
                                                           "help": "NAME=V1,V2,...: as `experiment map`'s "
                                                                   "(repeatable)"}),
                                            (("--compare",), {"default": None,
                                                              "help": "a map's --json on the same grid: predicted "
                                                                      "against simulated boundaries"}),
                                            (("--out",), {"default": "out/analyze", "help": "folder for the figure"}),
                                            defaults={"duration_s": 2.0}))  # fmt: skip
    exp_sub.add_parser("run", help="any controller (id, rl, or 'package.module:Class'): Kp and mode sweep",
                       fill=_experiment_options())
    exp_sub.add_parser("stand", help="a floating robot standing: base attitude per mode, Kp and rate, and a push",
                       fill=_experiment_options((("--rate",), {"default": "200,500",
                                                               "help": "comma-separated controller rates [Hz]"}),
                                                (("--push",), {"dest": "push_test",
                                                               "default": "fy_n=40,start_s=1,duration_s=0.02",
                                                               "help": "the push experiment's push on the base, as "
                                                                       "[run.push] items, held level at --push-kp and "
                                                                       "--push-rate ('none': no push runs)"}),
                                                (("--push-kp",), {"type": float, "default": 500.0,
                                                                  "help": "the push experiment's Kp [1/s^2]"}),
                                                (("--push-rate",), {"type": float, "default": 500.0,
                                                                    "help": "the push experiment's controller rate "
                                                                            "[Hz]"}),
                                                (("--out",), {"default": "out/experiment-stand",
                                                              "help": "folder for the figures"}),
                                                exclude=("controller", "controller_params", "policy_path", "mpc",
                                                         "controller_rate_hz", "push"),
                                                defaults={"robot": "solo12-ground", "kp": "100,500,2000",
                                                          "mode": "zoh,interp,interp-no-imu,diag",
                                                          "duration_s": 2.0}))  # fmt: skip
    exp_sub.add_parser("sensitivity", help="sweep the estimated plant/firmware parameters",
                       fill=_experiment_options(exclude=ID_FIXED, defaults={"kp": "500,2000", "duration_s": 2.0}))

    sub.add_parser("render", help="runs drawn offscreen, one panel per mode, side by side, to a GIF",
                   fill=_experiment_options((("--out",), {"default": "out/render/zoh_vs_interp.gif",
                                                          "help": "the GIF to write"}),
                                            (("--slowdown",), {"type": float, "default": 20.0,
                                                               "help": "times slower than real time"}),
                                            (("--fps",), {"type": float, "default": 25.0, "help": "frames per second"}),
                                            (("--size",), {"type": int, "default": 360, "help": "panel size [px]"}),
                                            exclude=ID_FIXED,
                                            defaults={"kp": "1000", "duration_s": 0.2}))  # fmt: skip
    fleet = sub.add_parser("fleet", help="run the system as one OS process per part")
    fleet_sub = fleet.add_subparsers(dest="fleet_command", required=True)
    up = fleet_sub.add_parser("up", help="start a fleet file's nodes, run, stop in order")
    up.add_argument("fleet_file", help="e.g. deploy/bolt-id.toml")
    up.add_argument("--clock", choices=("lockstep", "realtime"), default=None, help="override the fleet file's clock")
    up.add_argument("--duration", type=float, default=None, help="simulated seconds (override)")
    up.add_argument("--run-dir", default=None, help="logs, status and results (default out/fleet/<name>)")
    up.add_argument("--host", default=None, help="start only this host label's nodes")
    up.add_argument("--json", default=None)
    up.add_argument("--record", default=None, help="also run a monitor node recording to this .mcap file")
    up.add_argument("--certs", default=None, help="folder of `vhfi deploy certs` (default: VHFI_CERTS, [fleet] certs)")
    status = fleet_sub.add_parser("status", help="show a fleet's nodes: state, pid, restarts, log")
    status.add_argument("run_dir", nargs="?", default=None, help="default: the newest under out/fleet/")
    status.add_argument("--json", default=None)

    train = sub.add_parser("train", help="train a controller")
    train_sub = train.add_subparsers(dest="train_kind", required=True)
    rl = train_sub.add_parser("rl", help="PPO torque policy for the foot circle, on the nominal plant")
    rl.add_argument("--out", required=True, help="policy folder, e.g. policies/circle")
    rl.add_argument("--steps", type=int, default=3_000_000, help="environment steps (200 Hz policy steps)")
    rl.add_argument("--seed", type=int, default=0)
    rl.add_argument("--envs", type=int, default=32, help="environments stepped together")

    mon = sub.add_parser("monitor", help="watch a running fleet (read-only), optionally record it to MCAP")
    mon.add_argument("--connect", action="append", default=None,
                     help="the fleet's Zenoh endpoint, e.g. tcp/HOST:7447 (default tcp/127.0.0.1:7447)")
    mon.add_argument("--robot", default="bolt")
    mon.add_argument("--fleet", default=None, help="a multi-host fleet file: connect as --host's identity (TLS)")
    mon.add_argument("--host", default="laptop", help="with --fleet: this machine's host label (default laptop)")
    mon.add_argument("--certs", default=None, help="with --fleet: folder of `vhfi deploy certs`")
    mon.add_argument("--record", default=None, help="write every message to this .mcap file")
    mon.add_argument("--duration", type=float, default=None, help="stop after this many wall seconds")
    mon.add_argument("--no-dashboard", action="store_true", help="record and report only")
    mon.add_argument("--screenshot", default=None, help="save the final dashboard as a PNG")
    mon.add_argument("--json", default=None, help="write the report (rates, seq gaps) here")

    plot = sub.add_parser("plot", help="PNG figures from a recording")
    plot.add_argument("mcap_file")
    plot.add_argument("--out", default="out/plots", help="folder for the figures")

    router = sub.add_parser("router", help="run a Zenoh router (hosts find each other through it)")
    router.add_argument("--listen", action="append", default=None, help="endpoint, e.g. tcp/0.0.0.0:7447 (repeatable)")
    router.add_argument("--connect", action="append", default=None, help="another router to join (repeatable)")
    router.add_argument("--config", default=None, help="a Zenoh json5 config file (TLS, access control)")
    router.add_argument("--fleet", default=None, help="run a host's router from a fleet file (TLS, access control)")
    router.add_argument("--host", default=None, help="with --fleet: the host label")
    router.add_argument("--certs", default=None, help="with --fleet: folder of `vhfi deploy certs`")
    router.add_argument("--duration", type=float, default=None, help="stop after this many seconds")

    relay = sub.add_parser("relay", help="a TCP relay that delays every byte (a slow link without tc netem)")
    relay.add_argument("--listen", required=True, help="HOST:PORT to accept on")
    relay.add_argument("--to", required=True, help="HOST:PORT to forward to")
    relay.add_argument("--delay-ms", type=float, default=1.0, help="added one-way delay [ms]")
    relay.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    relay.add_argument("--json", default=None, help="write the report (added delay percentiles) here")

    deploy = sub.add_parser("deploy", help="deployment helpers")
    deploy_sub = deploy.add_subparsers(dest="deploy_command", required=True)
    certs = deploy_sub.add_parser("certs", help="a fleet CA and one TLS key and certificate per host")
    certs.add_argument("fleet_file", help="a fleet file with [hosts.<label>] tables, e.g. deploy/bolt-three-hosts.toml")
    certs.add_argument("--out", required=True, help="folder to write (one subfolder per host; never commit it)")
    certs.add_argument("--days", type=int, default=365, help="validity of the certificates [days]")
    certs.add_argument("--san", action="append", default=[], help="extra name or IP for a host: LABEL=ADDR (repeatable)")
    certs.add_argument("--force", action="store_true", help="replace an existing CA in --out")

    doctor = sub.add_parser("doctor", help="check that this host can reach the others and that the keys flow")
    doctor.add_argument("fleet_file")
    doctor.add_argument("--host", required=True, help="this machine's host label")
    doctor.add_argument("--certs", default=None, help="folder of `vhfi deploy certs`")
    doctor.add_argument("--wait", type=float, default=5.0, help="seconds to listen for the fleet's keys")
    doctor.add_argument("--json", default=None)

    bench = sub.add_parser("bench", help="speed figures (in-process executor, linearization)")
    bench.add_argument("--duration", type=float, default=4.0, help="simulated seconds for fused_rtf")
    bench.add_argument("--ticks", type=int, default=200_000, help="ticks per tick-part measurement")
    bench.add_argument("--samples", type=int, default=2000, help="linearizations timed")
    bench.add_argument("--skip-fleet", action="store_true", help="in-process figures only")
    bench.add_argument("--fleet-duration", type=float, default=2.0, help="simulated seconds per fleet run")
    bench.add_argument("--json", default=None)
    return parser


# Each command's handler, imported only when run: `vhfi --help` must not load torch or MuJoCo.
COMMANDS = {
    ("experiment", "id"): ("experiment", "cmd_experiment_id"),
    ("experiment", "rl"): ("experiment", "cmd_experiment_rl"),
    ("experiment", "run"): ("experiment", "cmd_experiment_run"),
    ("experiment", "stand"): ("experiment_stand", "cmd_experiment_stand"),
    ("experiment", "mpc"): ("experiment_mpc", "cmd_experiment_mpc"),
    ("experiment", "map"): ("experiment_map", "cmd_experiment_map"),
    ("experiment", "sensitivity"): ("experiment", "cmd_experiment_sensitivity"),
    ("fleet", None): ("fleet", "cmd_fleet"),
    ("train", None): ("train", "cmd_train_rl"),
    ("monitor", None): ("monitor", "cmd_monitor"),
    ("plot", None): ("plot", "cmd_plot"),
    ("router", None): ("router", "cmd_router"),
    ("relay", None): ("relay", "cmd_relay"),
    ("deploy", None): ("deploy", "cmd_deploy"),
    ("doctor", None): ("doctor", "cmd_doctor"),
    ("bench", None): ("bench", "cmd_bench"),
    ("render", None): ("render", "cmd_render"),
    ("analyze", None): ("analyze", "cmd_analyze"),
}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        module, name = COMMANDS[(args.command, getattr(args, "experiment", None))]
        return getattr(importlib.import_module(f"{__package__}.{module}"), name)(args)
    except VhfiError as exc:
        print(f"vhfi: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vhfi: interrupted", file=sys.stderr)
        return 130

