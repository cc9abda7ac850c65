"""Experiment grids: a YAML file expands into training jobs and the evaluation jobs that depend on them.

    name: tiny                        # optional; default: the file name
    envs: [InvertedPendulum-v5]
    defenses:                         # defense -> hyperparameters (a list is swept; omitted: preset)
      none: {}
      bdr: {bin_width: [0.05, 0.1]}
      vq: {codebook_size: 1000, sa_reg: [0, 0.5]}   # sa_reg > 0: TIRL + SA (tirl.agent.sa)
    # a defense may also list variants, each swept on its own: none: [{}, {sa_reg: 0.5}, {atla_steps: 20000}]
    seeds: [0, 1]
    train: {steps: 300, warmup_steps: 100}     # TrainConfig keys (null: the env preset)
    denoisers: [aed, vaed]            # fitted to each plain SAC run; evaluated as SAC-TIRL-AED/VAED
                                      # (or {aed: {epochs: 30}}: DenoiserConfig settings per denoiser,
                                      # fitted into a file and row of its own, SAC-TIRL-AED[epochs=30])
    test_transforms: [bdr:0.1:floor]  # every run also evaluated with this T in place of its own
                                      # (identity or bdr:<bW>[:round|floor]; tirl.transforms.from_spec)
    evaluate:
      attacks: [random, action-diff]
      eps: [0.3]                      # or {env: [...]}; omitted: each env's preset eps
      threats: [gray, white]
      episodes: 50
      max_steps: null                 # cap on episode length
      options: {steps: 10}            # PGD options
    certify: {episodes: 10}           # exact certificates of the BDR/VQ runs at each eval eps (tirl certify)
                                      # smoothing: [0.2] adds, for every run, the certified return of its
                                      # policy smoothed by N(0, sigma^2 I), per sigma (alpha: 0.05; tirl.smoothing)
    threads: 1                        # torch threads per job
    device: auto                      # where training jobs run: auto (CUDA where torch sees it), cpu, cuda
    ensemble: false                   # true: an environment's runs that share network shapes train as batched
                                      # ensembles, on the CPU one per worker (not PA-ATLA)

A file composes grids: `blocks:` (name -> a grid's keys) holds several grids, each block taking the file's
other keys as defaults; `include: [a.yaml, b.yaml]` (paths relative to the file) runs the union of those
files' blocks, with the including file's keys (but `name`) over theirs. Where two mappings meet, the sections
train, evaluate and certify merge key by key and every other key (and every value inside a section)
replaces. A file without `blocks:` or `include:` is one block named after the file; an included file's
blocks are named FILE/BLOCK (FILE: its stem), unless the file is one plain block, named FILE.
`tirl grid run GRID --block NAME --seeds 4-5 --set train.norm_freeze=never` picks blocks and overrides
keys in every block picked (tirl.experiments.grid.expand).

Every training job is identified by the hash of its resolved TrainConfig, so the same cell in two
grids is one run. A denoiser job fits TIRL-AED or TIRL-VAED to a finished run's replay buffer. An
evaluation job is (run, test-time denoiser, T spec or none, attack) over every threat x eps cell; the clean
("natural") arm is a job of its own; a certification job is (BDR or VQ run, eps), or (any run, eps, sigma,
alpha) for a smoothed one. This module makes the plan; tirl.experiments.scheduler runs it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import yaml

from tirl.device import DEVICES
from tirl.errors import UsageError
from tirl.experiments.store import canonical
from tirl.presets import PRESETS, preset
from tirl.revisions import superseding

NATURAL = "natural"
SA, ATLA = ("sa_reg", "sa_eps", "sa_steps"), ("atla_steps", "atla_eps", "atla_every", "atla_ramp")
ROBUST_TRAINING = SA + ATLA  # SAC-SA's regularizer and PA-ATLA's adversary, combinable with any defense
DEFENSE_PARAMS = {"none": ROBUST_TRAINING, "bdr": ("bin_width", "bdr_mode", *ROBUST_TRAINING),
                  "vq": ("codebook_size", "vq_mode", *ROBUST_TRAINING)}
TOP_KEYS = ("name", "envs", "defenses", "seeds", "train", "denoisers", "test_transforms", "evaluate", "certify",
            "threads", "device", "ensemble")
FILE_KEYS = ("include", "blocks")  # how a file composes grids; at its top level only
SECTIONS = ("train", "evaluate", "certify")  # merged key by key where two grids meet; every other key replaces
CERTIFY_KEYS = ("episodes", "max_steps", "smoothing", "alpha")
SMOOTHING_ALPHA = 0.05  # a smoothed certificate's default confidence 1 - alpha (tirl certify --alpha)
CERTIFIABLE = ("bdr", "vq")  # the transforms with an exact certificate (tirl.certify)
DENOISERS = ("aed", "vaed")  # test-time defenses fitted after training (tirl.denoiser)
FIXED_TRAIN_KEYS = ("env_id", "defense", "seed")  # set by the grid's axes, not by `train:`
EVAL_KEYS = ("attacks", "eps", "threats", "episodes", "max_steps", "seed", "options", "budget")
PGD_OPTIONS = ("steps", "step_size", "restarts", "keep_best", "pre_squash", "random_start")
THREATS = ("gray", "white")
DEFAULT_EVAL = {"attacks": ["random", "action-diff", "min-q", "robust-sarsa", "pa-ad"], "eps": None,
                "threats": ["gray"], "episodes": 50, "max_steps": None, "seed": 12_345, "options": {},
                "budget": 1.0}
Log = Callable[[str], None]
YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml where built: a big grid parses in ms


@dataclass
class TrainJob:
    """Train one run (resuming its checkpoint if there is one)."""

    hash: str
    config: dict[str, Any]  # the resolved TrainConfig as JSON
    run_dir: str
    threads: int = 1
    deps: tuple[str, ...] = ()
    ensemble: bool = False  # may train batched with its partners (`ensemble: true`; `ensembles`)
    device: str = "auto"  # --device of the trainer (tirl.device; not part of the hash)

    @property
    def label(self) -> str:
        c = self.config
        off = (SA if not c["sa_reg"] else ()) + (ATLA if not c.get("atla_steps") else ())
        params = " ".join(f"{k}={c[k]}" for k in DEFENSE_PARAMS[c["defense"]] if c[k] is not None and k not in off)
        return f"train {c['env_id']} {c['defense']}{' ' + params if params else ''} seed={c['seed']}"


@dataclass
class TrainGroup:
    """Training jobs of one environment that share network shapes and step budget (seeds, defenses and their
    settings may differ), run as one batched ensemble (`ensemble: true`)."""

    members: tuple[TrainJob, ...]
    threads: int = 1
    deps: tuple[str, ...] = ()

    @property
    def hash(self) -> str:
        return digest([j.hash for j in self.members])

    @property
    def label(self) -> str:
        cells: dict[str, list[str]] = {}
        for j in self.members:
            cell, _, seed = j.label.rpartition(" seed=")
            cells.setdefault(cell, []).append(seed)
        return "; ".join(f"{cell} seeds={','.join(seeds)}" for cell, seeds in cells.items())


def ensemble_key(job: TrainJob) -> str | None:
    """What a job's ensemble partners share (tirl.seeds.ensemble_key: an environment's methods x seeds that
    share network shapes and step budget); None for a run that trains alone."""
    from tirl.run import TrainConfig
    from tirl.seeds import ensemble_key as shared

    key = shared(TrainConfig.from_json(job.config))
    return None if key is None else digest(key)


@dataclass
class DenoiserJob:
    """Fit one denoiser (aed or vaed) to a finished run's replay buffer, into RUN/denoisers/."""

    hash: str
    run: str  # the training job's hash
    run_dir: str
    defense: str
    options: str  # canonical JSON of the DenoiserConfig settings besides its kind
    threads: int = 1
    deps: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        return f"denoiser {Path(self.run_dir).name} {self.defense}"


@dataclass
class EvalJob:
    """Evaluate one run (with its own T, or a denoiser) under one attack at every (threat, eps) cell."""

    hash: str
    run: str  # the training job's hash
    run_dir: str
    attack: str
    cells: tuple[tuple[str, float], ...]
    episodes: int
    options: str  # canonical JSON of the settings that key a cell besides attack, eps, threat, episodes
    threads: int = 1
    deps: tuple[str, ...] = ()

    @property
    def settings(self) -> dict[str, Any]:
        return json.loads(self.options)

    def key(self, threat: str, eps: float) -> tuple:
        """The stored evaluation cell's key (run, attack, eps, threat, episodes, options) of one of its cells."""
        return self.run, self.attack, eps, threat, self.episodes, self.options

    @property
    def label(self) -> str:
        cells = ", ".join(f"{t} eps={e:g}" for t, e in self.cells)
        defense = self.settings.get("defense")
        return f"eval {Path(self.run_dir).name}{'+' + defense if defense else ''} {self.attack} ({cells})"


@dataclass
class CertifyJob:
    """Certify a finished BDR/VQ run at one eps along its clean evaluation episodes (tirl certify), or with sigma
    the return of any run's policy smoothed by N(0, sigma^2 I) at confidence 1 - alpha (tirl certify --smoothing)."""

    hash: str
    run: str  # the training job's hash
    run_dir: str
    eps: float
    episodes: int
    max_steps: int | None
    threads: int = 1
    deps: tuple[str, ...] = ()
    sigma: float | None = None
    alpha: float | None = None

    @property
    def label(self) -> str:
        smoothed = f" smoothing={self.sigma:g} alpha={self.alpha:g}" if self.sigma is not None else ""
        return f"certify {Path(self.run_dir).name} eps={self.eps:g}{smoothed}"


@dataclass
class Plan:
    """A grid expanded: its name, and its jobs in dependency order."""

    name: str
    train: list[TrainJob] = field(default_factory=list)
    denoise: list[DenoiserJob] = field(default_factory=list)
    evaluate: list[EvalJob] = field(default_factory=list)
    certify: list[CertifyJob] = field(default_factory=list)

    @property
    def jobs(self) -> list[TrainJob | DenoiserJob | EvalJob | CertifyJob]:
        return [*self.train, *self.denoise, *self.evaluate, *self.certify]


def digest(obj: Any) -> str:
    """A stable 16-hex-digit hash of a JSON-able object."""
    return hashlib.sha256(canonical(obj).encode()).hexdigest()[:16]


def config_digest(config: dict[str, Any]) -> str:
    """A training config's hash; features added later are left out while off, so old runs keep their hash."""
    from tirl.run import is_later_feature_off

    return digest({k: v for k, v in config.items() if not is_later_feature_off(k, v)})


def load(path: Path) -> dict[str, Any]:
    """The grid file's mapping, or one UsageError line for a file that is missing or not YAML."""
    try:
        data = yaml.load(Path(path).read_text(), Loader=YAML_LOADER)
    except FileNotFoundError:
        raise UsageError(f"no grid file {path}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise UsageError(f"{path}: not valid YAML{where}") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: a grid is a mapping with keys {', '.join(TOP_KEYS)}")
    return data


def check_keys(where: str, given: dict, valid: tuple[str, ...] | list[str]) -> None:
    """One line naming the first unknown key and the valid ones."""
    if not isinstance(given, dict):
        raise UsageError(f"{where} must be a mapping with keys from: {', '.join(valid)}")
    for key in given:
        if key not in valid:
            raise UsageError(f"unknown key {key!r} in {where}; valid: {', '.join(valid)}")


def as_list(where: str, value: Any, kind: type | tuple[type, ...]) -> list:
    """A scalar or list of `kind` values as a non-empty list."""
    values = value if isinstance(value, list) else [value]
    if not values or any(isinstance(v, bool) or not isinstance(v, kind) for v in values):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise UsageError(f"{where} must be a {names} or a non-empty list of them, got {value!r}")
    return values


def train_keys() -> list[str]:
    from tirl.run import TrainConfig

    return [f.name for f in dataclasses.fields(TrainConfig) if f.name not in FIXED_TRAIN_KEYS]


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """over's keys on top of base's: the SECTIONS merge key by key, every other key replaces."""
    merged = dict(base)
    for key, value in over.items():
        both = isinstance(merged.get(key), dict) and isinstance(value, dict)
        merged[key] = {**merged[key], **value} if key in SECTIONS and both else value
    return merged


def grid_blocks(path: Path, chain: tuple[Path, ...] = ()) -> dict[str, tuple[str, dict[str, Any]]]:
    """block name -> (where, the block's grid keys) for the file at path: its own blocks over its keys,
    then its included files' blocks under its keys (but `name`)."""
    path = Path(path)
    if path.resolve() in chain:
        raise UsageError(f"include cycle: {' -> '.join(str(p) for p in (*chain, path.resolve()))}")
    grid = load(path)
    check_keys(str(path), grid, TOP_KEYS + FILE_KEYS)
    keys = {"name": path.stem, **{k: v for k, v in grid.items() if k not in FILE_KEYS}}
    own = grid.get("blocks")
    if own is not None and (not isinstance(own, dict) or not own):
        raise UsageError(f"{path}: blocks must be a non-empty mapping of block name -> grid keys")
    includes = as_list(f"{path}: include", grid["include"], str) if "include" in grid else []
    blocks: dict[str, tuple[str, dict[str, Any]]] = {}
    if own is None and not includes:
        blocks[path.stem] = (str(path), keys)
    for name, block in (own or {}).items():
        check_keys(f"{path}: blocks.{name}", block or {}, TOP_KEYS)
        blocks[str(name)] = (f"{path}: block {name}", merge(keys, block or {}))
    overrides = {k: v for k, v in keys.items() if k != "name"}
    for include in includes:
        child = path.parent / include
        inner = grid_blocks(child, (*chain, path.resolve()))
        plain = len(inner) == 1 and next(iter(inner)) == child.stem and inner[child.stem][0] == str(child)
        for name, (where, block) in inner.items():
            qualified = name if plain else f"{child.stem}/{name}"
            if qualified in blocks:
                raise UsageError(f"{path}: two blocks named {qualified!r} (include {include}); rename one")
            blocks[qualified] = (where, merge(block, overrides))
    return blocks


def parse_seeds(text: str) -> list[int]:
    """`--seeds 4-5`, `1,3,5` or `1-3,7` as the seed list."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            first, _, last = part.strip().partition("-")
            seeds += range(int(first), int(last or first) + 1)
    except ValueError:
        seeds = []
    if not seeds:
        raise UsageError(f"--seeds takes seeds like 4-5, 1,3,5 or 1-3,7; got {text!r}")
    return list(dict.fromkeys(seeds))


def parse_set(text: str) -> tuple[tuple[str, ...], Any]:
    """`--set train.norm_freeze=never` as (key path, YAML-parsed value), its keys checked."""
    key, sep, value = text.partition("=")
    path = tuple(key.strip().split("."))
    if not sep or not all(path):
        raise UsageError(f"--set takes KEY.PATH=VALUE (e.g. train.norm_freeze=never), got {text!r}")
    valid = {"train": train_keys(), "evaluate": list(EVAL_KEYS), "certify": list(CERTIFY_KEYS)}
    if path[0] not in TOP_KEYS:
        raise UsageError(f"--set {text}: unknown key {path[0]!r}; valid: {', '.join(TOP_KEYS)}")
    if len(path) > 1 and path[0] in valid and path[1] not in valid[path[0]]:
        raise UsageError(f"--set {text}: unknown key {path[1]!r} in {path[0]}; valid: {', '.join(valid[path[0]])}")
    try:
        return path, yaml.safe_load(value)
    except yaml.YAMLError:
        raise UsageError(f"--set {text}: {value!r} is not a YAML value") from None


def override(grid: dict[str, Any], sets: list[tuple[tuple[str, ...], Any]]) -> dict[str, Any]:
    """The block's keys with each (key path, value) set, mappings on the way created or copied."""
    grid = dict(grid)
    for path, value in sets:
        node = grid
        for i, key in enumerate(path[:-1]):
            inner = node.get(key)
            if inner is not None and not isinstance(inner, (dict, bool)):
                raise UsageError(f"--set {'.'.join(path)}: {'.'.join(path[:i + 1])} is {inner!r}, not a mapping")
            node[key] = dict(inner) if isinstance(inner, dict) else {}
            node = node[key]
        node[path[-1]] = value
    return grid


def expand(path: Path | str, root: Path | str, seeds: list[int] | None = None, sets: list[tuple[tuple[str, ...], Any]] = (),
           only: list[str] | None = None) -> Plan:
    """The grid file at path as jobs: the blocks named in only (default: all), each with seeds and the
    (key path, value) sets in place; run directories go under root/<block's grid name>/."""
    blocks = grid_blocks(Path(path))
    for name in only or ():
        if name not in blocks:
            raise UsageError(f"{path} has no block {name!r}; its blocks: {', '.join(blocks)}")
    plan = Plan(str(load(path).get("name", Path(path).stem)))
    changes = ([(("seeds",), seeds)] if seeds is not None else []) + list(sets)
    for name in only or blocks:
        where, grid = blocks[name]
        expand_block(where, override(grid, changes), Path(root), plan)
    return dedupe(plan)


def expand_block(where: str, grid: dict[str, Any], root: Path, plan: Plan) -> None:
    """One block's jobs, added to plan."""
    for key in ("envs", "defenses", "seeds"):
        if key not in grid:
            raise UsageError(f"{where}: missing key {key!r}")
    check_keys(where, grid, TOP_KEYS)
    envs = as_list(f"{where}: envs", grid["envs"], str)
    for env in envs:
        if env not in PRESETS:
            raise UsageError(f"{where}: unknown environment {env!r} in envs; valid: {', '.join(PRESETS)}")
    seeds = as_list(f"{where}: seeds", grid["seeds"], int)
    threads = as_list(f"{where}: threads", grid.get("threads", 1), int)[0]
    base = dict(grid.get("train") or {})
    check_keys(f"{where}: train", base, train_keys())
    settings = eval_settings(where, grid.get("evaluate") or {})
    denoisers = denoiser_settings(where, grid.get("denoisers") or {})
    specs = test_transform_specs(where, grid.get("test_transforms"))
    certify = certify_settings(where, grid.get("certify"))
    ensemble = grid.get("ensemble", False)
    if not isinstance(ensemble, bool):
        raise UsageError(f"{where}: ensemble must be true or false, got {ensemble!r}")
    device = grid.get("device", "auto")
    if device not in DEVICES:
        raise UsageError(f"{where}: unknown device {device!r}; valid: {', '.join(DEVICES)}")
    cells = list(itertools.product(envs, defense_cells(where, grid["defenses"])))
    for seed in seeds:  # seed-major: a grid stopped early has every method at its first seeds
        for env, (defense, params) in cells:
            job = train_job(where, {**base, **params, "env_id": env, "defense": defense, "seed": seed},
                            root / str(grid["name"]), threads)
            job.ensemble, job.device = ensemble, device
            plan.train.append(job)
            eps = eps_for(where, settings["eps"], env)
            plan.evaluate += eval_jobs(job, settings, eps, threads)
            for spec in specs:
                plan.evaluate += eval_jobs(job, settings, eps, threads, spec=spec)
            if certify is not None and defense in CERTIFIABLE:
                plan.certify += [certify_job(job, e, certify, threads) for e in eps if e > 0]
            if certify is not None:
                plan.certify += [certify_job(job, e, certify, threads, sigma)
                                 for sigma in certify["smoothing"] for e in eps if e > 0]
            plain = defense == "none" and not job.config["sa_reg"] and not job.config["atla_steps"]
            for denoiser, options in denoisers.items() if plain else ():
                fit = DenoiserJob(digest({"run": job.hash, "denoiser": denoiser, "options": options}), job.hash,
                                  job.run_dir, denoiser, canonical(options), threads, (job.hash,))
                plan.denoise.append(fit)
                plan.evaluate += eval_jobs(job, settings, eps, threads, fit)


def certify_settings(where: str, given: Any) -> dict[str, Any] | None:
    """The `certify:` entry checked ({episodes: N, max_steps: M, smoothing: SIGMA or [SIGMA, ...], alpha: A}),
    smoothing as a list of sigmas (empty: exact certificates only); None where the grid certifies nothing."""
    if given is None or given is False:
        return None
    given = {} if given is True else given
    if not isinstance(given, dict):
        raise UsageError(f"{where}: certify must be true or a mapping with keys {', '.join(CERTIFY_KEYS)}, got {given!r}")
    check_keys(f"{where}: certify", given, CERTIFY_KEYS)
    s = {"episodes": 10, "max_steps": None, **given}
    if as_list(f"{where}: certify.episodes", s["episodes"], int)[0] < 1:
        raise UsageError(f"{where}: certify.episodes must be >= 1, got {s['episodes']}")
    if s["max_steps"] is not None and as_list(f"{where}: certify.max_steps", s["max_steps"], int)[0] < 1:
        raise UsageError(f"{where}: certify.max_steps must be >= 1, got {s['max_steps']}")
    s["smoothing"] = smoothing_sigmas(where, s.get("smoothing"))
    alpha = s.setdefault("alpha", SMOOTHING_ALPHA)
    if "alpha" in given and not s["smoothing"]:
        raise UsageError(f"{where}: certify.alpha is a smoothed certificate's confidence; give certify.smoothing too")
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0 < alpha < 1:
        raise UsageError(f"{where}: certify.alpha must be a number in (0, 1), got {alpha!r}")
    s["alpha"] = float(alpha)
    return s


def smoothing_sigmas(where: str, given: Any) -> list[float]:
    """certify.smoothing as its distinct sigmas, each finite and > 0 (std units); none where it is not given."""
    if given is None:
        return []
    sigmas = as_list(f"{where}: certify.smoothing", given, (int, float))
    if any(not 0 < v < float("inf") for v in sigmas):
        raise UsageError(f"{where}: certify.smoothing must be finite sigmas > 0 (std units), got {given!r}")
    return list(dict.fromkeys(float(v) for v in sigmas))


def certify_job(run: TrainJob, eps: float, s: dict[str, Any], threads: int, sigma: float | None = None) -> CertifyJob:
    """The exact certification job of a run at eps, or (sigma given) its smoothed one; an exact job's hash
    predates smoothing and keeps its value."""
    key = {"run": run.hash, "certify": eps, "episodes": s["episodes"], "max_steps": s["max_steps"]}
    alpha = s["alpha"] if sigma is not None else None
    h = digest(key if sigma is None else {**key, "smoothing": sigma, "alpha": alpha})
    return CertifyJob(h, run.hash, run.run_dir, float(eps), int(s["episodes"]), s["max_steps"], threads, (run.hash,),
                      sigma, alpha)


def test_transform_specs(where: str, given: Any) -> list[str]:
    """The `test_transforms:` entry checked, each spec in its canonical spelling (bdr:0.10 is bdr:0.1:round)."""
    from tirl.transforms import canonical_spec

    if given is None:
        return []
    try:
        return list(dict.fromkeys(canonical_spec(spec) for spec in as_list(f"{where}: test_transforms", given, str)))
    except UsageError as e:
        raise UsageError(f"{where}: test_transforms: {e}") from None


def denoiser_settings(where: str, given: Any) -> dict[str, dict[str, Any]]:
    """The `denoisers:` entry (a list of names, or name -> DenoiserConfig settings) as name -> the settings
    that differ from the defaults (so {clean_fraction: 0.0} is the plain aed, one fit and one row)."""
    from tirl.denoiser import DEFENSE_KIND, DenoiserConfig

    named = dict.fromkeys(as_list(f"{where}: denoisers", given, str), None) if not isinstance(given, dict) else given
    check_keys(f"{where}: denoisers", named, DENOISERS)
    defaults = {f.name: f.default for f in dataclasses.fields(DenoiserConfig) if f.name != "kind"}
    for defense, options in named.items():
        check_keys(f"{where}: denoisers.{defense}", options or {}, list(defaults))
        try:
            DenoiserConfig(kind=DEFENSE_KIND[defense], **(options or {})).validate()
        except UsageError as e:
            raise UsageError(f"{where}: denoisers.{defense}: {e}") from None
    return {defense: {k: v for k, v in (options or {}).items() if v != defaults[k]} for defense, options in named.items()}


def defense_cells(where: str, defenses: Any) -> list[tuple[str, dict[str, Any]]]:
    """(defense, hyperparameters) for every point of each defense's sweep, in file order."""
    check_keys(f"{where}: defenses", defenses, tuple(DEFENSE_PARAMS))
    cells = []
    for defense, variants in defenses.items():
        for params in variants if isinstance(variants, list) else [variants]:  # a list: swept one by one
            params = params or {}
            check_keys(f"{where}: defenses.{defense}", params, DEFENSE_PARAMS[defense])
            axes = {k: v if isinstance(v, list) else [v] for k, v in params.items()}
            for values in itertools.product(*axes.values()):
                cells.append((defense, dict(zip(axes, values))))
    return cells


def train_job(where: str, values: dict[str, Any], root: Path, threads: int) -> TrainJob:
    """The training job for one cell: its config resolved from the env preset and hashed."""
    from tirl.run import TrainConfig
    from tirl.train import validate

    d = TrainConfig(env_id=values["env_id"]).to_json()
    sac = values.pop("sac", None) or {}
    d.update(values)
    try:
        d["sac"].update(sac)
        config = TrainConfig.from_json(d).resolved()
        validate(config)
    except (TypeError, ValueError, AttributeError) as e:
        raise UsageError(f"{where}: bad training setting ({e})") from None
    except UsageError as e:
        raise UsageError(f"{where}: {e}") from None
    d = config.to_json()
    h = config_digest(d)
    return TrainJob(h, d, str((root / f"{config.env_id}-{config.defense}-s{config.seed}-{h[:8]}").absolute()),
                    threads)


def eval_settings(where: str, given: dict[str, Any]) -> dict[str, Any]:
    """The `evaluate:` section checked and completed with defaults."""
    from tirl.attacks import ATTACKS

    check_keys(f"{where}: evaluate", given, EVAL_KEYS)
    s = {**DEFAULT_EVAL, **given}
    s["attacks"] = as_list(f"{where}: evaluate.attacks", s["attacks"], str)
    for attack in s["attacks"]:
        if attack not in ATTACKS:
            raise UsageError(f"{where}: unknown attack {attack!r} in evaluate.attacks; valid: {', '.join(ATTACKS)}")
    s["threats"] = as_list(f"{where}: evaluate.threats", s["threats"], str)
    for threat in s["threats"]:
        if threat not in THREATS:
            raise UsageError(f"{where}: unknown threat {threat!r} in evaluate.threats; valid: {', '.join(THREATS)}")
    s["episodes"] = as_list(f"{where}: evaluate.episodes", s["episodes"], int)[0]
    if s["episodes"] < 1:
        raise UsageError(f"{where}: evaluate.episodes must be >= 1, got {s['episodes']}")
    if s["max_steps"] is not None and as_list(f"{where}: evaluate.max_steps", s["max_steps"], int)[0] < 1:
        raise UsageError(f"{where}: evaluate.max_steps must be >= 1, got {s['max_steps']}")
    as_list(f"{where}: evaluate.seed", s["seed"], int)
    if not as_list(f"{where}: evaluate.budget", s["budget"], (int, float))[0] > 0:
        raise UsageError(f"{where}: evaluate.budget must be > 0, got {s['budget']}")
    check_keys(f"{where}: evaluate.options", s["options"], PGD_OPTIONS)
    return s


def eps_for(where: str, eps: Any, env: str) -> list[float]:
    """The eps list for env: the grid's list, its entry for env, or the env preset's attack eps."""
    if isinstance(eps, dict):
        check_keys(f"{where}: evaluate.eps", eps, list(PRESETS))
        eps = eps.get(env)
    if eps is None:
        return [preset(env).attack_eps]
    values = as_list(f"{where}: evaluate.eps", eps, (int, float))
    if any(not 0 <= v < float("inf") for v in values):
        raise UsageError(f"{where}: evaluate.eps must be finite numbers >= 0, got {eps!r}")
    return [float(v) for v in values]


def eval_jobs(run: TrainJob, s: dict[str, Any], eps: list[float], threads: int,
              denoiser: DenoiserJob | None = None, spec: str | None = None) -> list[EvalJob]:
    """The natural job and one job per attack (over threats x eps) for a training job, or for the run
    with a denoiser in front of its actor (after that denoiser's job), or with the T a spec names."""
    from tirl.attacks import attack_class
    from tirl.denoiser import variant
    from tirl.transforms import from_spec

    options = {"seed": s["seed"], "max_steps": s["max_steps"], "budget": float(s["budget"]),
               "attack_options": s["options"]}
    if denoiser is not None:  # the denoiser job's hash: a refit with other settings is another cell
        options.update(defense=variant(denoiser.defense, json.loads(denoiser.options)), denoiser=denoiser.hash)
    if spec is not None:
        options.update(defense=spec)
    options = canonical(options)
    deps = (run.hash,) if denoiser is None else (run.hash, denoiser.hash)
    transform = denoiser.defense if denoiser else from_spec(spec).name if spec else run.config["defense"]
    cells = {NATURAL: (("none", 0.0),)}
    for attack in s["attacks"]:
        cls = attack_class(attack)
        if cls.applies_to(transform):  # codeword on VQ runs only, bin-flip on BDR; the adaptive ones white-box only
            cells[attack] = tuple((t, e) for t in s["threats"] if t in cls.threats for e in eps)
    jobs = []
    for attack, attack_cells in cells.items():
        if not attack_cells:
            continue
        h = digest({"run": run.hash, "attack": attack, "cells": attack_cells, "episodes": s["episodes"],
                    "options": options})
        jobs.append(EvalJob(h, run.hash, run.run_dir, attack, attack_cells, s["episodes"], options, threads, deps))
    return jobs


def superseded_cells(job: EvalJob, revisions: dict[tuple, int | None], defense: str) -> list[tuple[str, float]]:
    """The (threat, eps) cells of an evaluation job stored at a revision of its attack that a later fix changes
    (tirl.revisions); defense: the run's own (the agent has a T with it, or with a test-time denoiser or T)."""
    has_t = defense != "none" or job.settings.get("defense") is not None
    return [(threat, eps) for threat, eps in job.cells
            if (key := job.key(threat, eps)) in revisions
            and superseding(job.attack, revisions[key], threat, has_t)]


def dedupe(plan: Plan) -> Plan:
    """Drop repeated jobs (a cell listed twice, or in two blocks, is one job: its first, batched with its
    seeds if any of its listings asks for it)."""
    train: dict[str, TrainJob] = {}
    for job in plan.train:
        train.setdefault(job.hash, job).ensemble |= job.ensemble
    plan.train = list(train.values())
    plan.denoise, plan.evaluate, plan.certify = (first_of(jobs) for jobs in (plan.denoise, plan.evaluate, plan.certify))
    return plan


def first_of(jobs: list) -> list:
    """Each hash's first job, in order."""
    kept: dict[str, Any] = {}
    for job in jobs:
        kept.setdefault(job.hash, job)
    return list(kept.values())
