"""Load baseline hyperparameters from `baselines/<name>.toml`, apply presets and `--set` overrides,
and check every value's type and range.

The TOML files are the single source of truth (every value carries a comment with its source);
the agents' config dataclasses have no defaults, so a key cannot silently diverge from the file.
Every command parses `--set key=value` with `parse_set` and builds its config with `build_config`,
so a typo, a wrong type or an out-of-range value fails the same way everywhere, before any work,
with the key, the value and what is allowed (`HParamError`). The ranges are declared next to each
config class as a `RULES` table of `Rule`s, checked by `validate_config` from `__post_init__`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import socnav_mj


class HParamError(ValueError):
    """A hyperparameter key, type or value that is not allowed (a ValueError: the CLI prints it)."""


def baselines_dir() -> Path:
    """`<package>/baselines` if shipped inside the package, else `<repo>/baselines`."""
    pkg = Path(next(iter(socnav_mj.__path__)))  # works for a namespace package too (no __file__)
    inside = pkg / "baselines"
    return inside if inside.is_dir() else pkg.parent / "baselines"


def _schema_keys(name: str) -> set[str] | None:
    """The config fields of the registered method whose TOML is `name` (None if there is none)."""
    from socnav_mj.algos.registry import method_for_toml  # lazy: the registry names our users

    method = method_for_toml(name)
    return None if method is None else {f.name for f in dataclasses.fields(method.config_cls())}


def load_hparams(name: str, allowed: Iterable[str] | None = None) -> dict[str, Any]:
    """Read `baselines/<name>.toml` into a flat dict.

    Keys are checked against `allowed`, or for the TOML of a registered method against its config
    dataclass. The `[presets.*]` tables are left out (see `load_presets`). Raises ValueError naming
    the file for a missing file, a TOML syntax error, unknown keys or (for a known schema) missing
    keys. Values are checked when a config is built from them (`build_config`).
    """
    path = baselines_dir() / f"{name}.toml"
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"no hyperparameter file {path}") from None
    try:
        hp = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: invalid TOML: {e}") from e
    hp.pop(PRESETS_TABLE, None)  # named presets are read by load_presets
    keys = set(allowed) if allowed is not None else _schema_keys(name)
    if keys is not None:
        unknown = sorted(set(hp) - keys)
        if unknown:
            raise ValueError(f"{path}: unknown keys {unknown} (allowed: {sorted(keys)})")
        missing = sorted(keys - set(hp))
        if missing and allowed is None:
            raise ValueError(f"{path}: missing keys {missing}")
    return hp


# --------------------------------------------------------------------------------------------------
# presets, `--set` overrides, and the declarative type / range checks of the config dataclasses
# --------------------------------------------------------------------------------------------------
PRESETS_TABLE = "presets"  # `[presets.<name>]` tables of baselines/<name>.toml: named value sets


class HParamValueError(HParamError):
    """A value of the wrong type or out of its allowed range; `key` names the field."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class Rule:
    """The allowed values of one config field, as data (so a table of rules is the whole check).

    Numbers must lie in the interval [lo, hi] (open ends where `lo_open` / `hi_open`; None: no
    bound); so must every element of a list; a string must be one of `choices` (when given);
    `nonempty` lists need an element. A float must be finite in any case.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] | None = None
    nonempty: bool = False

    def _number_ok(self, v: float) -> bool:
        if self.lo is not None and not (v > self.lo if self.lo_open else v >= self.lo):
            return False
        return self.hi is None or (v < self.hi if self.hi_open else v <= self.hi)

    def describe(self) -> str:
        parts = []
        if self.lo is not None or self.hi is not None:
            if self.hi is None:
                parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
            elif self.lo is None:
                parts.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
            else:
                parts.append(f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}"
                             f"{')' if self.hi_open else ']'}")
        if self.choices is not None:
            parts.append(f"one of {list(self.choices)}")
        return " or ".join(parts) if parts else "any value"

    def check(self, key: str, value: Any) -> None:
        """Raise HParamValueError naming `key`, `value` and the allowed range if the rule fails."""
        items = value if isinstance(value, list | tuple) else [value]
        ok = not (self.nonempty and isinstance(value, list | tuple) and not value)
        for v in items:
            if isinstance(v, str):
                ok = ok and (self.choices is None or v in self.choices)
            elif isinstance(v, int | float) and not isinstance(v, bool):
                ok = ok and ((self.lo is None and self.hi is None) or self._number_ok(v))
        if not ok:
            must = f"must be {self.describe()}"
            if isinstance(value, list | tuple):
                kind = "non-empty list" if self.nonempty else "list"
                must = f"must be a {kind}, every element {self.describe()}"
            raise HParamValueError(key, f"{key} = {value!r} is not allowed: {must}")


def positive() -> Rule:
    """> 0 (learning rates, scales, bounds)."""
    return Rule(lo=0.0, lo_open=True)


def at_least(lo: float) -> Rule:
    """>= lo (counts and sizes)."""
    return Rule(lo=lo)


def interval(lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False) -> Rule:
    return Rule(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)


def one_of(*choices: str) -> Rule:
    return Rule(choices=tuple(choices))


#: rules that several configs share (the same quantity means the same range everywhere)
DISCOUNT = interval(0.0, 1.0, lo_open=True)  # 0 < gamma <= 1
POLYAK = interval(0.0, 1.0, lo_open=True)  # 0 < tau <= 1 (1: hard copy)
LEARNING_RATE = positive()
COUNT = at_least(1)
WIDTHS = Rule(lo=1, nonempty=True)


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(hint))
    if hint is type(None):
        return "None"
    return getattr(hint, "__name__", str(hint)) if typing.get_origin(hint) is None else str(hint)


def coerce(key: str, value: Any, hint: Any) -> Any:
    """`value` as the annotated type `hint` (an int is taken for a float), else HParamValueError
    naming the key, the expected type and the value. bool is never taken for a number."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    bad = HParamValueError(key, f"{key} = {value!r}: expected {_type_name(hint)}, "
                                f"got {type(value).__name__}")
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        for arm in args:
            try:
                return coerce(key, value, arm)
            except HParamValueError:
                continue
        raise bad
    if hint is type(None):
        if value is None:
            return None
        raise bad
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise bad
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise bad
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise bad
    if hint is str:
        if isinstance(value, str):
            return value
        raise bad
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise bad
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise bad
            arms = list(args)
        else:
            arms = [args[0] if args else Any] * len(value)
        try:
            items = [coerce(key, v, a) for v, a in zip(value, arms, strict=True)]
        except HParamValueError:
            raise bad from None
        return tuple(items) if origin is tuple else items
    raise bad  # pragma: no cover - an annotation this checker does not know


def validate_config(cfg: Any) -> None:
    """Type- and range-check every field of the dataclass `cfg` in place (from `__post_init__`).

    Per field, in declaration order: an "auto" value of a field listed in the class's `AUTO` table
    is replaced by `AUTO[field](cfg)` (earlier fields are already checked then); the value is
    coerced to its annotation (`coerce`); a float must be finite; `RULES[field]` must hold. Then
    each `(a, op, b)` of `CROSS_RULES` (op ">=" or ">") must hold between two fields.
    """
    cls = type(cfg)
    hints = typing.get_type_hints(cls)
    rules: Mapping[str, Rule] = getattr(cls, "RULES", {})
    auto: Mapping[str, Any] = getattr(cls, "AUTO", {})
    names = [f.name for f in dataclasses.fields(cls)]
    assert set(rules) | set(auto) <= set(names), f"{cls.__name__}: a rule for no field"
    for name in names:
        value = getattr(cfg, name)
        if name in auto and value == "auto":
            value = auto[name](cfg)
        value = coerce(name, value, hints[name])
        if isinstance(value, float) and not math.isfinite(value):
            raise HParamValueError(name, f"{name} = {value!r} is not allowed: must be finite")
        if name in rules:
            rules[name].check(name, value)
        object.__setattr__(cfg, name, value)  # frozen dataclasses too: the coerced value is kept
    for a, op, b in getattr(cls, "CROSS_RULES", ()):
        va, vb = getattr(cfg, a), getattr(cfg, b)
        if not (va >= vb if op == ">=" else va > vb):
            raise HParamValueError(a, f"{a} = {va!r} is not allowed: must be {op} {b} = {vb!r}")


def parse_set(text: str) -> tuple[str, Any]:
    """`key=value` -> (key, value), the value read as TOML: `hidden=[64, 64]`, `utd=0.5`,
    `autotune=false`, `update_order="sac_core"`. A bare word that is not TOML is taken as a string
    (`update_order=sac_core`); the config's type check then refuses it where a number is expected
    (`utd=abc`)."""
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key:
        raise HParamError(f"override {text!r} is not key=value (use --set key=value, a TOML value)")
    try:
        return key, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return key, raw


def parse_sets(items: Iterable[str] | Mapping[str, Any]) -> dict[str, Any]:
    """Several `--set` strings (or an already parsed mapping) -> dict; a later key wins."""
    if isinstance(items, Mapping):
        return dict(items)
    return dict(parse_set(item) for item in items)


def check_overrides(cls: type, overrides: Mapping[str, Any], label: str) -> dict[str, Any]:
    """Keys must be fields of the config dataclass `cls`, values of the field's type (coerced)."""
    hints = typing.get_type_hints(cls)
    fields = sorted(f.name for f in dataclasses.fields(cls))
    out = {}
    for key, value in overrides.items():
        if key not in hints or key not in fields:
            raise HParamValueError(
                key, f"unknown {label} hyperparameter {key!r} (allowed: {fields})")
        out[key] = value if value == "auto" and key in getattr(cls, "AUTO", {}) else coerce(
            key, value, hints[key])
    return out


def load_presets(name: str) -> dict[str, dict[str, Any]]:
    """The `[presets.<preset>]` tables of `baselines/<name>.toml`: preset name -> {key: value}."""
    path = baselines_dir() / f"{name}.toml"
    try:
        presets = tomllib.loads(path.read_text()).get(PRESETS_TABLE, {})
    except (FileNotFoundError, tomllib.TOMLDecodeError):
        return {}  # load_hparams reports these
    if not isinstance(presets, dict) or not all(isinstance(p, dict) for p in presets.values()):
        raise HParamError(f"{path}: [{PRESETS_TABLE}] must hold tables [{PRESETS_TABLE}.<name>]")
    return presets


def build_config(cls: type, toml: str, overrides: Mapping[str, Any] | None = None,
                 preset: str | None = None, *, label: str | None = None) -> Any:
    """`cls` from `baselines/<toml>.toml`, then the values of `[presets.<preset>]`, then overrides.

    Every key is checked against the fields of `cls` and every value's type and range by the class's
    `validate_config`; an error says where the bad value came from (the file, the preset or --set).
    """
    label = label or toml
    path = baselines_dir() / f"{toml}.toml"
    keys = {f.name for f in dataclasses.fields(cls)}
    values = load_hparams(toml, allowed=keys)
    missing = sorted(keys - set(values))
    if missing:
        raise HParamError(f"{path}: missing keys {missing}")
    origin = dict.fromkeys(values, str(path))
    if preset is not None:
        presets = load_presets(toml)
        if preset not in presets:
            raise HParamError(f"unknown {label} preset {preset!r}; {path} defines "
                              f"{sorted(presets) if presets else 'none'}")
        table = presets[preset]
        unknown = sorted(set(table) - keys)
        if unknown:
            raise HParamError(f"{path}: preset {preset!r} has unknown keys {unknown} "
                              f"(allowed: {sorted(keys)})")
        values.update(table)
        origin.update(dict.fromkeys(table, f"{path} [{PRESETS_TABLE}.{preset}]"))
    checked = check_overrides(cls, overrides or {}, label)
    values.update(checked)
    origin.update(dict.fromkeys(checked, "--set"))
    try:
        return cls(**values)
    except HParamValueError as e:
        raise HParamValueError(e.key, f"{origin.get(e.key, label)}: {e}") from None


def preset_names(toml: str) -> list[str]:
    return sorted(load_presets(toml))


__all__ = ["HParamError", "HParamValueError", "Rule", "at_least", "baselines_dir", "build_config",
           "check_overrides", "coerce", "interval", "load_hparams", "load_presets", "one_of",
           "parse_set", "parse_sets", "positive", "validate_config"]
