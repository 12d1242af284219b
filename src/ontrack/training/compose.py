"""The run configuration: composed with Hydra from the package's own ``conf``, as YAML, diffed.

:func:`compose_config` builds the configuration with Hydra's compose API from the package's own
``ontrack/training/conf`` (so it works from an installed wheel, from any working directory), as
plain containers; :func:`~ontrack.training.run.prepare_run` validates it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ontrack.io import to_jsonable
from ontrack.training.settings import ConfigError

__all__ = ["compose_config", "config_diff", "to_yaml"]

_CONF_MODULE = "ontrack.training.conf"


def compose_config(overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The resolved configuration for Hydra-style ``key=value`` overrides, as plain containers.

    Raises:
        ConfigError: for an unknown group option or key, a malformed override or a missing
            mandatory value (``???``), naming the key.
    """
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf
    from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module=_CONF_MODULE, version_base="1.3"):
            cfg = compose("config", overrides=list(overrides))
    except Exception as exc:  # hydra's composition / override errors
        message = " ".join(str(exc).split("Config search path")[0].split())
        raise ConfigError(_override_key(exc, overrides), message) from exc
    try:
        plain = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except MissingMandatoryValue as exc:
        key = str(getattr(exc, "full_key", "") or "config")
        raise ConfigError(key, f"a value is required (set {key}=...)") from exc
    except OmegaConfBaseException as exc:
        key = str(getattr(exc, "full_key", "") or "config")
        raise ConfigError(key, " ".join(str(exc).split())) from exc
    assert isinstance(plain, dict)
    return {str(k): v for k, v in plain.items()}


def _override_key(exc: Exception, overrides: Sequence[str]) -> str:
    """The key a Hydra composition error is about, from the error's fields (not its text).

    An override of an unknown or ill-typed key carries OmegaConf's ``full_key``; an unknown
    group option the missing config file (``model/nonexistent``: key ``model``); a malformed
    override is the one Hydra's override parser rejects.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException, MissingConfigException

    full_key = getattr(exc.__cause__, "full_key", None)
    if full_key:
        return str(full_key)
    if isinstance(exc, MissingConfigException) and exc.missing_cfg_file:
        group, _, option = exc.missing_cfg_file.rpartition("/")
        return group or option
    parser = OverridesParser.create()
    for item in overrides:
        try:
            parser.parse_override(item)
        except HydraException:
            return item.split("=", 1)[0].lstrip("+~") or "overrides"
    return "overrides"


def to_yaml(config: Mapping[str, Any]) -> str:
    """The configuration as YAML text."""
    from omegaconf import OmegaConf

    return OmegaConf.to_yaml(OmegaConf.create(to_jsonable(dict(config), non_finite="string")))


def config_diff(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """``"key.path: old -> new"`` for every leaf that differs, nested mappings walked, sorted."""
    out: list[str] = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        name = f"{prefix}{key}"
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += config_diff(a, b, name + ".")
        elif a != b:
            out.append(f"{name}: {a!r} -> {b!r}")
    return out
