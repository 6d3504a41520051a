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


class ResultsError(Exception):
    """A results folder or store that cannot be used as asked, with a one-line message naming
    it (what it holds instead, or which store and variable are damaged, and the remedy)."""


class ConfigWarning(UserWarning):
    """A valid input that does nothing (a setting the chosen design does not read): one line
    naming the file and the key; the command line prints it as ``quadjax: warning: ...``."""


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


# pydantic names each member of a union in an error's location (literal['mean'], CVaR)
_SHAPE_ERRORS = ("extra_forbidden", "missing")
_KIND_WORDS = {"float": "a number", "int": "an integer", "str": "a string", "bool": "true or false",
               "list": "a list", "dict": "a mapping", "none": "null"}  # fmt: skip


def _walk(model: type[BaseModel], loc) -> tuple[Any, list[int]]:
    """The annotation a location of ``model`` is validated against (None if unknown), and the
    positions in ``loc`` that name a member of a union rather than a key."""
    from typing import Annotated, Union, get_args, get_origin

    annotation: Any = model
    tags = []
    for position, part in enumerate(loc):
        while get_origin(annotation) is Annotated:
            annotation = get_args(annotation)[0]
        if get_origin(annotation) is Union or type(annotation).__name__ == "UnionType":
            members = [a for a in get_args(annotation) if a is not type(None)]
            if len(members) == 1:  # Optional[X]: pydantic names no member
                annotation = members[0]
                while get_origin(annotation) is Annotated:
                    annotation = get_args(annotation)[0]
        if get_origin(annotation) is Union or type(annotation).__name__ == "UnionType":
            tags.append(position)
            members = [a for a in get_args(annotation) if getattr(a, "__name__", None) == part]
            annotation = members[0] if members else None
        elif isinstance(annotation, type) and issubclass(annotation, BaseModel):
            field = annotation.model_fields.get(str(part))
            if field is None:
                annotation = None
            else:
                annotation = field.annotation
                if field.metadata:
                    annotation = Annotated[(annotation, *field.metadata)]
        elif get_origin(annotation) is dict:
            annotation = get_args(annotation)[1]
        elif get_origin(annotation) in (list, tuple):
            annotation = get_args(annotation)[0]
        else:
            annotation = None
    return annotation, tags


def _annotation_at(model: type[BaseModel], loc) -> Any:
    return _walk(model, loc)[0]


def _bounds_of(annotation: Any) -> dict:
    """The numeric bounds (gt, ge, lt, le) an annotation carries."""
    from typing import Annotated, get_args, get_origin

    bounds: dict = {}
    while get_origin(annotation) is Annotated:
        annotation, *metadata = get_args(annotation)
        for item in metadata:
            for name in ("gt", "ge", "lt", "le"):
                if getattr(item, name, None) is not None:
                    bounds[name] = getattr(item, name)
            for inner in getattr(item, "metadata", ()):
                for name in ("gt", "ge", "lt", "le"):
                    if getattr(inner, name, None) is not None:
                        bounds[name] = getattr(inner, name)
    return bounds


def _user_loc(loc, model: type[BaseModel]) -> list[str]:
    """An error's location as the user wrote the key: list indices as [i], union tags dropped."""
    tags = _walk(model, loc)[1]
    parts: list[str] = []
    for position, part in enumerate(loc):
        if isinstance(part, int) and parts:
            parts[-1] += f"[{part}]"
        elif position not in tags:
            parts.append(str(part))
    return parts


def _alternatives(errors: list[dict], depth: int, model: type[BaseModel]) -> list[str]:
    """What each member of a union accepts, from its errors at location ``depth``."""
    shown: dict[str, str] = {}
    for error in errors:
        tag = str(error["loc"][depth])
        if tag in shown:
            continue
        member = _annotation_at(model, error["loc"][: depth + 1])
        if tag.startswith("literal["):
            shown[tag] = " or ".join(v.strip() for v in tag[8:-1].split(","))
        elif isinstance(member, type) and issubclass(member, BaseModel):
            required = [n for n, f in member.model_fields.items() if f.is_required()]
            shown[tag] = "{" + ", ".join(f"{name}: ..." for name in required) + "}"
        else:
            kind = tag.split("[")[0].removeprefix("constrained-")
            shown[tag] = _KIND_WORDS.get(kind, f"a {kind}")
    return list(shown.values())


def _one_of(words: list[str]) -> str:
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} or {words[-1]}"


def _describe_union(errors: list[dict], first: dict, model) -> tuple[str, str] | dict | None:
    """One line for a value no member of a union accepts: the member the value was meant for
    (the one whose only complaints are about values, not shape), or the list of members."""
    loc = list(first["loc"])
    tags = _walk(model, loc)[1]
    if not tags:
        return None
    depth = tags[0]
    prefix = loc[:depth]
    members = [e for e in errors if list(e["loc"][:depth]) == prefix and len(e["loc"]) > depth]
    by_tag: dict[str, list[dict]] = {}
    for error in members:
        by_tag.setdefault(str(error["loc"][depth]), []).append(error)
    # a member the value is not of the kind of complains at its own location, or of its keys
    fitting = [
        tag for tag, errs in by_tag.items()
        if not any(e["type"] in _SHAPE_ERRORS or (len(e["loc"]) == depth + 1 and (
            e["type"].endswith("_type") or e["type"] == "literal_error")) for e in errs)
    ]  # fmt: skip
    if len(fitting) == 1:
        return None if fitting[0] == first["loc"][depth] else by_tag[fitting[0]][0]
    key = ".".join(_user_loc(prefix, model))
    value = first.get("input")
    if not isinstance(value, dict | list) and len(loc) > depth + 1:
        value = "?"
    got = f"a mapping with {', '.join(map(str, value))}" if isinstance(value, dict) else repr(
        value)  # fmt: skip
    return key, f"expected {_one_of(_alternatives(members, depth, model))} (got {got})"


def _describe_error(
    error: dict[str, Any], model: type[BaseModel], errors: list[dict] = ()
) -> tuple[str, str]:
    described = _describe_union(list(errors), error, model) if errors else None
    if isinstance(described, tuple):
        return described
    if isinstance(described, dict):  # the union member meant: describe its error instead
        error = described
    loc = _user_loc(error["loc"], model)
    kind = error["type"]
    ctx_error = (error.get("ctx") or {}).get("error")
    if isinstance(ctx_error, InvalidKey):
        # A validator names its key relative to its section, or fully dotted from the top.
        if "." in ctx_error.key:
            return ctx_error.key, ctx_error.message
        return ".".join([*loc, *([ctx_error.key] if ctx_error.key else [])]), ctx_error.message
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
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return key, f"expected a mapping of keys (got {shown})"
    return key, f"{_range_message(error, model) or error['msg'].lower()} (got {shown})"


def _range_message(error: dict, model: type[BaseModel]) -> str | None:
    """``must be in (0, 1]`` for a value outside a field's two bounds (None otherwise: pydantic's
    ``input should be greater than 0`` says it for one bound)."""
    if error["type"] not in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return None
    bounds = _bounds_of(_annotation_at(model, error["loc"]))
    low = next(((k, bounds[k]) for k in ("gt", "ge") if k in bounds), None)
    high = next(((k, bounds[k]) for k in ("lt", "le") if k in bounds), None)
    if low is None or high is None:
        return None
    return (f"must be in {'(' if low[0] == 'gt' else '['}{low[1]:g}, "
            f"{high[1]:g}{')' if high[0] == 'lt' else ']'}")  # fmt: skip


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
        errors = exc.errors()
        key, message = _describe_error(errors[0], model, errors)
        raise ConfigError(f"{source}: {key}: {message}") from None


class DuplicateKey(yaml.YAMLError):
    """A mapping of a YAML file that gives one key twice."""

    def __init__(self, path: list[str], first_line: int, second_line: int):
        super().__init__(f"{'.'.join(path)} given twice")
        self.path, self.first_line, self.second_line = path, first_line, second_line


class _Loader(yaml.SafeLoader):
    """Safe YAML loader that reads 1e-6 as a number (YAML 1.2 floats), not a string, and refuses
    a key given twice in one mapping, at any depth (PyYAML keeps the last one silently)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, str | int | float | bool) and key is not None:
                    continue  # an unhashable key is the base class's error to report
                line = key_node.start_mark.line + 1
                if key in seen:
                    raise DuplicateKey(self._key_path(node) + [str(key)], seen[key], line)
                seen[key] = line
        return super().construct_mapping(node, deep=deep)

    def _key_path(self, target) -> list[str]:
        """The dotted path of a mapping node from the document's root (for the message)."""

        def walk(node, path):
            if node is target:
                return path
            if isinstance(node, yaml.MappingNode):
                for key_node, value_node in node.value:
                    found = walk(value_node, [*path, str(key_node.value)])
                    if found is not None:
                        return found
            elif isinstance(node, yaml.SequenceNode):
                for i, item in enumerate(node.value):
                    found = walk(item, [*path[:-1], f"{path[-1]}[{i}]"] if path else [f"[{i}]"])
                    if found is not None:
                        return found
            return None

        return walk(self._root, []) or []

    def get_single_node(self):
        self._root = node = super().get_single_node()
        return node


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
    if path.is_dir():
        hint = (
            "; a sweep's results folder holds its study.yaml" if (path / "study.yaml").exists()
            else ""
        )  # fmt: skip
        raise ConfigError(f"{path}: is a folder, not a YAML file{hint}")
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
    except DuplicateKey as exc:
        lines = (
            f"line {exc.first_line}"
            if exc.first_line == exc.second_line
            else f"lines {exc.first_line} and {exc.second_line}"
        )
        raise ConfigError(
            f"{path}: {'.'.join(exc.path)}: given twice ({lines}); keep one"
        ) from None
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


def _leaves(mapping: dict, prefix: str = "") -> list[str]:
    keys = []
    for key, value in mapping.items():
        dotted = f"{prefix}{key}"
        keys.extend(_leaves(value, dotted + ".") if isinstance(value, dict) else [dotted])
    return keys


def expand_dotted_keys(data: dict, prefix: str = "") -> dict:
    """Nested mapping from one that may use dotted keys (``observer.theta: 4``).

    A setting given twice, as a dotted key and inside its section (``observer.theta: 4`` beside
    ``observer: {theta: 2}``), raises :class:`InvalidKey` naming it.
    """
    out: dict = {}
    seen: set[str] = set()
    for key, value in data.items():
        if isinstance(value, dict):
            value = expand_dotted_keys(value, f"{prefix}{key}.")
        name = f"{prefix}{key}"
        given = _leaves(value, name + ".") if isinstance(value, dict) else [name]
        twice = next((leaf for leaf in given if leaf in seen or any(
            leaf.startswith(s + ".") or s.startswith(leaf + ".") for s in seen)), None)  # fmt: skip
        if twice is not None:
            raise InvalidKey(
                twice, "given twice (as a dotted key and inside its section); keep one"
            )
        seen.update(given)
        if isinstance(key, str) and "." in key:
            out = set_dotted(out, key, value)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def expand_dotted(data: dict, source: str) -> dict:
    """:func:`expand_dotted_keys` with a setting given twice as a one-line ConfigError."""
    try:
        return expand_dotted_keys(data)
    except InvalidKey as exc:
        raise ConfigError(f"{source}: {exc.key}: {exc.message}") from None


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
