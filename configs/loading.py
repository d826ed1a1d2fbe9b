"""Reading typed configs from YAML with errors that name the file and each bad key.

`load(cls, path, overrides)` is the one way in for every config model: the YAML
file (optional), then dotted `a.b.c=value` overrides (what `--set` and the
command-line flags give), then validation. The CLI, the scripts, the benchmarks and
the tests all load configs through it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from afmap_core.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


def validation_problems(exc: ValidationError) -> str:
    return "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '<root>'}: "
                     f"{e['msg'].removeprefix('Value error, ')}" for e in exc.errors())


class DuplicateKeyError(yaml.YAMLError):
    """A key given twice in one YAML mapping (PyYAML would keep the last, silently)."""

    def __init__(self, key, line: int, first_line: int):
        self.key, self.line, self.first_line = key, line, first_line
        super().__init__(f"key {key!r} is given twice (lines {first_line} and {line}); "
                         "expected each key once")


class UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key given twice in one mapping (DuplicateKeyError,
    1-based lines); keys merged in with `<<` may be overridden, as YAML means them to be."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            first: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    if key in first:
                        raise DuplicateKeyError(key, key_node.start_mark.line + 1, first[key])
                    first[key] = key_node.start_mark.line + 1
                except TypeError:  # an unhashable key: SafeLoader's own error follows
                    pass
        return super().construct_mapping(node, deep=deep)


def safe_load(text: str):
    """yaml.safe_load, refusing duplicate keys (UniqueKeyLoader)."""
    return yaml.load(text, Loader=UniqueKeyLoader)  # noqa: S506 - a SafeLoader


def parse_settings(pairs: list[str]) -> dict:
    """--set KEY=VALUE pairs as {dotted key: YAML-parsed value}."""
    over = {}
    for kv in pairs:
        if "=" not in kv:
            raise ConfigError(f"--set {kv!r}: expected KEY=VALUE")
        k, v = kv.split("=", 1)
        try:
            over[k] = yaml.safe_load(v)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {kv!r}: the value is not valid YAML "
                              f"({' '.join(str(exc).split())[:160]})") from None
    return over


def read_yaml_mapping(path: str | Path, what: str) -> dict:
    """The mapping in a YAML file (empty file: {}); ConfigError otherwise (a key given
    twice included, with its line)."""
    path = Path(path)
    try:
        data = safe_load(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder; expected a {what} YAML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text file (byte {exc.start} is not UTF-8); "
                          f"expected a {what} YAML file") from None
    except DuplicateKeyError as exc:
        raise ConfigError(f"{path}:{exc.line}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of {what} keys, got {type(data).__name__}")
    return data


def set_dotted(data: dict, key: str, value, where: str) -> None:
    """data["a"]["b"]["c"] = value for the dotted `key` "a.b.c", making the sections on the way.

    ConfigError, prefixed with `where`, for an empty part or a part that holds a value
    rather than a section."""
    parts = key.split(".")
    if not all(parts):
        raise ConfigError(f"{where}: expected a dotted key such as tsdf.voxel_size")
    node = data
    for i, part in enumerate(parts[:-1]):
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{where}: {'.'.join(parts[:i + 1])} is a value ({node!r}), "
                              "not a section with keys")
    node[parts[-1]] = value


def validate(cls: type[M], data: dict, source: str, what: str) -> M:
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: invalid {what}: {validation_problems(exc)}") from None


def config_name(cls: type[BaseModel]) -> str:
    """What error messages call a config of `cls`: its `CONFIG_NAME`, else its class name."""
    return getattr(cls, "CONFIG_NAME", None) or cls.__name__


def load(cls: type[M], path: str | Path | None = None,
         overrides: Mapping[str, object] | None = None, *, source: str | None = None) -> M:
    """A `cls` config from YAML `path` (None: the defaults in code) with dotted `overrides`.

    overrides: {"tsdf.voxel_size": 0.05, ...}, applied in order over the file's
    keys, sections made on the way. A ConfigError names the file (or `source`, else
    the kind of config) and each bad key; an override that cannot be applied names
    its key ("setting 'a.b'").
    """
    what = config_name(cls)
    return validate(cls, load_data(cls, path, overrides), config_source(cls, path, source), what)


def load_data(cls: type[BaseModel], path: str | Path | None = None,
              overrides: Mapping[str, object] | None = None) -> dict:
    """What `load` validates: YAML `path`'s mapping with the dotted `overrides` applied (for
    a caller that adds keys that depend on it, then calls `validate`)."""
    data = read_yaml_mapping(path, config_name(cls)) if path is not None else {}
    for key, value in (overrides or {}).items():
        set_dotted(data, key, value, f"setting {key!r}")
    return data


def config_source(cls: type[BaseModel], path: str | Path | None = None,
                  source: str | None = None) -> str:
    """What a validation error of a config names: its file, else `source`, else its kind."""
    return str(path) if path is not None else (source or config_name(cls))
