"""Typed configs: dotted field access, checked overrides and dict round trips.

Every config in sphinx-lab is a ``@dataclass`` with a docstring per field; nested parts are
dataclasses too (``TrainConfig.policy.n_layer``). Code and the command line address a field by its
dotted path. This module is the one place that reads, sets and checks such paths::

    >>> from sphinx_lab.train import PRESETS
    >>> cfg = override(PRESETS["smoke"], {"policy.method": "vanilla", "optim.steps": 5})
    >>> get_field(cfg, "policy.method")
    'vanilla'
    >>> set_field(cfg, "policy.n_layr", 2)
    Traceback (most recent call last):
    ...
    sphinx_lab.errors.ConfigKeyError: WaypointPolicyConfig has no field 'n_layr' (in 'policy.n_layr'); did you mean 'n_layer'?

:func:`check_path` validates a path against a config *class* without an instance, so ablation
modifiers are checked when they are defined, long before a sweep runs.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import typing
from typing import Any, Dict, Iterable, List, Mapping, Tuple, Type, TypeVar

from sphinx_lab.errors import ConfigError, ConfigKeyError

T = TypeVar("T")


def suggest(name: str, known: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` for the close matches of ``name`` in ``known`` (or "")."""
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.5)
    return f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""


def _hints(cls: type) -> Dict[str, Any]:
    return typing.get_type_hints(cls)


def _dataclass_of(tp: Any) -> type | None:
    """The dataclass type inside a field annotation (``X`` or ``Optional[X]``), else None."""
    if dataclasses.is_dataclass(tp):
        return tp
    for a in typing.get_args(tp):
        if dataclasses.is_dataclass(a):
            return a
    return None


def check_path(cls: type, path: str) -> Tuple[type, str]:
    """Check that the dotted ``path`` names a field of the dataclass ``cls``; return the class that
    holds the last part and its name. Raises :class:`ConfigKeyError` with close matches."""
    parts = path.split(".")
    cur = cls
    for i, part in enumerate(parts):
        known = [f.name for f in dataclasses.fields(cur)]
        if part not in known:
            raise ConfigKeyError(f"{cur.__name__} has no field '{part}' (in '{path}'){suggest(part, known)}")
        if i < len(parts) - 1:
            sub = _dataclass_of(_hints(cur)[part])
            if sub is None:
                raise ConfigKeyError(f"'{'.'.join(parts[: i + 1])}' of {cls.__name__} is not a nested config (in '{path}')")
            cur = sub
    return cur, parts[-1]


def get_field(cfg: Any, path: str) -> Any:
    """The value at the dotted ``path`` of the config ``cfg``."""
    check_path(type(cfg), path)
    for part in path.split("."):
        cfg = getattr(cfg, part)
    return cfg


def set_field(cfg: Any, path: str, value: Any) -> None:
    """Set the dotted ``path`` of ``cfg`` (in place) to a copy of ``value``; unknown paths raise."""
    check_path(type(cfg), path)
    *head, last = path.split(".")
    obj = cfg
    for part in head:
        obj = getattr(obj, part)
    setattr(obj, last, copy.deepcopy(value))


def override(cfg: T, values: Mapping[str, Any]) -> T:
    """A deep copy of ``cfg`` with the dotted ``values`` set (``{"policy.n_layer": 4}``); the
    result's ``__post_init__`` checks run again, so an invalid combination fails here."""
    out = copy.deepcopy(cfg)
    for k, v in values.items():
        set_field(out, k, v)
    return revalidate(out)


def revalidate(cfg: T) -> T:
    """Run ``__post_init__`` of ``cfg`` and of its nested configs again (after in-place edits)."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            revalidate(v)
    post = getattr(cfg, "__post_init__", None)
    if post is not None:
        post()
    return cfg


def to_dict(cfg: Any) -> Dict[str, Any]:
    """``cfg`` as nested plain dicts (JSON-able for JSON-able leaves)."""
    return dataclasses.asdict(cfg)


def from_dict(cls: Type[T], d: Mapping[str, Any], strict: bool = True) -> T:
    """Rebuild a (nested) config of type ``cls`` from :func:`to_dict`'s output.

    ``strict`` rejects unknown keys (a config written by another version, a typo); otherwise
    they are dropped. Missing keys take the field's default."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{cls.__name__}: expected a mapping, got {type(d).__name__}")
    hints = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = [k for k in d if k not in names]
    if unknown and strict:
        raise ConfigKeyError(f"{cls.__name__} has no field(s) {unknown}{suggest(unknown[0], names)}")
    kw = {}
    for k, v in d.items():
        if k not in names:
            continue
        sub = _dataclass_of(hints[k])
        kw[k] = from_dict(sub, v, strict) if sub is not None and isinstance(v, Mapping) else v
    return cls(**kw)


def flatten(d: Mapping[str, Any], prefix: str = "") -> Dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (dicts only; lists stay leaves)."""
    out: Dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def config_diff(old: Mapping[str, Any], new: Mapping[str, Any], defaults: Mapping[str, Any]) -> List[str]:
    """The dotted keys where the nested configs ``old`` and ``new`` differ, sorted.

    ``old`` was written earlier (a checkpoint's config, a kept record). A key it lacks is a field
    added since; it counts only when ``new`` sets it to something other than its value in
    ``defaults``, because ``old`` ran without the field, i.e. as its default does."""
    o, n, d = flatten(old), flatten(new), flatten(defaults)
    unset = object()
    return sorted(
        k for k in set(o) | set(n) if o.get(k, unset) != n.get(k, unset) and not (k not in o and n[k] == d.get(k, unset))
    )


def pick_preset(presets: Mapping[str, T], name: str, overrides: Mapping[str, Any]) -> T:
    """A fresh copy of ``presets[name]`` with the dotted ``overrides`` set (an unknown name fails)."""
    if name not in presets:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(presets)}")
    return override(presets[name], overrides)


def preset_cli(presets: Mapping[str, T], descriptions: Mapping[str, str], argv, prog: str, description: str) -> T:
    """Parse ``[PRESET] [--field value ...]``: the preset (default ``teach``) is a tyro subcommand
    whose fields are the defaults, so every field, nested ones included (``--policy.n-layer 4``),
    can be overridden and ``--help`` shows each field's docstring."""
    import sys

    import tyro

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in presets and argv[0] not in ("-h", "--help")):
        argv = ["teach"] + argv  # the preset is optional: teach
    sub = tyro.extras.subcommand_type_from_defaults(dict(presets), dict(descriptions), prefix_names=False)
    return tyro.cli(sub, args=argv, prog=prog, description=description)
