"""Task configuration: one TOML file per task, plus keyword overrides.

The built-in tasks are the package's `tasks/*.toml`. More folders join the same registry through
`add_task_folder(folder)` or the `SOCNAV_MJ_TASKS` environment variable (folders separated by
`os.pathsep`), so adding a task is writing one TOML file; `socnav_mj.register_tasks` also gives
the new tasks their gymnasium ids.

Every key and value is checked at load against one schema: `SCHEMA` for the task's own keys,
and the field types of `RewardConfig` and `CorridorFlow` plus a range table for each. An unknown
key, a value of the wrong type or out of range raises `TaskConfigError` naming the file, the key
and what is allowed, so a typo never silently falls back to a default and a bad value never
surfaces mid-episode (an infinite speed that stalls the robot, a string penalty that breaks the
first reward). Keyword overrides go through the same checks.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import re
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from socnav_mj._paths import TASKS_DIR
from socnav_mj.crowd.pedestrians import CROWD_MODELS
from socnav_mj.crowd.scenarios import LAYOUTS, CorridorFlow
from socnav_mj.rewards import CONVENTIONS, RewardConfig


class TaskConfigError(ValueError):
    """A task file or override that cannot be used."""


#: environment variable naming extra task folders (separated by os.pathsep)
TASKS_ENV = "SOCNAV_MJ_TASKS"


@dataclass
class TaskConfig:
    name: str
    description: str
    scenario: dict[str, Any]
    crowd: dict[str, Any]
    robot: str
    radius: float
    max_speed: float
    reward: RewardConfig
    control_dt: float
    time_limit: float
    dynamics: str | None = None
    source: str = ""
    extras: dict[str, Any] = field(default_factory=dict)
    #: pedestrian radius [m] ([crowd] pedestrian_radius; CrowdNav's 0.3)
    pedestrian_radius: float = 0.3
    #: pedestrians' preferred speed [m/s] ([crowd] pedestrian_speed; CrowdNav's v_pref = 1)
    pedestrian_speed: float = 1.0
    #: the N of the gymnasium id `socnav_mj/<name>-vN`
    version: int = 0

    @property
    def num_pedestrians(self) -> int:
        return int(self.scenario["num_pedestrians"])

    @property
    def max_steps(self) -> int:
        return int(round(self.time_limit / self.control_dt))

    @property
    def env_id(self) -> str:
        return env_id(self.name, self.version)


def env_id(name: str, version: int = 0) -> str:
    """The gymnasium id of a task."""
    return f"socnav_mj/{name}-v{version}"


# -- the schema ---------------------------------------------------------------------------------
_INF = math.inf


@dataclass(frozen=True)
class Spec:
    """The allowed type and range of one task value.

    `kind` is bool, int, float or str. Numbers must be finite and lie in [low, high] (an open
    end when `low_open` / `high_open`); an int is accepted where a float is expected, a bool
    never stands in for a number. A str may be limited to `choices` or to a `pattern`.
    """

    kind: type
    low: float = -_INF
    high: float = _INF
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    noun: str = ""  # "unknown <noun> 'x'" when `choices` do not match
    pattern: str = ""

    def describe(self) -> str:
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            if self.choices:
                return f"one of {list(self.choices)}"
            return f"a string matching {self.pattern}" if self.pattern else "a string"
        text = "an integer" if self.kind is int else "a finite number"
        bounds = []
        if self.low > -_INF:
            bounds.append(f"{'>' if self.low_open else '>='} {self.low:g}")
        if self.high < _INF:
            bounds.append(f"{'<' if self.high_open else '<='} {self.high:g}")
        return " ".join([text, " and ".join(bounds)]) if bounds else text

    def convert(self, value: Any) -> Any:
        """`value` as `kind`, or ValueError saying what is allowed."""
        if self.kind is bool:
            if type(value).__name__ in ("bool", "bool_"):
                return bool(value)
            raise ValueError(f"must be {self.describe()}")
        if self.kind is str:
            if not isinstance(value, str):
                raise ValueError(f"must be {self.describe()}")
            if self.choices and value not in self.choices:
                raise ValueError(
                    f"unknown {self.noun or 'value'} {value!r}; choose one of {list(self.choices)}"
                )
            if self.pattern and not re.fullmatch(self.pattern, value):
                raise ValueError(f"must be {self.describe()}")
            return value
        wanted = numbers.Integral if self.kind is int else numbers.Real
        if isinstance(value, bool) or not isinstance(value, wanted):
            raise ValueError(f"must be {self.describe()}, got a {type(value).__name__}")
        number = self.kind(value)
        below = number <= self.low if self.low_open else number < self.low
        above = number >= self.high if self.high_open else number > self.high
        if not math.isfinite(number) or below or above:
            raise ValueError(f"must be {self.describe()}")
        return number


def _real(low: float = -_INF, high: float = _INF, *, low_open: bool = False,
          high_open: bool = False) -> Spec:
    return Spec(float, low, high, low_open, high_open)


_POSITIVE = _real(0.0, low_open=True)
_NON_NEGATIVE = _real(0.0)
_COUNT = Spec(int, 0)

#: "batched" (v0 layouts) or "crowdnav" (CrowdNav's exact draws: seed 1000 + k is its test case k)
_LAYOUT = Spec(str, choices=LAYOUTS, noun="scenario layout")

#: scenario keys per kind (`num_pedestrians` is required; the others default to the generator's)
SCENARIO_SCHEMA: dict[str, dict[str, Spec]] = {
    "circle": {"num_pedestrians": _COUNT, "radius": _POSITIVE, "noise": _NON_NEGATIVE,
               "layout": _LAYOUT},
    "square": {"num_pedestrians": _COUNT, "width": _POSITIVE, "layout": _LAYOUT},
    "corridor": {"num_pedestrians": _COUNT},  # plus the [scenario.flow] table
}

#: ranges of the `CorridorFlow` fields; their types come from the dataclass
FLOW_RANGES: dict[str, Spec] = {
    "half_length": _POSITIVE,
    "lateral_spread": _NON_NEGATIVE,
    "arrive_tolerance": _POSITIVE,
    "min_gap": _NON_NEGATIVE,
    "entry_attempts": Spec(int, 1),
}

#: ranges of the `RewardConfig` fields; their types come from the dataclass
REWARD_RANGES: dict[str, Spec] = {
    "collision_penalty": _real(high=0.0),
    "discomfort_distance": _NON_NEGATIVE,
    "discomfort_factor": _NON_NEGATIVE,
    "success_reward": _NON_NEGATIVE,
    "convention": Spec(str, choices=CONVENTIONS, noun="convention"),
    "convention_penalty": _real(high=0.0),
    "area_half_width": _POSITIVE,
    "passing_longitudinal": _POSITIVE,
    "passing_lateral": _POSITIVE,
}


def _dataclass_specs(cls: type, ranges: dict[str, Spec]) -> dict[str, Spec]:
    """One Spec per dataclass field: the range table's, with the field's own type.

    Every field needs a range entry, so a field added to the dataclass cannot go unchecked.
    """
    hints = typing.get_type_hints(cls)
    specs = {}
    for f in dataclasses.fields(cls):
        if f.name not in ranges:
            raise AssertionError(f"{cls.__name__}.{f.name} has no entry in its range table")
        specs[f.name] = dataclasses.replace(ranges[f.name], kind=hints[f.name])
    return specs


FLOW_SCHEMA = _dataclass_specs(CorridorFlow, FLOW_RANGES)
REWARD_SCHEMA = _dataclass_specs(RewardConfig, REWARD_RANGES)


def _robot_names() -> tuple[str, ...]:
    from socnav_mj.robots import ROBOTS

    return tuple(sorted(ROBOTS))


#: the task's own sections and keys (besides [scenario], [scenario.flow] and [reward])
SCHEMA: dict[str, dict[str, Spec]] = {
    "top level": {
        # a gymnasium id is socnav_mj/<name>-v<version>: no '/', '-' or spaces in the name
        "name": Spec(str, pattern=r"[A-Za-z][A-Za-z0-9_]*"),
        "description": Spec(str),
        "version": _COUNT,
    },
    "crowd": {
        "model": Spec(str, choices=CROWD_MODELS, noun="crowd model"),
        "robot_visible": Spec(bool),
        "pedestrian_radius": _POSITIVE,
        "pedestrian_speed": _POSITIVE,
    },
    "robot": {
        "name": Spec(str, choices=_robot_names(), noun="robot"),
        "radius": _POSITIVE,
        "max_speed": _POSITIVE,
        "dynamics": Spec(str),
    },
    "time": {"control_dt": _POSITIVE, "time_limit": _POSITIVE},
}

#: defaults of the optional keys
DEFAULTS: dict[tuple[str, str], Any] = {
    ("top level", "description"): "",
    ("top level", "version"): 0,
    ("crowd", "model"): "orca",
    ("crowd", "robot_visible"): False,
    ("crowd", "pedestrian_radius"): 0.3,
    ("crowd", "pedestrian_speed"): 1.0,
    ("robot", "name"): "mecanum",
    ("robot", "radius"): 0.3,
    ("robot", "max_speed"): 1.0,
    ("robot", "dynamics"): None,
    ("time", "control_dt"): 0.25,
    ("time", "time_limit"): 30.0,
}

_REQUIRED_SECTIONS = ("scenario", "crowd", "robot", "reward", "time")

#: keyword overrides accepted by `suite.load` and `gymnasium.make`, and the key each replaces
OVERRIDE_KEYS: dict[str, tuple[str, str]] = {
    "robot": ("robot", "name"),
    "dynamics": ("robot", "dynamics"),
    "crowd": ("crowd", "model"),
    "num_pedestrians": ("scenario", "num_pedestrians"),
    "robot_visible": ("crowd", "robot_visible"),
    "max_speed": ("robot", "max_speed"),
    "pedestrian_speed": ("crowd", "pedestrian_speed"),
}
OVERRIDES = tuple(OVERRIDE_KEYS)


def _check(source: str, where: str, value: Any, spec: Spec) -> Any:
    """`spec.convert(value)`, with an error naming the file and the key."""
    try:
        return spec.convert(value)
    except ValueError as exc:
        raise TaskConfigError(f"{source}: {where} = {value!r}: {exc}") from None


def _check_keys(path: str, section: str, got: dict, allowed) -> None:
    unknown = sorted(set(got) - set(allowed))
    if unknown:
        raise TaskConfigError(
            f"{path}: unknown key(s) {unknown} in [{section}]; allowed: {sorted(allowed)}"
        )


def _table(source: str, raw: dict[str, Any], section: str) -> dict[str, Any]:
    if section not in raw:
        raise TaskConfigError(f"{source}: missing [{section}]")
    table = raw[section]
    if not isinstance(table, dict):
        raise TaskConfigError(f"{source}: {section} must be a [{section}] table, got {table!r}")
    return table


def _check_table(source: str, section: str, table: dict[str, Any],
                 specs: dict[str, Spec]) -> dict[str, Any]:
    """Every key known and every value converted; defaults filled in."""
    _check_keys(source, section, table, specs)
    label = "" if section == "top level" else f"[{section}] "
    out = {key: _check(source, f"{label}{key}", value, specs[key]) for key, value in table.items()}
    for key in specs:
        if key not in out and (section, key) in DEFAULTS:
            out[key] = DEFAULTS[section, key]
    return out


def _check_scenario(source: str, scenario: dict[str, Any]) -> dict[str, Any]:
    kinds = tuple(SCENARIO_SCHEMA)
    kind = _check(source, "[scenario] kind", scenario.get("kind"),
                  Spec(str, choices=kinds, noun="scenario kind"))
    specs = SCENARIO_SCHEMA[kind]
    allowed = {"kind", *specs, *(("flow",) if kind == "corridor" else ())}
    _check_keys(source, "scenario", scenario, allowed)
    if "num_pedestrians" not in scenario:
        raise TaskConfigError(f"{source}: missing num_pedestrians in [scenario]")
    out: dict[str, Any] = {"kind": kind}
    for key, value in scenario.items():
        if key == "flow":
            if not isinstance(value, dict):
                raise TaskConfigError(f"{source}: [scenario.flow] must be a table, got {value!r}")
            out["flow"] = _check_table(source, "scenario.flow", value, FLOW_SCHEMA)
        elif key != "kind":
            out[key] = _check(source, f"[scenario] {key}", value, specs[key])
    return out


def _check_dynamics(source: str, where: str, dynamics: str | None) -> None:
    """Every profile named in an 'a+b' dynamics spec must exist."""
    if dynamics in (None, ""):
        return
    from socnav_mj.robots.dynamics import available_profiles

    profiles = available_profiles()
    for part in dynamics.split("+"):
        if part not in profiles:
            raise TaskConfigError(
                f"{source}: {where} = {dynamics!r}: unknown dynamics profile {part!r}; "
                f"available: {profiles}"
            )


# -- the task registry --------------------------------------------------------------------------
_EXTRA_FOLDERS: list[Path] = []


def add_task_folder(folder: str | Path) -> None:
    """Add a folder of task TOMLs to the registry (`task_files`, `load_config` by name)."""
    path = Path(folder).expanduser().resolve()
    if not path.is_dir():
        raise TaskConfigError(f"task folder {folder} is not a folder")
    if path in _EXTRA_FOLDERS or path == TASKS_DIR.resolve():
        return
    _EXTRA_FOLDERS.append(path)
    try:
        task_entries()  # fail now on a broken file or a name clash, not at the next load
    except TaskConfigError:
        _EXTRA_FOLDERS.remove(path)
        raise


def task_folders() -> list[Path]:
    """The built-in folder, the `SOCNAV_MJ_TASKS` folders, then those added in this process."""
    folders = [TASKS_DIR.resolve()]
    for entry in os.environ.get(TASKS_ENV, "").split(os.pathsep):
        if not entry:
            continue
        path = Path(entry).expanduser().resolve()
        if not path.is_dir():
            raise TaskConfigError(f"{TASKS_ENV} names {entry!r}, which is not a folder")
        folders.append(path)
    folders += _EXTRA_FOLDERS
    return list(dict.fromkeys(folders))


def _read_header(path: Path) -> tuple[str, int]:
    name, version, _ = _read_versions(path)
    return name, version


def _read_versions(path: Path) -> tuple[str, int, dict[int, dict[str, Any]]]:
    """(name, newest version, {older version: its overrides}) of a task file."""
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise TaskConfigError(f"{path}: cannot read the task name ({exc})") from exc
    if "name" not in raw:
        raise TaskConfigError(f"{path}: cannot read the task name (no top-level name key)")
    specs = SCHEMA["top level"]
    name = _check(str(path), "name", raw["name"], specs["name"])
    version = _check(str(path), "version", raw.get("version", 0), specs["version"])
    return name, version, _older_versions(str(path), raw, version)


def _older_versions(source: str, raw: dict[str, Any], version: int) -> dict[int, dict[str, Any]]:
    """The `[versions]` table: `v<N> = { section = { key = value } }` for each older N that
    stays registered.

    A behaviour change is a new version, as in gymnasium: the TOML describes the newest one and
    each older version lists the keys that give back its behaviour, as a partial task table
    merged over the newest (`v0 = { crowd = { model = "orca_navground" } }`), so every versioned
    value goes through the same schema checks as the TOML itself.
    """
    table = raw.get("versions", {})
    if not isinstance(table, dict):
        raise TaskConfigError(f"{source}: versions must be a [versions] table, got {table!r}")
    out: dict[int, dict[str, Any]] = {}
    for key, patch in table.items():
        match = re.fullmatch(r"v(\d+)", key)
        if match is None or int(match[1]) >= version:
            raise TaskConfigError(
                f"{source}: [versions] {key}: must be v<N> with N below version ({version})")
        if not isinstance(patch, dict) or not patch:
            raise TaskConfigError(f"{source}: [versions] {key} must be a non-empty table")
        _check_keys(source, f"versions.{key}", patch, (*_REQUIRED_SECTIONS, "description"))
        out[int(match[1])] = patch
    return dict(sorted(out.items()))


def _merged(base: dict[str, Any], patch: dict[str, Any]) -> dict[str, Any]:
    """`base` with `patch` merged in, table by table."""
    out = dict(base)
    for key, value in patch.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def task_versions(name: str) -> list[int]:
    """Every registered version of a task (the older ones of its `[versions]` table, then the
    newest), oldest first."""
    path = resolve_task(name)
    _, version, older = _read_versions(path)
    return [*older, version]


def task_entries() -> dict[str, tuple[Path, int]]:
    """Task name -> (TOML file, version), over every task folder.

    Two files may not give the same name, not even differing only in case (names are looked up
    case-insensitively), so a user's task never silently shadows a built-in one.
    """
    entries: dict[str, tuple[Path, int]] = {}
    lower: dict[str, Path] = {}
    for folder in task_folders():
        for path in sorted(folder.glob("*.toml")):
            name, version = _read_header(path)
            if name.lower() in lower:
                raise TaskConfigError(
                    f"{path}: task name {name!r} is already taken by {lower[name.lower()]}"
                )
            lower[name.lower()] = path
            entries[name] = (path, version)
    return entries


def task_files() -> dict[str, Path]:
    """Task name -> TOML file, over every task folder."""
    return {name: path for name, (path, _) in task_entries().items()}


def resolve_task(name_or_path: str | Path) -> Path:
    """The TOML file of a task given by name, case-insensitively ('circle15'), by gymnasium id
    ('Circle15-v1', 'socnav_mj/Circle15-v0', any registered version) or by path."""
    return _resolve(name_or_path)[0]


def _resolve(name_or_path: str | Path) -> tuple[Path, int | None]:
    """(TOML file, the version asked for; None: the newest)."""
    path = Path(name_or_path)
    if path.suffix == ".toml":
        if path.is_file():
            return path, None
        raise TaskConfigError(f"task file {name_or_path} does not exist")
    entries = task_entries()
    text = str(name_or_path)
    if text in entries:
        return entries[text][0], None
    match = re.fullmatch(r"(?:socnav_mj/)?(?P<name>[^/]+?)(?:-v(?P<version>\d+))?", text)
    if match:
        by_lower = {name.lower(): (name, entry) for name, entry in entries.items()}
        found = by_lower.get(match["name"].lower())
        if found is not None:
            name, (file, version) = found
            if match["version"] is None or int(match["version"]) == version:
                return file, None
            older = _read_versions(file)[2]
            if int(match["version"]) in older:
                return file, int(match["version"])
            known = ", ".join(env_id(name, v) for v in [*older, version])
            raise TaskConfigError(
                f"unknown task {text!r}: {name} is at version {version} (registered: {known})"
            )
    raise TaskConfigError(f"unknown task {text!r}; known tasks: {sorted(entries)}")


# -- parsing and checking -----------------------------------------------------------------------
def parse_config(raw: dict[str, Any], source: str) -> TaskConfig:
    """Check a decoded TOML table against the schema and build the TaskConfig."""
    allowed = {*SCHEMA["top level"], *_REQUIRED_SECTIONS, "versions"}
    _check_keys(source, "top level", raw, allowed)
    if "name" not in raw:
        raise TaskConfigError(f"{source}: missing name")
    top = _check_table(
        source, "top level", {k: v for k, v in raw.items() if k in SCHEMA["top level"]},
        SCHEMA["top level"],
    )
    scenario = _check_scenario(source, _table(source, raw, "scenario"))
    crowd = _check_table(source, "crowd", _table(source, raw, "crowd"), SCHEMA["crowd"])
    robot = _check_table(source, "robot", _table(source, raw, "robot"), SCHEMA["robot"])
    time = _check_table(source, "time", _table(source, raw, "time"), SCHEMA["time"])
    reward_table = _table(source, raw, "reward")
    reward = _check_table(source, "reward", reward_table, REWARD_SCHEMA)
    _check_dynamics(source, "[robot] dynamics", robot["dynamics"])
    cfg = TaskConfig(
        name=top["name"],
        description=top["description"],
        version=top["version"],
        scenario=scenario,
        crowd={"model": crowd["model"], "robot_visible": crowd["robot_visible"]},
        pedestrian_radius=crowd["pedestrian_radius"],
        pedestrian_speed=crowd["pedestrian_speed"],
        robot=robot["name"],
        radius=robot["radius"],
        max_speed=robot["max_speed"],
        dynamics=robot["dynamics"],
        reward=RewardConfig(**{k: v for k, v in reward.items() if k in reward_table}),
        control_dt=time["control_dt"],
        time_limit=time["time_limit"],
        source=source,
    )
    validate(cfg)
    return cfg


def validate(cfg: TaskConfig) -> None:
    """Check a whole TaskConfig (also one edited in code) against the same schema.

    Besides each value's type and range, the time limit must hold at least one control step.
    """
    src = cfg.source or cfg.name
    scenario = _check_scenario(src, cfg.scenario)
    if scenario != cfg.scenario:  # ints given where floats are wanted: keep the checked values
        cfg.scenario.update(scenario)
    values = {
        ("crowd", "model"): cfg.crowd.get("model", "orca"),
        ("crowd", "robot_visible"): cfg.crowd.get("robot_visible", False),
        ("crowd", "pedestrian_radius"): cfg.pedestrian_radius,
        ("crowd", "pedestrian_speed"): cfg.pedestrian_speed,
        ("robot", "name"): cfg.robot,
        ("robot", "radius"): cfg.radius,
        ("robot", "max_speed"): cfg.max_speed,
        ("time", "control_dt"): cfg.control_dt,
        ("time", "time_limit"): cfg.time_limit,
    }
    _check_keys(src, "crowd", cfg.crowd, ("model", "robot_visible"))
    for (section, key), value in values.items():
        _check(src, f"[{section}] {key}", value, SCHEMA[section][key])
    if cfg.dynamics is not None:
        _check(src, "[robot] dynamics", cfg.dynamics, SCHEMA["robot"]["dynamics"])
        _check_dynamics(src, "[robot] dynamics", cfg.dynamics)
    for f in dataclasses.fields(RewardConfig):
        _check(src, f"[reward] {f.name}", getattr(cfg.reward, f.name), REWARD_SCHEMA[f.name])
    if cfg.time_limit < cfg.control_dt:
        raise TaskConfigError(
            f"{src}: [time] time_limit = {cfg.time_limit!r}: must be >= control_dt "
            f"({cfg.control_dt!r}), so an episode holds at least one step"
        )


def load_config(name_or_path: str | Path, **overrides: Any) -> TaskConfig:
    """Load a task by name ('Circle15', 'circle15': the newest version), gymnasium id
    ('Circle15-v0': that version) or TOML path, then apply keyword overrides.

    An older version is the newest TOML with its `[versions] v<N>` table merged in (the
    caller's overrides then apply), and carries its own version number."""
    path, version = _resolve(name_or_path)
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise TaskConfigError(f"{path}: broken TOML: {exc}") from exc
    cfg = parse_config(raw, str(path))
    older = _older_versions(str(path), raw, cfg.version)  # checked on every load
    if version is not None:
        raw = _merged({k: v for k, v in raw.items() if k != "versions"}, older[version])
        cfg = parse_config({**raw, "version": version}, str(path))
    return apply_overrides(cfg, **overrides)


def apply_overrides(cfg: TaskConfig, **overrides: Any) -> TaskConfig:
    """A copy of `cfg` with keyword overrides (None: keep the task's value), checked like TOML."""
    unknown = sorted(set(overrides) - set(OVERRIDES))
    if unknown:
        raise TaskConfigError(f"unknown override(s) {unknown}; allowed: {list(OVERRIDES)}")
    cfg = dataclasses.replace(
        cfg, scenario=dict(cfg.scenario), crowd=dict(cfg.crowd), source=cfg.source
    )
    src = cfg.source or cfg.name
    for key, value in overrides.items():
        if value is None:
            continue
        section, name = OVERRIDE_KEYS[key]
        if section == "scenario":
            spec = SCENARIO_SCHEMA[cfg.scenario["kind"]][name]
        else:
            spec = SCHEMA[section][name]
        where = f"override {key} ([{section}] {name})"
        value = _check(src, where, value, spec)
        if key == "robot":
            cfg.robot = value
        elif key == "dynamics":
            _check_dynamics(src, where, value)
            cfg.dynamics = value
        elif key == "crowd":
            cfg.crowd["model"] = value
        elif key == "num_pedestrians":
            cfg.scenario["num_pedestrians"] = value
        elif key == "robot_visible":
            cfg.crowd["robot_visible"] = value
        elif key == "max_speed":
            cfg.max_speed = value
        elif key == "pedestrian_speed":
            cfg.pedestrian_speed = value
    validate(cfg)
    return cfg
