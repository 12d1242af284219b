"""The ``train`` and ``finetune`` commands of the ``ontrack`` command line.

Wire them into a parser with :func:`add_training_commands`; the parsers import nothing heavy and
the handler checks for the ``train`` extra (Lightning, Hydra) before importing it.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from typing import Any

__all__ = [
    "TRAIN_EXTRA_HINT",
    "add_training_commands",
    "config_groups",
    "missing_training_extra",
    "run_command",
]

#: What ``train`` / ``finetune`` print when the ``train`` extra is not installed.
TRAIN_EXTRA_HINT = 'needs the training extra (Lightning, Hydra): pip install "ontrack[train]"'

_DESCRIPTION = {
    "train": """\
Train a model on the package configuration, changed by Hydra-style key=value overrides
('ontrack train --show' prints the resolved configuration). Overrides are checked before
anything is built: an invalid one exits with status 2 and names the key.

A run writes a new directory under runs/ (or run_dir=...): config.yaml, checkpoints/, logs/
and metrics.json. Running the same command again starts a new run next to it; a finished run
is never re-entered. resume=true continues the unfinished run in run_dir=... .
""",
    "finetune": """\
Fine-tune the model weights of a checkpoint written by 'ontrack train' with a fresh optimiser
and schedule (finetune.lr, finetune.max_epochs); the model configuration is the checkpoint's
unless an override names model. Overrides as for 'ontrack train'.
""",
}

_EPILOG = """\
examples:
  ontrack train                                    # small AutoBots, synthetic scenes, CPU
  ontrack train model=autobots_tiny trainer.max_steps=20 run_dir=runs/smoke
  ontrack train aux=offroad aux.weights.alpha=0.3
  ontrack train data=nuscenes_samples aux=offroad aux.preset=paper
  ontrack train model=wayformer trainer=gpu data=cache data.source=... data.cache_dir=...
  ontrack finetune runs/base/checkpoints/last.ckpt aux=diversity finetune.max_epochs=10
  ontrack train run_dir=runs/base resume=true      # continue a killed run

{groups}
"""

#: The package's configuration groups, in the order ``-h`` lists them (others follow, sorted).
_GROUP_ORDER = ("model", "data", "aux", "trainer")


def config_groups() -> dict[str, list[str]]:
    """The configuration groups the package ships and their options (``model=...``, ...).

    Read from the packaged configuration (``ontrack/training/conf/<group>/<option>.yaml``,
    through :mod:`importlib.resources`, so it works from a wheel), without importing torch,
    Lightning or Hydra.

    Returns:
        group -> sorted option names, groups in :data:`_GROUP_ORDER` first.
    """
    from importlib.resources import files

    conf = files("ontrack.training.conf")
    found = {
        entry.name: sorted(
            f.name[: -len(".yaml")] for f in entry.iterdir() if f.name.endswith(".yaml")
        )
        for entry in conf.iterdir()
        if entry.is_dir()
    }
    order = [g for g in _GROUP_ORDER if g in found] + sorted(set(found) - set(_GROUP_ORDER))
    return {group: found[group] for group in order if found[group]}


def _groups_text() -> str:
    lines = [f"{group}={{{','.join(options)}}}" for group, options in config_groups().items()]
    return "groups: " + "\n        ".join(lines)


class _EpilogWithGroups(argparse.RawDescriptionHelpFormatter):
    """Fills the epilog's ``{groups}`` when help is printed (building the parser reads nothing)."""

    def add_text(self, text: str | None) -> None:
        if text is not None and "{groups}" in text:
            text = text.replace("{groups}", _groups_text())
        super().add_text(text)


def missing_training_extra() -> list[str]:
    """The distributions of the ``train`` extra that cannot be imported (empty: all there)."""
    modules = {"lightning": "lightning", "hydra": "hydra-core"}
    return [dist for module, dist in modules.items() if importlib.util.find_spec(module) is None]


def run_command(args: argparse.Namespace) -> int:
    """Handler of ``train`` / ``finetune``: validate, then train; 2 on a configuration error.

    Exits with 2 and one line naming ``pip install "ontrack[train]"`` when Lightning or Hydra
    is missing.
    """
    missing = missing_training_extra()
    if missing:
        print(
            f"ontrack {args.command}: {TRAIN_EXTRA_HINT} (missing: {', '.join(missing)})",
            file=sys.stderr,
        )
        return 2
    from ontrack.training.settings import ConfigError

    checkpoint = getattr(args, "checkpoint", None)
    try:
        from ontrack.training.run import prepare_run

        settings, config = prepare_run(args.overrides, finetune_from=checkpoint)
    except ConfigError as exc:
        print(f"ontrack {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    if args.show:
        from ontrack.training.compose import to_yaml

        print(to_yaml(config), end="")
        return 0
    from ontrack.training.run import RunInterruptedError, train

    try:
        train(settings, config, print_summary=True)
    except ConfigError as exc:  # found once the data is read: an empty split, a finished run
        print(f"ontrack {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    except RunInterruptedError as exc:
        from ontrack.training.rundir import is_ddp_child

        if not is_ddp_child():
            print(f"ontrack {args.command}: {_resume_hint(args, settings, exc)}", file=sys.stderr)
        return exc.exit_status
    return 0


def _resume_hint(args: argparse.Namespace, settings: Any, exc: Any) -> str:
    """One line: where the interrupted run stopped, what was saved, how to resume it."""
    run_dir = exc.run_dir or settings.run_dir
    last = run_dir / "checkpoints" / "last.ckpt"
    kept = [o for o in args.overrides if not o.lstrip("+~").startswith(("run_dir=", "resume="))]
    words = ["ontrack", args.command, *([args.checkpoint] if args.checkpoint else []), *kept]
    again = " ".join([*words, "resume=true", f"run_dir={run_dir}"])
    if exc.saved:
        return f"{exc}: saved {last}; to resume, run the same command again (or: {again})"
    if last.is_file():
        return (
            f"{exc}, without a new checkpoint: the same command (or: {again}) resumes from {last}"
        )
    return f"{exc}, before its first checkpoint: the same command starts it again from step 0"


def add_training_commands(subparsers: Any) -> None:
    """Register ``train`` and ``finetune`` on an ``argparse`` subparsers object."""
    fmt = _EpilogWithGroups
    train = subparsers.add_parser(
        "train",
        help="train a model (key=value overrides; needs the train extra)",
        description=_DESCRIPTION["train"],
        epilog=_EPILOG,
        formatter_class=fmt,
    )
    train.add_argument("overrides", nargs="*", help="configuration overrides, key=value")
    train.add_argument("--show", action="store_true", help="print the resolved config and exit")
    train.set_defaults(handler=run_command, checkpoint=None)
    finetune = subparsers.add_parser(
        "finetune",
        help="fine-tune a checkpoint's model weights (fresh optimiser and schedule)",
        description=_DESCRIPTION["finetune"],
        epilog=_EPILOG,
        formatter_class=fmt,
    )
    finetune.add_argument("checkpoint", help="a checkpoint written by ontrack train")
    finetune.add_argument("overrides", nargs="*", help="configuration overrides, key=value")
    finetune.add_argument("--show", action="store_true", help="print the resolved config and exit")
    finetune.set_defaults(handler=run_command)
