"""Reading YAML files and mappings: one-line errors naming the file and the key.

Every problem becomes a :class:`ConfigError` with the message ``FILE: key: what is wrong``; the
command line prints it and exits with status 2.
"""

from __future__ import annotations

import difflib
import re
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError


class ConfigError(Exception):
    """A bad input, with a one-line message naming the file and the key."""


class InvalidKey(ValueError):
    """Raised inside validators to name the offending key relative to its section."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key
        self.message = message


# -- reading files ---------------------------------------------------------------------------


def valid_keys(model: type[BaseModel], prefix: str = "") -> list[str]:
    """All dotted keys a scenario accepts (sections and leaves)."""
    keys = []
    for name, field in model.model_fields.items():
        dotted = f"{prefix}{name}"
        keys.append(dotted)
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            keys.extend(valid_keys(annotation, dotted + "."))
    return keys


def _describe_error(error: dict[str, Any], model: type[BaseModel]) -> tuple[str, str]:
    loc = [str(p) for p in error["loc"]]
    kind = error["type"]
    ctx_error = (error.get("ctx") or {}).get("error")
    if isinstance(ctx_error, InvalidKey):
        # A validator names its key relative to its section, or fully dotted from the top.
        if "." in ctx_error.key:
            return ctx_error.key, ctx_error.message
        section = [p for p in loc if not p.isdigit()]
        return ".".join([*section, ctx_error.key]), ctx_error.message
    key = ".".join(loc)
    if kind == "extra_forbidden":
        keys = valid_keys(model)
        parent = ".".join(loc[:-1])
        siblings = [
            k for k in keys if k.rsplit(".", 1)[0] == parent or (not parent and "." not in k)
        ]
        close = difflib.get_close_matches(key, siblings or keys, n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        return key, f"unknown key{hint}"
    value = error.get("input")
    shown = repr(value) if not isinstance(value, dict) else "a mapping"
    return key, f"{error['msg'].lower()} (got {shown})"


def validate_mapping(data: Any, source: str, model: type[BaseModel]):
    """Validate a parsed mapping; raise ConfigError('source: key: message')."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{source}: the file must hold a mapping of keys, not {type(data).__name__}"
        )
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        key, message = _describe_error(exc.errors()[0], model)
        raise ConfigError(f"{source}: {key}: {message}") from None


class _Loader(yaml.SafeLoader):
    """Safe YAML loader that also reads 1e-6 as a number (YAML 1.2 floats), not a string."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file; missing files and syntax errors become one-line ConfigErrors."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not a UTF-8 text file (byte {exc.start} cannot be decoded); "
            "expected a YAML scenario or study"
        ) from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return parse_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: YAML syntax error at {where}{problem}") from None


def set_dotted(data: dict, key: str, value: Any) -> dict:
    """Copy of a nested mapping with ``a.b.c`` set to value."""
    data = dict(data)
    node = data
    parts = key.strip().split(".")
    for part in parts[:-1]:
        child = node.get(part)
        child = dict(child) if isinstance(child, dict) else {}
        node[part] = child
        node = child
    node[parts[-1]] = value
    return data


def expand_dotted_keys(data: dict) -> dict:
    """Nested mapping from one that may use dotted keys (``observer.theta: 4``)."""
    out: dict = {}
    for key, value in data.items():
        if isinstance(value, dict):
            value = expand_dotted_keys(value)
        if isinstance(key, str) and "." in key:
            out = set_dotted(out, key, value)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def apply_overrides(data: dict, overrides: list[str], source: str) -> dict:
    """Apply ``dotted.key=value`` overrides (values parsed as YAML) to a nested mapping."""
    data = expand_dotted_keys(dict(data or {}))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{source}: --set {item}: expected dotted.key=value")
        key, raw = item.split("=", 1)
        try:
            value = parse_yaml(raw)
        except yaml.YAMLError:
            raise ConfigError(f"{source}: {key}: cannot parse value {raw!r}") from None
        data = set_dotted(data, key, value)
    return data


def apply_file_overrides(
    raw: dict,
    overrides: list[str],
    source: str,
    fields: set[str],
    mapping_keys: tuple[str, ...],
    nested_fields: set[str] = frozenset(),
) -> dict:
    """``--set`` for study and tuning files: ``KEY.REST=v`` with KEY in ``mapping_keys`` sets the
    entry REST of that mapping (``axes.plant.m``, ``free.observer.theta``); a key of ``fields``
    sets that field (dotted into it for ``nested_fields``: ``train.n_seeds``); any other key goes
    into the inline scenario (``sensor.noise_std``)."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{source}: --set {item}: expected key=value")
        key, raw_value = (part.strip() for part in item.split("=", 1))
        value = apply_overrides({}, [f"v={raw_value}"], source)["v"]
        head, _, rest = key.partition(".")
        if head in mapping_keys and rest:
            raw[head] = {**(raw.get(head) or {}), rest: value}
        elif head in fields and (not rest or head in nested_fields):
            raw = set_dotted(raw, key, value)
        else:
            raw["scenario"] = {**(raw.get("scenario") or {}), key: value}
    return raw


def shipped_config(name: str) -> Path:
    """Path of a file shipped in the project's configs/ folder (installed with the package)."""
    return Path(__file__).parent.parent / "configs" / name
