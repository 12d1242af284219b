"""The ``train`` and ``finetune`` commands of the ``ontrack`` command line.

``ontrack train [key=value ...]`` and ``ontrack finetune CKPT [key=value ...]`` take Hydra-style
overrides of the package configuration (``ontrack train --show`` prints it). Overrides are
validated before anything is built: an invalid one exits with status 2 and a message naming the
key. Wire the commands into a parser with :func:`add_training_commands`.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["add_training_commands", "run_command"]

_EPILOG = """\
examples:
  ontrack train                                    # small AutoBots, synthetic scenes, CPU
  ontrack train model=autobots_tiny trainer.max_steps=20 run_dir=runs/smoke
  ontrack train aux=offroad aux.weights.alpha=0.3
  ontrack train data=nuscenes_samples aux=offroad aux.preset=paper
  ontrack train model=wayformer trainer=gpu data=cache data.source=... data.cache_dir=...
  ontrack finetune runs/base/checkpoints/last.ckpt aux=diversity finetune.max_epochs=10
  ontrack train run_dir=runs/base resume=true      # continue a killed run

groups: model={autobots,autobots_small,autobots_tiny,wayformer,wayformer_tiny}
        data={synthetic,nuscenes_samples,av2,cache}
        aux={none,offroad,direction,diversity,all}  trainer={cpu,gpu,ddp}
"""


def run_command(args: argparse.Namespace) -> int:
    """Handler of ``train`` / ``finetune``: validate, then train; 2 on a configuration error."""
    from ontrack.training.settings import ConfigError

    checkpoint = getattr(args, "checkpoint", None)
    try:
        from ontrack.training.run import prepare_run

        settings, config = prepare_run(args.overrides, finetune_from=checkpoint)
    except ConfigError as exc:
        print(f"ontrack {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    if args.show:
        from ontrack.training.run import to_yaml

        print(to_yaml(config), end="")
        return 0
    from ontrack.training.run import train

    train(settings, config, print_summary=True)
    return 0


def add_training_commands(subparsers: Any) -> None:
    """Register ``train`` and ``finetune`` on an ``argparse`` subparsers object."""
    fmt = argparse.RawDescriptionHelpFormatter
    train = subparsers.add_parser(
        "train",
        help="train a model (Hydra overrides: key=value ...)",
        description=__doc__,
        epilog=_EPILOG,
        formatter_class=fmt,
    )
    train.add_argument("overrides", nargs="*", help="configuration overrides, key=value")
    train.add_argument("--show", action="store_true", help="print the resolved config and exit")
    train.set_defaults(handler=run_command, checkpoint=None)
    finetune = subparsers.add_parser(
        "finetune",
        help="fine-tune a checkpoint's model weights (fresh optimiser and schedule)",
        description=__doc__,
        epilog=_EPILOG,
        formatter_class=fmt,
    )
    finetune.add_argument("checkpoint", help="a checkpoint written by ontrack train")
    finetune.add_argument("overrides", nargs="*", help="configuration overrides, key=value")
    finetune.add_argument("--show", action="store_true", help="print the resolved config and exit")
    finetune.set_defaults(handler=run_command)
