"""The HITL settings: one dataclass per table of `baselines/hitl.toml`, strictly loaded.

Every number the HITL task, the safety layer, the drive-back and the stand-in use comes from here,
with its source in the TOML. A user's `--settings FILE` holds any subset of the same tables and
keys; it is laid over the shipped file, and an unknown table, key or a value of the wrong type
or range raises `HitlSettingsError` naming the file and the key. Each table's types and ranges are
checked the way the methods' hyperparameters are (`socnav_mj.algos.hparams`: the field's annotation,
finite floats, a `RULES` table of `Rule`s), so a value means the same and fails the same in both.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from socnav_mj._paths import BASELINES_DIR
from socnav_mj.algos.hparams import (
    COUNT,
    HParamValueError,
    Rule,
    at_least,
    one_of,
    positive,
    validate_config,
)

#: the shipped settings
DEFAULT_FILE = BASELINES_DIR / "hitl.toml"


class HitlSettingsError(ValueError):
    """A HITL settings file or value that cannot be used."""


class _Table:
    """A table of the settings: its fields are type- and range-checked whenever one is built (from
    a file, a record or `dataclasses.replace` in code), by the fields' annotations and `RULES`."""

    RULES: ClassVar[dict[str, Rule]] = {}

    def __post_init__(self) -> None:
        validate_config(self)  # also makes ints floats and lists tuples where the field says so


@dataclass(frozen=True)
class AreaSettings(_Table):
    """The allowed floor area and where the scaled scenario sits in it."""

    width: float = 6.0  # m, lateral (task x)
    length: float = 9.0  # m, along the route (task y)
    scale: float = 0.75  # scenario positions x scale
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the task's start pose in odom

    RULES: ClassVar[dict[str, Rule]] = {"width": positive(), "length": positive(), "scale": positive()}


@dataclass(frozen=True)
class CrowdSettings(_Table):
    """The virtual pedestrians."""

    pedestrian_speed: float | None = None  # m/s, their preferred speed; None: the task's (1 m/s)

    RULES: ClassVar[dict[str, Rule]] = {"pedestrian_speed": positive()}  # None passes a Rule


@dataclass(frozen=True)
class RobotSettings(_Table):
    """The physical base as the learner's side commands it."""

    max_speed: float = 0.5  # m/s
    heading_gain: float = 1.0  # 1/s
    max_yaw_rate: float = 0.5  # rad/s

    RULES: ClassVar[dict[str, Rule]] = {
        "max_speed": positive(), "heading_gain": at_least(0), "max_yaw_rate": positive()}


@dataclass(frozen=True)
class SafetySettings(_Table):
    """When the safety layer stops the base, and how it measures the stop."""

    stale_periods: float = 2.0  # odometry older than this many control periods is a fault
    check_interval: float = 0.02  # s, link clock
    stop_speed: float = 0.02  # m/s
    stop_timeout: float = 3.0  # s, link clock
    max_command_delay: float = 1.0  # control periods from a tick to its command (overrun)

    RULES: ClassVar[dict[str, Rule]] = {
        "stale_periods": positive(), "check_interval": positive(), "stop_speed": positive(),
        "stop_timeout": positive(), "max_command_delay": positive()}


@dataclass(frozen=True)
class ResetSettings(_Table):
    """The drive-back to the start pose between episodes."""

    period: float = 0.1
    gain: float = 1.0
    position_tolerance: float = 0.05
    yaw_tolerance: float = 0.05
    speed_tolerance: float = 0.02
    timeout: float = 60.0

    RULES: ClassVar[dict[str, Rule]] = {
        "period": positive(), "gain": positive(), "position_tolerance": positive(),
        "yaw_tolerance": positive(), "speed_tolerance": positive(), "timeout": positive()}


@dataclass(frozen=True)
class StandinSettings(_Table):
    """The stand-in base (`socnav_mj.hitl.sim.SimulatedBase`)."""

    dynamics: str = "hitl_base"
    firmware_rate: float = 50.0  # Hz
    odom_rate: float = 50.0  # Hz
    latency: float = 0.02  # s
    jitter: float = 0.005  # s
    pose_noise: float = 0.005  # m and rad
    watchdog: float = 0.5  # s

    RULES: ClassVar[dict[str, Rule]] = {
        "firmware_rate": positive(), "odom_rate": positive(), "latency": at_least(0),
        "jitter": at_least(0), "pose_noise": at_least(0), "watchdog": positive()}


@dataclass(frozen=True)
class ExperimentSettings(_Table):
    """The paper's HITL experiment (what `hitl adapt` defaults to)."""

    tasks: tuple[str, ...] = ("Corridor5KeepLeft", "Corridor5KeepRight")
    methods: tuple[str, ...] = ("dsrl", "policy_decorator")
    episodes: int = 500
    window: int = 50
    update_schedule: str = "episode"
    time_limit: float | None = None  # s; None: the task's (short episodes for smoke tests)

    RULES: ClassVar[dict[str, Rule]] = {
        "episodes": COUNT, "window": COUNT, "update_schedule": one_of("step", "episode"),
        "time_limit": positive()}


@dataclass(frozen=True)
class HitlSettings:
    """All HITL settings (`load_settings()` reads them from `baselines/hitl.toml`)."""

    area: AreaSettings = field(default_factory=AreaSettings)
    crowd: CrowdSettings = field(default_factory=CrowdSettings)
    robot: RobotSettings = field(default_factory=RobotSettings)
    safety: SafetySettings = field(default_factory=SafetySettings)
    reset: ResetSettings = field(default_factory=ResetSettings)
    standin: StandinSettings = field(default_factory=StandinSettings)
    experiment: ExperimentSettings = field(default_factory=ExperimentSettings)
    #: method name -> hyperparameter overrides over baselines/<method>.toml
    methods: dict[str, dict[str, Any]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (recorded in a run folder and compared on resume)."""
        return json_ready(dataclasses.asdict(self))


_TABLES: dict[str, type] = {
    "area": AreaSettings, "crowd": CrowdSettings, "robot": RobotSettings, "safety": SafetySettings,
    "reset": ResetSettings, "standin": StandinSettings, "experiment": ExperimentSettings,
}


def json_ready(obj: Any) -> Any:
    """Tuples as lists, recursively (what a JSON round trip gives back)."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    return obj


def _build(source: str, name: str, cls: type, table: Any, base: Any) -> Any:
    """`base` with the values of `table` (checked by `cls`'s `validate_config`), or HitlSettingsError."""
    if not isinstance(table, dict):
        raise HitlSettingsError(f"{source}: [{name}] must be a table")
    fields = sorted(f.name for f in dataclasses.fields(cls))
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise HitlSettingsError(f"{source}: unknown key(s) {unknown} in [{name}]; allowed: {fields}")
    try:
        return dataclasses.replace(base, **table)
    except HParamValueError as exc:
        raise HitlSettingsError(f"{source}: [{name}] {exc}") from None


def _apply(settings: HitlSettings, raw: dict[str, Any], source: str) -> HitlSettings:
    unknown = sorted(set(raw) - set(_TABLES) - {"methods"})
    if unknown:
        raise HitlSettingsError(
            f"{source}: unknown table(s) {unknown}; allowed: {sorted([*_TABLES, 'methods'])}")
    changes: dict[str, Any] = {}
    for name, cls in _TABLES.items():
        if name in raw:
            changes[name] = _build(source, name, cls, raw[name], getattr(settings, name))
    if "methods" in raw:
        methods = raw["methods"]
        if not isinstance(methods, dict) or not all(isinstance(v, dict) for v in methods.values()):
            raise HitlSettingsError(f"{source}: [methods.<name>] must be tables of overrides")
        merged = {k: dict(v) for k, v in settings.methods.items()}
        for method, table in methods.items():
            merged.setdefault(method, {}).update(table)
        changes["methods"] = merged
    return dataclasses.replace(settings, **changes)


def _read(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise HitlSettingsError(f"no HITL settings file {path}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise HitlSettingsError(f"{path}: invalid TOML: {exc}") from exc


def load_settings(path: str | Path | None = None) -> HitlSettings:
    """The shipped settings, with the tables of `path` (if given) laid over them."""
    settings = _apply(HitlSettings(), _read(DEFAULT_FILE), str(DEFAULT_FILE))
    if path is not None:
        settings = _apply(settings, _read(Path(path)), str(path))
    return settings


def from_dict(data: dict[str, Any]) -> HitlSettings:
    """Rebuild settings recorded by `HitlSettings.to_dict` (checked like a file)."""
    return _apply(HitlSettings(), data, "recorded settings")
