"""Roll out trained experts and keep their *successful* episodes as an imitation dataset.

The paper builds its base diffusion policy from 3 expert seeds × 5,000 Square30 episodes, keeping only
successful ones (Sec. V-B). Choices made here, and why:

- **Deterministic expert actions** (`act(obs, deterministic=True)`), as the paper does with its trained
  RL policies: SAC acts with tanh(mean); QSM drops its N(0, 0.1²) exploration noise, but its DDPM chain
  stays stochastic, so a QSM expert still shows several ways past a pedestrian, which is the point of
  diffusion experts. The expert's torch Generator is re-seeded at the start of every shard, so a shard
  (and hence the whole dataset) is a deterministic function of (expert file, seed, settings).
- **Case seeds** `COLLECT_SEED_OFFSET + seed·1e6 + i` (i = episode index): disjoint from validation
  (0..99), test (1000..1499) and the experts' own training episodes (2000 + S·1e6 + k). All experts of
  one collect see the *same* cases (paired), so per-expert success rates compare like with like and the
  pooled dataset holds different expert behaviours in the same situations.
- **A run folder, bounded memory, resumable, atomic**: `--out` is a run folder
  (socnav_mj.pipeline.run_folder: one writer, validated before the first write). Episodes run in
  `shard_size` blocks; each block's kept steps are written atomically to `<out>/parts/`, next to
  `<out>/manifest.json` (what the shards were made with, the run's checkpoint). `--resume` continues a
  killed collect from its finished shards (the manifest must match). The final `<out>/dataset.npz` is
  streamed shard by shard into a temporary zip (np.load-compatible) and `os.replace`d, so memory stays
  at one shard and the dataset is never half-written; the shards are then removed.
- **Lock-step lanes**: `num_envs` environments step together and the expert acts on the stacked batch
  (QSM/SAC are batched torch nets: ~5x more steps/s than one env at a time on one core). Experts that
  reject batches (e.g. the ORCA stand-in) are called once per lane. The lane schedule is deterministic.

Dataset format (`socnav_mj.dataset`, version 1), all arrays plain (np.load(allow_pickle=False)):
  per kept step (S rows): robot (S,5) f32, pedestrians (S,N,4) f32, mask (S,N) f32, action (S,2) f32,
      episode (S,) int32 = row of the episode table;
  per tried episode (E rows): ep_expert int16, ep_seed int64, ep_success/ep_collision/ep_timeout/ep_kept
      bool, ep_steps int32, ep_nav_time f32, ep_start int64 (first row in the step arrays, −1 if dropped);
  format, metadata (JSON string: task, robot, seed, experts with path/sha256/tried/kept, versions, ...).
`load_dataset` validates all of it and raises ValueError naming the problem.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import shutil
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from socnav_mj._paths import portable_path
from socnav_mj.argtypes import nonneg_int, positive_int
from socnav_mj.eval import TEST_SEEDS, VAL_SEEDS
from socnav_mj.eval.suites import COLLECT_SEED_OFFSET, COLLECT_SEED_STRIDE, collect_episode_seed
from socnav_mj.pipeline.common import (
    ConfigMismatchError,
    PipelineError,
    RunDirError,
    atomic_write,
    atomic_write_json,
    package_versions,
)
from socnav_mj.pipeline.run_folder import (
    LOCK_NAME,
    RunFolder,
    StopSignals,
    identity_diffs,
    stopped_exit,
)

try:
    from tqdm.auto import tqdm
except ImportError:  # pragma: no cover
    tqdm = None

DATASET_FORMAT = "socnav_mj.dataset"
DATASET_VERSION = 1
SEED_STRIDE = COLLECT_SEED_STRIDE
OBS_KEYS = ("robot", "pedestrians", "mask")
STEP_KEYS = ("robot", "pedestrians", "mask", "action", "episode")
EPISODE_KEYS = (
    "ep_expert", "ep_seed", "ep_success", "ep_collision", "ep_timeout", "ep_kept", "ep_steps",
    "ep_nav_time", "ep_start",
)  # fmt: skip
STEP_DTYPES = {"robot": np.float32, "pedestrians": np.float32, "mask": np.float32,
               "action": np.float32, "episode": np.int32}  # fmt: skip
EPISODE_DTYPES = {"ep_expert": np.int16, "ep_seed": np.int64, "ep_success": np.bool_,
                  "ep_collision": np.bool_, "ep_timeout": np.bool_, "ep_kept": np.bool_,
                  "ep_steps": np.int32, "ep_nav_time": np.float32, "ep_start": np.int64}  # fmt: skip
REFERENCE_PREFIX = "ref:"
DATASET_NAME = "dataset.npz"  # the dataset in a collect run folder
MANIFEST_NAME = "manifest.json"  # the collect's checkpoint: a resume must match it
PARTS_NAME = "parts"  # finished shards while the collect runs
#: what makes up a collect run folder's data (a fresh start into a folder holding any of it is refused)
COLLECT_DATA = (DATASET_NAME, MANIFEST_NAME, PARTS_NAME)


def dataset_path(path: str | Path) -> Path:
    """The dataset file behind `path`: a collect run folder's dataset.npz, or `path` itself.

    Lets every reader take the folder `collect --out` was given as well as the file.
    """
    path = Path(path)
    if not path.is_dir():
        return path
    if not (path / DATASET_NAME).is_file():
        why = ("its collect has not finished (resume it with `socnav-mj collect ... --resume`)"
               if (path / MANIFEST_NAME).is_file() else "it is not a collect run folder")
        raise FileNotFoundError(f"dataset not found: {path} holds no {DATASET_NAME}; {why}")
    return path / DATASET_NAME


collect_seed = collect_episode_seed  # the formula lives with every other seed namespace (eval.suites)


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------------- experts
@dataclass
class Expert:
    """A policy to roll out plus what identifies it in the dataset's metadata."""

    policy: Any
    path: str
    sha256: str | None
    kind: str  # "expert" (a pretrain checkpoint) | "reference" (test stand-in) | "object"
    algo: str | None = None
    _takes_deterministic: bool = field(default=False, init=False, repr=False)
    _batched: bool | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        try:
            params = inspect.signature(self.policy.act).parameters
        except (TypeError, ValueError):  # pragma: no cover - builtins
            params = {}
        self._takes_deterministic = "deterministic" in params

    def info(self) -> dict[str, Any]:
        return {"path": self.path, "sha256": self.sha256, "kind": self.kind, "algo": self.algo}

    def seed(self, value: int) -> str:
        """Re-seed the expert's sampling RNG (its own Generator if it has one, else torch's global)."""
        for owner in (self.policy, getattr(self.policy, "agent", None)):
            gen = getattr(owner, "generator", None)
            if isinstance(gen, torch.Generator):
                gen.manual_seed(value)
                return "expert generator"
        torch.manual_seed(value)
        return "torch global"

    def reset(self) -> None:
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset()

    def _act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        if self._takes_deterministic:
            return np.asarray(self.policy.act(obs, deterministic=True), dtype=np.float32)
        return np.asarray(self.policy.act(obs), dtype=np.float32)

    def act_many(self, observations: Sequence[Mapping[str, np.ndarray]]) -> np.ndarray:
        """Actions (L, A) for L observations: one batched call when the expert accepts batches."""
        if self._batched is not False and len(observations) > 1:
            stacked = {k: np.stack([o[k] for o in observations]) for k in OBS_KEYS}
            try:
                out = self._act(stacked)
            except Exception:  # a single-observation policy (e.g. ORCA) rejects the batch
                out = None
            if out is not None and out.ndim == 2 and out.shape[0] == len(observations):
                self._batched = True
                return out
            self._batched = False
        return np.stack([self._act(o).reshape(-1) for o in observations])


def resolve_expert(spec: str, env: Any = None) -> Expert:
    """An expert from a CLI spec: a pretrain `expert.pt` (or its run directory), or `ref:orca`.

    `ref:NAME` wraps a reference policy (socnav_mj.policies.make_policy) as a *stand-in* expert for tests
    and smoke runs; the dataset's metadata records kind="reference" so it cannot pass for a real one.
    """
    if spec.startswith(REFERENCE_PREFIX):
        from socnav_mj.policies import make_policy

        name = spec[len(REFERENCE_PREFIX):]
        return Expert(make_policy(name, env), spec, None, "reference", algo=name)
    path = Path(spec)
    if path.is_dir():
        path = path / "expert.pt"
    if not path.is_file():
        raise FileNotFoundError(f"expert checkpoint not found: {path}")
    try:
        from socnav_mj.pipeline.pretrain import load_expert
    except ImportError as exc:
        raise PipelineError(
            f"cannot load expert {path}: socnav_mj.pipeline.pretrain (load_expert) is not importable "
            f"({exc}); use `ref:orca` as a stand-in for smoke tests"
        ) from exc
    policy = load_expert(path)
    return Expert(policy, portable_path(path), sha256_file(path), "expert",
                  algo=getattr(policy, "algo", None))


# ---------------------------------------------------------------------------------- rollouts
@dataclass
class EpisodeRecord:
    index: int
    seed: int
    success: bool
    collision: bool
    timeout: bool
    steps: int
    nav_time: float
    obs: dict[str, np.ndarray] | None  # stacked (T, ...) arrays, only for kept episodes
    actions: np.ndarray | None  # (T, A)


def rollout_lanes(
    envs: Sequence[Any], expert: Expert, seeds: Sequence[int], keep: Callable[[dict], bool],
    on_episode: Callable[[EpisodeRecord], None] | None = None,
) -> list[EpisodeRecord]:
    """Run one episode per seed on lock-stepped `envs`; returns records in seed order.

    A lane picks the next seed from the queue when its episode ends, so the schedule (and the order of
    the expert's RNG draws) depends only on `seeds` and len(envs). Steps of episodes that `keep` rejects
    are dropped as soon as the episode ends, so memory holds at most the current shard's kept steps.
    """
    queue = list(enumerate(seeds))[::-1]
    records: dict[int, EpisodeRecord] = {}
    lanes: dict[int, dict[str, Any]] = {}

    def start(lane: int) -> None:
        idx, s = queue.pop()
        obs, _ = envs[lane].reset(seed=int(s))
        expert.reset()
        lanes[lane] = {"idx": idx, "seed": int(s), "obs": obs, "hist": [], "acts": []}

    for lane in range(min(len(envs), len(seeds))):
        start(lane)
    while lanes:
        order = sorted(lanes)
        actions = expert.act_many([lanes[lane]["obs"] for lane in order])
        actions = np.clip(actions, -1.0, 1.0).astype(np.float32)
        for lane, action in zip(order, actions, strict=True):
            st = lanes[lane]
            st["hist"].append(st["obs"])
            st["acts"].append(action)
            obs, _, terminated, truncated, info = envs[lane].step(action)
            st["obs"] = obs
            if not (terminated or truncated):
                continue
            ok = keep(info)
            rec = EpisodeRecord(
                index=st["idx"], seed=st["seed"], success=bool(info["is_success"]),
                collision=bool(info["collision"]), timeout=bool(info["timeout"]),
                steps=len(st["acts"]), nav_time=float(info["nav_time"]),
                obs={k: np.stack([o[k] for o in st["hist"]]).astype(np.float32) for k in OBS_KEYS}
                if ok else None,
                actions=np.stack(st["acts"]) if ok else None,
            )  # fmt: skip
            records[rec.index] = rec
            if on_episode is not None:
                on_episode(rec)
            del lanes[lane]
            if queue:
                start(lane)
    return [records[i] for i in range(len(seeds))]


def _is_success(info: dict) -> bool:
    return bool(info["is_success"])


# ---------------------------------------------------------------------------------- npz streaming
def _shard_arrays(records: Sequence[EpisodeRecord], expert_idx: int, n_slots: int, row0: int,
                  ep0: int) -> dict[str, np.ndarray]:
    """Step and episode-table arrays of one shard; `row0`/`ep0` are its global offsets."""
    kept = [r for r in records if r.obs is not None]
    steps = sum(r.steps for r in kept)
    out: dict[str, np.ndarray] = {
        "robot": np.zeros((steps, 5), np.float32),
        "pedestrians": np.zeros((steps, n_slots, 4), np.float32),
        "mask": np.zeros((steps, n_slots), np.float32),
        "action": np.zeros((steps, 2), np.float32),
        "episode": np.zeros(steps, np.int32),
    }
    starts = np.full(len(records), -1, np.int64)
    row = 0
    for j, r in enumerate(records):
        if r.obs is None:
            continue
        sl = slice(row, row + r.steps)
        for k in OBS_KEYS:
            out[k][sl] = r.obs[k]
        out["action"][sl] = r.actions
        out["episode"][sl] = ep0 + j
        starts[j] = row0 + row
        row += r.steps
    out.update({
        "ep_expert": np.full(len(records), expert_idx, np.int16),
        "ep_seed": np.array([r.seed for r in records], np.int64),
        "ep_success": np.array([r.success for r in records], np.bool_),
        "ep_collision": np.array([r.collision for r in records], np.bool_),
        "ep_timeout": np.array([r.timeout for r in records], np.bool_),
        "ep_kept": np.array([r.obs is not None for r in records], np.bool_),
        "ep_steps": np.array([r.steps for r in records], np.int32),
        "ep_nav_time": np.array([r.nav_time for r in records], np.float32),
        "ep_start": starts,
    })  # fmt: skip
    return out


def _atomic_savez(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    # a file object, not a name: savez would append ".npz" to a name
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def _stream_npz(path: Path, keys_shapes: Mapping[str, tuple[np.dtype, tuple[int, ...]]],
                chunks: Callable[[str], Any], scalars: Mapping[str, np.ndarray]) -> None:
    """Write an np.load-compatible .npz one member at a time from `chunks(key)` (atomic replace)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
            for key, value in scalars.items():
                with zf.open(f"{key}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, value, allow_pickle=False)
            for key, (dtype, shape) in keys_shapes.items():
                header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                          "fortran_order": False, "shape": shape}  # fmt: skip
                with zf.open(f"{key}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array_header_2_0(f, header)
                    written = 0
                    for chunk in chunks(key):
                        chunk = np.ascontiguousarray(chunk, dtype=dtype)
                        f.write(chunk.tobytes())
                        written += chunk.shape[0]
                    if written != shape[0]:
                        raise RuntimeError(f"{key}: wrote {written} rows, header says {shape[0]}")
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------------------------- collect
@dataclass(frozen=True)
class CollectSpec:
    """Everything that defines a dataset (the resume manifest must match it)."""

    task: str = "Square30"
    robot: str = "holonomic"
    episodes: int = 5000  # per expert (paper: 5,000)
    seed: int = 0
    num_envs: int = 8
    shard_size: int = 64
    num_pedestrians: int | None = None  # task override (tests use a small crowd)

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.num_envs < 1 or self.shard_size < 1:
            raise ValueError("num_envs and shard_size must be >= 1")
        object.__setattr__(self, "task", normalize_task(self.task))  # the manifest's one name
        last = collect_seed(self.seed, self.episodes - 1)
        first = collect_seed(self.seed, 0)
        reserved = set(VAL_SEEDS) | set(TEST_SEEDS)
        if any(first <= s <= last for s in (min(reserved), max(reserved))):  # pragma: no cover
            raise ValueError("collection seeds overlap the evaluation suites")


def normalize_task(task: str) -> str:
    """Any spelling `load_config` takes -> the one recorded, versioned name (`canonical_task`), so a
    resume spelled differently is the same run; an unknown task is a one-line ValueError."""
    from socnav_mj.tasknames import canonical_task

    return canonical_task(task)


def _env_factory(spec: CollectSpec) -> Callable[[], Any]:
    from socnav_mj.gym import SocNavEnv

    task = normalize_task(spec.task)
    kwargs: dict[str, Any] = {"robot": spec.robot}
    if spec.num_pedestrians is not None:
        kwargs["num_pedestrians"] = spec.num_pedestrians
    return lambda: SocNavEnv(task=task, **kwargs)


def collect(
    experts: Sequence[Expert],
    out: str | Path,
    spec: CollectSpec,
    *,
    progress: bool = True,
    resume: bool = False,
    force: bool = False,
    keep_parts: bool = False,
    command: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Collect `spec.episodes` episodes per expert into the run folder `out`; returns the summary.

    The dataset is `<out>/dataset.npz`. The folder is locked for the whole call, so a second collect
    into it is refused at once. As for every run folder, a fresh start into a folder holding a collect
    is refused, and so is `resume` without `<out>/manifest.json`; `resume` reuses the finished shards
    in `<out>/parts/` (the manifest must match the request) and reports a finished identical collect
    instead of redoing it. `force` discards the folder's dataset and shards and starts afresh.
    SIGTERM/SIGINT stop after the shard in progress is written (the summary then has
    `stopped_by_signal` and no dataset is merged yet).
    """
    folder = RunFolder(out, checkpoint=MANIFEST_NAME, data_names=COLLECT_DATA)
    try:
        return _collect(experts, out, spec, folder, progress=progress, resume=resume, force=force,
                        keep_parts=keep_parts, command=command)
    finally:
        folder.release()


def _collect(
    experts: Sequence[Expert],
    out: Path,
    spec: CollectSpec,
    folder: RunFolder,
    *,
    progress: bool,
    resume: bool,
    force: bool,
    keep_parts: bool,
    command: Sequence[str] | None,
) -> dict[str, Any]:
    """`collect` with an unlocked `folder`, which it locks once the arguments are validated."""
    if not experts:
        raise ValueError("collect needs at least one expert")
    run = folder.path
    if run.suffix == ".npz":  # the former form of --out: a dataset file
        raise ValueError(f"--out is the collect's run folder (it gets {DATASET_NAME}), not a dataset "
                         f"file: got {run}; drop the .npz")
    manifest = {"format": DATASET_FORMAT, "version": DATASET_VERSION, "spec": spec.__dict__,
                "experts": [e.info() for e in experts]}  # fmt: skip
    manifest = json.loads(json.dumps(manifest))
    make_env = _env_factory(spec)
    probe = make_env()  # a bad task or robot fails here, before the run folder is created
    n_slots = int(probe.observation_space["mask"].shape[0])
    probe.close()
    folder.acquire()
    out, parts, man_path = run / DATASET_NAME, run / PARTS_NAME, folder.checkpoint_path
    foreign = sorted(p.name for p in run.iterdir() if p.name not in (LOCK_NAME, *COLLECT_DATA))
    if foreign:  # e.g. another command's run folder: never mix, not even with --force
        raise RunDirError(f"{run} holds files that are not a collect's ({', '.join(foreign[:5])}); "
                          "pick another --out")
    if force:
        for name in COLLECT_DATA:  # not rmtree(run): the lock file we hold must stay
            path = run / name
            shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
    elif folder.prepare(resume):
        try:
            stored = json.loads(man_path.read_text())
        except json.JSONDecodeError as exc:
            raise RunDirError(f"{man_path} is not valid JSON ({exc})") from exc
        diffs = identity_diffs(stored, manifest, sorted(set(stored) | set(manifest)))
        if diffs:
            raise ConfigMismatchError(
                f"cannot resume {run}: it holds a collect with other experts/settings "
                f"({'; '.join(diffs)}); pass --force to discard it or pick another --out"
            )
        if out.exists():
            try:
                existing = load_dataset(out)
            except ValueError as exc:
                raise PipelineError(f"{out} is not a valid dataset ({exc}); pass --force to "
                                    "collect it afresh") from exc
            if existing.metadata.get("manifest") != manifest:
                raise PipelineError(f"{out} was made with other experts/settings than "
                                    f"{man_path.name} records; pass --force to collect it afresh")
            summary = existing.summary()
            summary["already_complete"] = True
            return summary
    parts.mkdir(exist_ok=True)
    atomic_write_json(man_path, manifest)
    seeds = [collect_seed(spec.seed, i) for i in range(spec.episodes)]
    n_shards = -(-spec.episodes // spec.shard_size)
    total = len(experts) * spec.episodes
    bar = tqdm(total=total, desc="collect", file=sys.stderr, leave=False, disable=not progress) \
        if tqdm is not None else None  # fmt: skip
    t0 = time.perf_counter()
    env_steps = 0
    shard_files: list[tuple[Path, dict[str, Any]]] = []
    rng_kind = None
    envs: list[Any] = []
    stop = StopSignals().__enter__()  # a signal ends the run once the shard in progress is written
    try:
        for j, expert in enumerate(experts):
            if stop.stop:
                break
            for k in range(n_shards):
                if stop.stop:
                    break
                path = parts / f"e{j:02d}_s{k:05d}.npz"
                info_path = path.with_suffix(".json")
                if path.exists() and info_path.exists():  # finished by an earlier (killed) run
                    info = json.loads(info_path.read_text())
                    shard_files.append((path, info))
                    if bar is not None:
                        bar.update(info["tried"])
                    continue
                if not envs:
                    envs = [make_env() for _ in range(spec.num_envs)]
                shard_seeds = seeds[k * spec.shard_size:(k + 1) * spec.shard_size]
                rng_kind = expert.seed(hash_seed(spec.seed, j, k, expert.sha256 or expert.path))

                def tick(rec: EpisodeRecord) -> None:
                    if bar is not None:
                        bar.update(1)

                recs = rollout_lanes(envs, expert, shard_seeds, _is_success, tick)
                env_steps += sum(r.steps for r in recs)
                arrays = _shard_arrays(recs, j, n_slots, 0, 0)
                info = {"expert": j, "shard": k, "tried": len(recs),
                        "kept": int(arrays["ep_kept"].sum()), "rows": int(arrays["action"].shape[0]),
                        "episode_steps": int(sum(r.steps for r in recs)),
                        "successes": int(arrays["ep_success"].sum()),
                        "collisions": int(arrays["ep_collision"].sum()),
                        "timeouts": int(arrays["ep_timeout"].sum())}  # fmt: skip
                _atomic_savez(path, arrays)
                atomic_write_json(info_path, info)  # written last: marks the shard finished
                shard_files.append((path, info))
                if bar is not None:
                    kept = sum(i["kept"] for _, i in shard_files)
                    bar.set_postfix(kept=kept)
    finally:
        stop.__exit__()
        for env in envs:
            env.close()
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    if len(shard_files) < len(experts) * n_shards:  # stopped by a signal: the shards are the checkpoint
        return {"out": str(run), "parts": str(parts), "stopped_by_signal": stop.signum,
                "shards_done": len(shard_files), "shards": len(experts) * n_shards}

    per_expert = []
    for j, expert in enumerate(experts):
        infos = [i for _, i in shard_files if i["expert"] == j]
        tried, kept = sum(i["tried"] for i in infos), sum(i["kept"] for i in infos)
        per_expert.append({**expert.info(), "tried": tried, "kept": kept,
                           "success_rate": kept / tried if tried else None,
                           "collision_rate": sum(i["collisions"] for i in infos) / max(tried, 1),
                           "timeout_rate": sum(i["timeouts"] for i in infos) / max(tried, 1),
                           "steps_kept": sum(i["rows"] for i in infos)})  # fmt: skip
    rows = sum(i["rows"] for _, i in shard_files)
    n_eps = sum(i["tried"] for _, i in shard_files)
    metadata = {
        "format_version": DATASET_VERSION,
        "task": spec.task, "robot": spec.robot, "seed": spec.seed,
        "episodes_per_expert": spec.episodes, "num_pedestrian_slots": n_slots,
        "num_pedestrians_override": spec.num_pedestrians,
        "case_seeds": f"{COLLECT_SEED_OFFSET} + {spec.seed}*{SEED_STRIDE} + i, i = 0..{spec.episodes - 1}"
                      " (same cases for every expert)",
        "actions": "expert.act(obs, deterministic=True), clipped to [-1, 1]",
        "expert_rng": rng_kind or "reused shards",
        "kept": "successful episodes only (info['is_success'])",
        "experts": per_expert, "steps": rows, "episodes_tried": n_eps,
        "episodes_kept": sum(p["kept"] for p in per_expert),
        "num_envs": spec.num_envs, "shard_size": spec.shard_size,
        "collect_wall_s_this_run": wall, "env_steps_this_run": env_steps,
        "versions": package_versions(), "command": list(command) if command else None,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "manifest": manifest,
    }  # fmt: skip
    _merge_shards(out, shard_files, n_slots, metadata)
    if not keep_parts:
        shutil.rmtree(parts, ignore_errors=True)
    summary = load_dataset(out).summary()
    rate = wall > 0 and env_steps > 0
    summary.update({"collect_wall_s": wall, "env_steps_this_run": env_steps,
                    "env_steps_per_s": env_steps / wall if rate else None})  # fmt: skip
    return summary


def hash_seed(*parts: Any) -> int:
    """A 63-bit seed from arbitrary parts (stable across runs, unlike hash())."""
    digest = hashlib.sha256(json.dumps([str(p) for p in parts]).encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def _merge_shards(out: Path, shard_files: Sequence[tuple[Path, dict[str, Any]]], n_slots: int,
                  metadata: Mapping[str, Any]) -> None:
    """Stream the shards into one .npz, renumbering episode rows and start offsets globally."""
    rows = sum(i["rows"] for _, i in shard_files)
    eps = sum(i["tried"] for _, i in shard_files)
    shapes: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
        "robot": (np.float32, (rows, 5)), "pedestrians": (np.float32, (rows, n_slots, 4)),
        "mask": (np.float32, (rows, n_slots)), "action": (np.float32, (rows, 2)),
        "episode": (np.int32, (rows,)),
    }  # fmt: skip
    for key in EPISODE_KEYS:
        shapes[key] = (EPISODE_DTYPES[key], (eps,))

    def chunks(key: str):
        row0 = ep0 = 0
        for path, info in shard_files:
            with np.load(path, allow_pickle=False) as z:
                arr = z[key]
                if key == "episode":
                    arr = arr + ep0
                elif key == "ep_start":
                    arr = np.where(arr >= 0, arr + row0, -1)
                yield arr
            row0 += info["rows"]
            ep0 += info["tried"]

    scalars = {"format": np.array(DATASET_FORMAT),
               "metadata": np.array(json.dumps(metadata, sort_keys=True))}  # fmt: skip
    _stream_npz(out, shapes, chunks, scalars)


# ---------------------------------------------------------------------------------- loading
@dataclass
class Dataset:
    """A validated dataset: step arrays, the episode table and metadata."""

    path: str
    arrays: dict[str, np.ndarray]
    metadata: dict[str, Any]

    @property
    def steps(self) -> int:
        return int(self.arrays["action"].shape[0])

    @property
    def num_slots(self) -> int:
        return int(self.arrays["mask"].shape[1])

    def obs(self) -> dict[str, np.ndarray]:
        return {k: self.arrays[k] for k in OBS_KEYS}

    def summary(self) -> dict[str, Any]:
        a = self.arrays
        return {
            "out": self.path, "task": self.metadata.get("task"), "robot": self.metadata.get("robot"),
            "seed": self.metadata.get("seed"), "steps": self.steps,
            "episodes_tried": int(a["ep_seed"].shape[0]), "episodes_kept": int(a["ep_kept"].sum()),
            "success_rate": float(a["ep_success"].mean()) if a["ep_seed"].size else None,
            "experts": [{k: e.get(k) for k in ("path", "sha256", "kind", "algo", "tried", "kept",
                                                "success_rate", "steps_kept")}
                        for e in self.metadata.get("experts", [])],
            "bytes": os.path.getsize(self.path),
        }  # fmt: skip


def load_dataset(path: str | Path) -> Dataset:
    """Load and validate a collect dataset (a file or a collect run folder); ValueError (naming the
    problem) for bad files."""
    path = dataset_path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset not found: {path}")
    if not zipfile.is_zipfile(path):  # np.load would try to unpickle anything else
        raise ValueError(f"corrupt or unreadable dataset {path}: not a zip (.npz) archive")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = set(z.files)
            if "format" not in names:
                raise _Foreign(f"no 'format' member (members: {sorted(names)[:8]})")
            fmt = str(z["format"])
            if fmt != DATASET_FORMAT:
                raise _Foreign(f"format {fmt!r}, expected {DATASET_FORMAT!r}")
            missing = [k for k in ("metadata", *STEP_KEYS, *EPISODE_KEYS) if k not in names]
            if missing:
                raise ValueError(f"missing arrays {missing}")
            meta_raw = str(z["metadata"])
            arrays = {k: z[k] for k in (*STEP_KEYS, *EPISODE_KEYS)}
    except _Foreign as exc:
        raise ValueError(f"{path} is not a socnav_mj dataset: {exc}") from None
    except ValueError as exc:
        raise ValueError(f"invalid dataset {path}: {exc}") from exc
    except Exception as exc:  # zipfile.BadZipFile, OSError, EOFError, zlib.error, ...
        raise ValueError(
            f"corrupt or unreadable dataset {path} ({type(exc).__name__}: {str(exc)[:160]})"
        ) from exc
    try:
        metadata = json.loads(meta_raw)
    except json.JSONDecodeError as exc:
        raise ValueError(f"invalid dataset {path}: metadata is not JSON ({exc})") from exc
    if not isinstance(metadata, dict) or metadata.get("format_version") != DATASET_VERSION:
        found = metadata.get("format_version") if isinstance(metadata, dict) else None
        raise ValueError(f"invalid dataset {path}: format_version {found!r}, expected {DATASET_VERSION}")
    _validate(path, arrays, metadata)
    return Dataset(str(path), arrays, metadata)


class _Foreign(Exception):
    pass


def _validate(path: Path, a: Mapping[str, np.ndarray], metadata: Mapping[str, Any]) -> None:
    def bad(msg: str) -> ValueError:
        return ValueError(f"invalid dataset {path}: {msg}")

    for key, dtype in {**STEP_DTYPES, **EPISODE_DTYPES}.items():
        if a[key].dtype != np.dtype(dtype):
            raise bad(f"{key} has dtype {a[key].dtype}, expected {np.dtype(dtype)}")
    rows = a["action"].shape[0]
    if a["robot"].ndim != 2 or a["robot"].shape[1] != 5:
        raise bad(f"robot has shape {a['robot'].shape}, expected (S, 5)")
    if a["pedestrians"].ndim != 3 or a["pedestrians"].shape[2] != 4:
        raise bad(f"pedestrians has shape {a['pedestrians'].shape}, expected (S, N, 4)")
    n = a["pedestrians"].shape[1]
    expected = {"robot": (rows, 5), "pedestrians": (rows, n, 4), "mask": (rows, n),
                "action": (rows, 2), "episode": (rows,)}  # fmt: skip
    for key, shape in expected.items():
        if a[key].shape != shape:
            raise bad(f"{key} has shape {a[key].shape}, expected {shape} (S={rows} rows, N={n})")
    eps = a["ep_seed"].shape[0]
    for key in EPISODE_KEYS:
        if a[key].shape != (eps,):
            raise bad(f"{key} has shape {a[key].shape}, expected ({eps},)")
    for key in ("robot", "pedestrians", "mask", "action", "ep_nav_time"):
        if not np.isfinite(a[key]).all():
            raise bad(f"{key} holds non-finite values")
    if rows and np.abs(a["action"]).max() > 1.0 + 1e-6:
        raise bad("actions outside [-1, 1]")
    if rows and not np.isin(a["mask"], (0.0, 1.0)).all():
        raise bad("mask holds values other than 0 and 1")
    kept = a["ep_kept"]
    if (kept & ~a["ep_success"]).any():
        raise bad("a kept episode is not a successful one")
    if rows and (a["episode"].min() < 0 or a["episode"].max() >= eps or not kept[a["episode"]].all()):
        raise bad("step rows point to missing or dropped episodes")
    if int(a["ep_steps"][kept].sum()) != rows:
        raise bad(f"kept episodes have {int(a['ep_steps'][kept].sum())} steps, arrays have {rows} rows")
    starts = a["ep_start"]
    if ((starts >= 0) != kept).any():
        raise bad("ep_start disagrees with ep_kept")
    if rows and kept.any():
        st, ln = starts[kept], a["ep_steps"][kept].astype(np.int64)
        if st.min() < 0 or (st + ln).max() > rows or (a["episode"][st] != np.flatnonzero(kept)).any():
            raise bad("ep_start offsets do not match the step rows")
    experts = metadata.get("experts")
    if not isinstance(experts, list) or not experts:
        raise bad("metadata lists no experts")
    for j, e in enumerate(experts):
        mine = a["ep_expert"] == j
        if int(mine.sum()) != e.get("tried") or int(kept[mine].sum()) != e.get("kept"):
            raise bad(f"metadata counts for expert {j} disagree with the episode table")
    if (a["ep_expert"] < 0).any() or (a["ep_expert"] >= len(experts)).any():
        raise bad("ep_expert indexes a missing expert")


# ---------------------------------------------------------------------------------- CLI
def register(sub: Any) -> None:
    """Add `socnav-mj collect` to the CLI's subparsers (see cli.PIPELINE_COMMANDS)."""
    p = sub.add_parser("collect", help="roll out experts, keep successful episodes as a dataset "
                                       "(<out>/dataset.npz)")
    p.add_argument("--expert", action="append", required=True, metavar="PATH",
                   help="expert.pt (or its pretrain run dir); repeat for several experts; "
                        "ref:orca is a reference stand-in for smoke tests")
    p.add_argument("--task", default="Square30")
    p.add_argument("--robot", default="holonomic")
    p.add_argument("--episodes", type=positive_int, required=True,
                   help="episodes per expert (paper: 5000)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help=f"run folder: gets {DATASET_NAME} (metadata inside); shards in {PARTS_NAME}/ "
                        "while it runs")
    p.add_argument("--seed", type=nonneg_int, default=0,
                   help="picks the block of training case seeds")
    p.add_argument("--envs", type=positive_int, default=8,
                   help="lock-stepped envs (batched expert calls)")
    p.add_argument("--shard-size", type=positive_int, default=64,
                   help="episodes per resumable shard")
    p.add_argument("--num-pedestrians", type=nonneg_int, default=None,
                   help="task override (smoke tests)")
    p.add_argument("--resume", action="store_true",
                   help="continue the collect in --out from its finished shards (same settings)")
    p.add_argument("--force", action="store_true",
                   help="discard the dataset and shards in --out and collect afresh")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_collect)


def cmd_collect(args: Any) -> int:
    spec = CollectSpec(task=args.task, robot=args.robot, episodes=args.episodes, seed=args.seed,
                       num_envs=args.envs, shard_size=args.shard_size,
                       num_pedestrians=args.num_pedestrians)  # fmt: skip
    env = _env_factory(spec)()
    try:
        experts = [resolve_expert(e, env) for e in args.expert]
    finally:
        env.close()
    command = ["socnav-mj", "collect", *[x for e in args.expert for x in ("--expert", e)],
               "--task", args.task, "--robot", args.robot, "--episodes", str(args.episodes),
               "--out", str(args.out), "--seed", str(args.seed), "--envs", str(args.envs),
               "--shard-size", str(args.shard_size)]  # fmt: skip
    if args.num_pedestrians is not None:
        command += ["--num-pedestrians", str(args.num_pedestrians)]
    result = collect(experts, args.out, spec, progress=not args.no_progress, resume=args.resume,
                     force=args.force, command=command)  # fmt: skip
    stopped = stopped_exit("collect", result,  # shards written are kept: --resume continues
                           f" after {result.get('shards_done')}/{result.get('shards')} shards",
                           command, args.json)
    if stopped is not None:
        return stopped
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['out']}: {result['steps']} steps from {result['episodes_kept']}/"
              f"{result['episodes_tried']} successful episodes ({result['bytes'] / 1e6:.1f} MB)")
        for e in result["experts"]:
            print(f"  {e['path']}: kept {e['kept']}/{e['tried']} ({e['success_rate']:.3f}), "
                  f"{e['steps_kept']} steps")
    return 0
