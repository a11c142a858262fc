"""How a config is read: the bundled configs, TOML files and `extends`, ``--set`` overrides, the
walk that builds the dataclasses with their types checked, and the range checks the sections'
``check()`` methods share.

Generic over the sections: the dataclasses themselves are in settings.py, settings_planner.py
and settings_scenario.py (the companion's) and sitl/settings.py (the SITL's, registered into
settings.py). A field whose section class is only known at load time (a registered section)
names it in its metadata: ``field(metadata={"schema": callable returning the dataclass})``.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path

from .errors import ConfigError   # in the error tree; importable from here as before


Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


def _bundled_config_dir() -> Path:
    """The configs that ship with the package: twdrone_mav/config/ in an installed wheel (package
    data mapped from the checkout's config/ in pyproject.toml), the checkout's config/ itself in an
    editable install (setuptools' editable finder cannot map a data-only folder)."""
    here = Path(__file__).resolve().parent
    return here / "config" if (here / "config").is_dir() else here.parent / "config"


CONFIG_DIR = _bundled_config_dir()
DEFAULT_CONFIG = CONFIG_DIR / "paper.toml"

# TOML keys that are not Python identifiers.
KEY_TO_FIELD = {"lambda": "lambda_"}
FIELD_TO_KEY = {v: k for k, v in KEY_TO_FIELD.items()}


def bundled_configs() -> list[str]:
    """Names of the bundled configs (``paper``, ``paper_literal``, ``scenarios/<name>``, ...)."""
    return sorted(p.relative_to(CONFIG_DIR).with_suffix("").as_posix() for p in CONFIG_DIR.rglob("*.toml"))


def resolve_config(value: str | Path | None) -> Path:
    """The config file a ``--config`` value means, as an absolute path.

    A path to an existing file (relative to the working directory) wins; otherwise the name of a
    bundled config: ``paper_literal``, ``scenarios/NAME`` or just ``NAME`` (with or without
    ``.toml``). None is the default, the bundled ``paper.toml``.
    """
    if value is None or value == "":
        return DEFAULT_CONFIG
    path = Path(value).expanduser()
    if path.is_file():
        return path.resolve()
    name = Path(value).as_posix().removesuffix(".toml")
    for candidate in (CONFIG_DIR / f"{name}.toml", CONFIG_DIR / "scenarios" / f"{name}.toml"):
        if candidate.is_file():
            return candidate
    raise ConfigError(f"config file not found: {path.resolve()} (nor a bundled config of that "
                      f"name; bundled: {', '.join(bundled_configs())})")


MAX_EXTENDS_DEPTH = 8


def read_config_data(path: Path, depth: int = 0) -> dict:
    """A config file's tables; `extends = "FILE"` (relative to this file, or a bundled config's
    name: extended_file) names a base config whose tables this file's override key by key (a
    list, e.g. scenario.obstacles, is replaced whole)."""
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    _resolve_map_files(data, path)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: extends must be a file name (got {base!r})")
    if depth >= MAX_EXTENDS_DEPTH:
        raise ConfigError(f"{path}: extends nests deeper than {MAX_EXTENDS_DEPTH} (a cycle?)")
    return _merge(read_config_data(extended_file(path, base), depth + 1), data)


def _resolve_map_files(data: dict, path: Path) -> None:
    """A relative `file` of a [[scenario.obstacles]] entry (a map) is relative to the config
    file that names it: made absolute here, before the files are merged."""
    obstacles = data.get("scenario", {}).get("obstacles") if isinstance(data.get("scenario"), dict) else None
    for ob in obstacles if isinstance(obstacles, list) else ():
        if isinstance(ob, dict) and isinstance(ob.get("file"), str) and ob["file"]:
            ob["file"] = str((path.parent / Path(ob["file"]).expanduser()).resolve())


def extended_file(path: Path, base: str) -> Path:
    """The file `extends = base` in path names: a file relative to path's folder, else a bundled
    config by name (`paper`, `scenarios/NAME`: a course written anywhere can extend the
    installed paper.toml), else an error naming both."""
    relative = path.parent / base
    if relative.is_file():
        return relative
    name = Path(base).as_posix().removesuffix(".toml")
    bundled = CONFIG_DIR / f"{name}.toml"
    if not Path(base).is_absolute() and bundled.is_file():
        return bundled
    raise ConfigError(f"{path}: extends {base!r} not found (no file {relative}, nor a bundled "
                      f"config of that name; bundled: {', '.join(bundled_configs())})")


def _merge(base: dict, top: dict) -> dict:
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def apply_override(data: dict, item: str) -> None:
    """Apply one ``a.b=value`` override in place; the value is parsed as TOML, else as a string."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set expects key=value (got {item!r})")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key}: {part} is not a section")
    node[parts[-1]] = value


def build(cls, data, prefix):
    """The dataclass cls from the table data, each value coerced to its field's type; prefix is
    the dotted key of the table (for the messages)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a table (got {data!r})")
    hints = typing.get_type_hints(cls)
    hints.update({f.name: f.metadata["schema"]() for f in dataclasses.fields(cls)
                  if "schema" in f.metadata})   # a registered section's class (settings.py)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        name = KEY_TO_FIELD.get(key, key)
        dotted = f"{prefix}{key}"
        if name not in names:
            allowed = ", ".join(sorted(FIELD_TO_KEY.get(n, n) for n in names))
            raise ConfigError(f"unknown key {dotted!r} (allowed here: {allowed})")
        kwargs[name] = _coerce(hints[name], value, dotted)
    for f in dataclasses.fields(cls):
        if f.name not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"missing key {prefix + FIELD_TO_KEY.get(f.name, f.name)!r}")
    return cls(**kwargs)


def _coerce(hint, value, key):
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return build(hint, value, key + ".")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(f"{key} must be a list (got {type(value).__name__})")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key} must have {len(args)} elements (got {len(value)})")
        return tuple(_coerce(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if hint == (bool | str):
        if not isinstance(value, (bool, str)):
            raise ConfigError(f"{key} must be true, false or a string (got {value!r})")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false (got {value!r})")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer (got {value!r})")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number (got {value!r})")
        if not math.isfinite(value):
            raise ConfigError(f"{key} must be finite (got {value!r})")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string (got {value!r})")
        return value
    raise TypeError(f"unsupported config type {hint} for {key}")


def to_plain(obj):
    """A dataclass as plain TOML-style data (``lambda_`` written as ``lambda``)."""
    if dataclasses.is_dataclass(obj):
        # plain_keys: a dataclass whose keys depend on a value (an obstacle's type) names its own
        names = obj.plain_keys() if hasattr(obj, "plain_keys") else [f.name for f in dataclasses.fields(obj)]
        return {FIELD_TO_KEY.get(n, n): to_plain(getattr(obj, n)) for n in names}
    if isinstance(obj, tuple):
        return [to_plain(v) for v in obj]
    return obj


# -- the range checks of the sections' check() -------------------------------------------------

def positive(section, prefix, *names):
    for name in names:
        value = getattr(section, name)
        if not value > 0:
            raise ConfigError(f"{prefix}.{FIELD_TO_KEY.get(name, name)} must be > 0 (got {value})")


def nonneg(section, prefix, *names):
    for name in names:
        value = getattr(section, name)
        if not value >= 0:
            raise ConfigError(f"{prefix}.{FIELD_TO_KEY.get(name, name)} must be >= 0 (got {value})")


def all_positive(key, values):
    for i, v in enumerate(values):
        if not v > 0:
            raise ConfigError(f"{key}[{i}] must be > 0 (got {v})")


def all_nonneg(key, values):
    for i, v in enumerate(values):
        if not v >= 0:
            raise ConfigError(f"{key}[{i}] must be >= 0 (got {v})")


def in_range(key, value, lo, hi):
    if not lo <= value <= hi:
        raise ConfigError(f"{key} must be in [{lo}, {hi}] (got {value})")
