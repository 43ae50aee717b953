"""`vhfi train rl --out policies/NAME [--steps N] [--seed S]`: PPO with a progress bar."""

from __future__ import annotations

import pathlib

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

console = Console(stderr=True)


def cmd_train_rl(args) -> int:
    from vhfi.dynamics.rl.ppo import PpoConfig
    from vhfi.dynamics.rl.train import train

    if args.steps <= 0:
        raise SystemExit(f"vhfi: error: --steps must be > 0, got {args.steps}")
    cfg = PpoConfig(n_envs=args.envs)
    columns = (TextColumn("PPO"), BarColumn(), TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
               TextColumn("return {task.fields[ret]}"), TextColumn("foot error {task.fields[err]} mm"),
               TimeElapsedColumn(), TimeRemainingColumn())  # fmt: skip
    with Progress(*columns, console=console) as progress:
        task = progress.add_task("train", total=args.steps, ret="–", err="–")

        def on_update(done, total, ret, err_mm):
            progress.update(task, completed=done, total=total, ret="–" if ret is None else f"{ret:.1f}",
                            err=f"{err_mm:.1f}")  # fmt: skip

        result = train(pathlib.Path(args.out), args.steps, args.seed, cfg, progress=on_update)
    final = result.curve[-1]
    console.print(f"policy in {result.out}/ after {final['steps']:,} steps, {result.wall_s / 60:.1f} min; "
                  f"final return {final['episode_return']}, foot error {final['pos_err_mm']:.1f} mm")  # fmt: skip
    return 0
