"""Structured (dataclass) configs behind ``conf/``: typos and out-of-range values fail at once.

Every YAML option in ``conf/<group>/`` extends one of the schemas below through
its defaults list, so Hydra rejects unknown keys and wrong types while
composing, and :func:`to_object` (``OmegaConf.to_object``) runs each schema's
``__post_init__`` range checks.  Errors name the offending key, e.g.
``agent.lam must be in [0, 1], got 1.5``.

One config group per module: ``env`` (``introspective_dqn.envs``), ``agent``
(``introspective_dqn.learners``), ``qfunction`` (``introspective_dqn.qfunctions``),
``shaping`` (``introspective_dqn.core.shaping`` / ``potential`` / ``queue``) and
``similarity`` (``introspective_dqn.core.similarity``).  The rules between groups (which learner
takes which Q-function, what needs demos, where SIL and ``shaping.shape_at`` run, ...) are all in
:func:`check_combination`, which every run passes before it builds anything.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf


class ConfigError(ValueError):
    """A bad configuration value; its message names the key."""


class UserError(RuntimeError):
    """Bad input found at run time (a file, a directory); reported in one line.

    Defined here, not in ``introspective_dqn.train``: under ``python -m introspective_dqn.train``
    that module runs as ``__main__`` and the learners import a second copy of it, whose
    classes the CLI's ``except`` would not match.
    """


class NonFiniteError(UserError):
    """A member's TD error (hence Q, the weights, Φ or the reward) became NaN or infinite."""


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


# --------------------------------------------------------------------- env
@dataclass
class CartPoleConfig:
    name: str = "cartpole"
    #: time limit; reaching it is truncation (bootstrapped), not termination.
    #: 1000 > the 450–700-step paper demonstrations.
    max_steps: int = 1000
    #: observation box the tile coder maps (x, ẋ, θ, θ̇); values outside are clipped
    tile_low: list[float] = field(default_factory=lambda: [-2.4, -3.0, -0.2095, -3.5])
    tile_high: list[float] = field(default_factory=lambda: [2.4, 3.0, 0.2095, 3.5])
    #: default per-dimension σ of the raw-state Gaussian (eq. 1): one tile width,
    #: (tile_high − tile_low) / 10
    sigma: list[float] = field(default_factory=lambda: [0.48, 0.6, 0.0419, 0.7])
    #: pay each member's summed reward every K steps of its episode and at its end (0: off;
    #: introspective_dqn/envs/delay.py)
    reward_delay: int = 0

    def __post_init__(self):
        _check_box(self, 4)


def _check_box(e, d: int) -> None:
    """The range checks of a tile-coded env config (``d``: observation dimensions)."""
    _check(e.max_steps >= 1, f"env.max_steps must be >= 1, got {e.max_steps}")
    _check(len(e.sigma) == d and all(s > 0 for s in e.sigma), f"env.sigma needs {d} values > 0, got {e.sigma}")
    _check(len(e.tile_low) == d and len(e.tile_high) == d, f"env.tile_low/tile_high need {d} values")
    _check(all(h > lo for lo, h in zip(e.tile_low, e.tile_high, strict=True)),
           "env.tile_high must exceed env.tile_low in every dimension")
    _check(e.reward_delay >= 0, f"env.reward_delay must be >= 0, got {e.reward_delay}")


@dataclass
class MountainCarConfig:
    """MountainCar-v0 (introspective_dqn/envs/classic.py): −1 a step until the goal."""

    name: str = "mountaincar"
    #: time limit (truncation); gymnasium's MountainCar-v0 cap
    max_steps: int = 200
    #: observation box of the tile coder (position, velocity): the observation space
    tile_low: list[float] = field(default_factory=lambda: [-1.2, -0.07])
    tile_high: list[float] = field(default_factory=lambda: [0.6, 0.07])
    #: σ of the raw-state Gaussian (eq. 1): a tenth of each range
    sigma: list[float] = field(default_factory=lambda: [0.18, 0.014])
    reward_delay: int = 0

    def __post_init__(self):
        _check_box(self, 2)


@dataclass
class AcrobotConfig:
    """Acrobot-v1 (introspective_dqn/envs/classic.py): −1 a step, 0 on the terminal step."""

    name: str = "acrobot"
    #: time limit (truncation); gymnasium's Acrobot-v1 cap
    max_steps: int = 500
    #: observation box (cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2): the observation space
    tile_low: list[float] = field(default_factory=lambda: [-1.0, -1.0, -1.0, -1.0, -12.566370614359172, -28.274333882308138])
    tile_high: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0, 12.566370614359172, 28.274333882308138])
    #: σ of the raw-state Gaussian (eq. 1): a tenth of each range
    sigma: list[float] = field(default_factory=lambda: [0.2, 0.2, 0.2, 0.2, 2.5132741228718345, 5.654866776461628])
    reward_delay: int = 0

    def __post_init__(self):
        _check_box(self, 6)


@dataclass
class MarioRewardConfig:
    """Points per event (Mario AI benchmark's SystemOfValues; hurt and death are ours)."""

    distance: float = 1.0
    win: float = 1024.0
    mode: float = 32.0
    coin: float = 16.0
    kill: float = 42.0
    kill_by_fire: float = 4.0
    kill_by_shell: float = 17.0
    kill_by_stomp: float = 12.0
    mushroom: float = 58.0
    fire_flower: float = 64.0
    time_left: float = 8.0
    hurt: float = -32.0
    death: float = -128.0
    score: float = 0.0

    def __post_init__(self):
        _check(self.hurt <= 0 and self.death <= 0, "env.reward.hurt and env.reward.death must be <= 0")


@dataclass
class MarioConfig:
    name: str = "mario"
    world: int = 1
    stage: int = 1
    frame_skip: int = 4
    #: agent steps before truncation (the in-game timer ends the episode earlier)
    max_steps: int = 2000
    #: population of emulators as a gymnasium vector env: sync (one process) | async
    vector_mode: str = "sync"
    reward: MarioRewardConfig = field(default_factory=MarioRewardConfig)
    #: σ of the raw-state Gaussian (paper §4.2: σ = 0.5 for RLfD), one value for all 27 features
    sigma: list[float] = field(default_factory=lambda: [0.5])
    #: pay each member's summed reward every K steps of its episode and at its end (0: off)
    reward_delay: int = 0

    def __post_init__(self):
        _check(self.reward_delay >= 0, f"env.reward_delay must be >= 0, got {self.reward_delay}")
        _check(1 <= self.world <= 8, f"env.world must be in 1..8, got {self.world}")
        _check(1 <= self.stage <= 4, f"env.stage must be in 1..4, got {self.stage}")
        _check(self.frame_skip >= 1, f"env.frame_skip must be >= 1, got {self.frame_skip}")
        _check(self.max_steps >= 1, f"env.max_steps must be >= 1, got {self.max_steps}")
        _check(self.vector_mode in ("sync", "async"), f"env.vector_mode must be sync|async, got {self.vector_mode}")
        _check(all(s > 0 for s in self.sigma), f"env.sigma must be > 0, got {self.sigma}")


# ------------------------------------------------------------------- agent
@dataclass
class QLambdaConfig:
    name: str = "q_lambda"
    gamma: float = 1.0
    lam: float = 0.25
    #: step size; with normalize_alpha each of the n active features moves by alpha / n
    #: (alpha is the step size of Q(s, a)), otherwise every active weight moves by alpha
    alpha: float = 0.0625
    normalize_alpha: bool = True
    epsilon: float = 0.05
    #: truncated trace: keep the last K steps, (γλ)^K < trace_threshold
    trace_threshold: float = 1e-4
    max_trace_len: int = 64
    #: the tile loop's implementation: numba (the compiled step, introspective_dqn/kernels) |
    #: torch (the reference, and the CUDA path) | auto (numba where its kernels cover the config)
    backend: str = "auto"
    #: self-imitation (Oh et al. 2018) from the introspective queue: each step, one stored (s, a, R) per
    #: member moves Q(s, a) toward R by alpha * sil_weight * max(R - Q(s, a), 0); 0 is off
    sil_weight: float = 0.0

    def __post_init__(self):
        _check(self.sil_weight >= 0.0, f"agent.sil_weight must be >= 0, got {self.sil_weight}")
        _check(self.backend in ("auto", "numba", "torch"), f"agent.backend must be auto|numba|torch, got {self.backend}")
        _check(0.0 <= self.gamma <= 1.0, f"agent.gamma must be in [0, 1], got {self.gamma}")
        _check(0.0 <= self.lam <= 1.0, f"agent.lam must be in [0, 1], got {self.lam}")
        _check(self.alpha > 0.0, f"agent.alpha must be > 0, got {self.alpha}")
        _check(0.0 <= self.epsilon <= 1.0, f"agent.epsilon must be in [0, 1], got {self.epsilon}")
        _check(0.0 <= self.trace_threshold < 1.0, f"agent.trace_threshold must be in [0, 1), got {self.trace_threshold}")
        _check(self.max_trace_len >= 1, f"agent.max_trace_len must be >= 1, got {self.max_trace_len}")


@dataclass
class DQNConfig:
    """DQN from TorchRL parts; CleanRL's CartPole defaults (``dqn.py``)."""

    name: str = "dqn"
    gamma: float = 0.99
    lr: float = 2.5e-4
    buffer_size: int = 10_000
    batch_size: int = 128
    #: env frames before the first gradient step (CleanRL: 10k)
    learning_starts: int = 10_000
    #: env frames per collector batch
    train_frequency: int = 10
    #: gradient steps per collector batch (the RL Zoo's gradient_steps; -1 there is train_frequency here)
    gradient_steps: int = 1
    #: env frames between target-network syncs (HardUpdate); with tau < 1 a SoftUpdate every step
    target_update: int = 500
    tau: float = 1.0
    double_dqn: bool = False
    eps_start: float = 1.0
    eps_end: float = 0.05
    #: ε anneals linearly from eps_start to eps_end over this fraction of the run
    exploration_fraction: float = 0.5
    #: value estimator: td0 | td_lambda (TD(λ) over [B, T] slices from a SliceSampler)
    estimator: str = "td0"
    lmbda: float = 0.9
    slice_len: int = 8
    #: run length (env frames) when train.frames is null; DQN ignores train.episodes
    total_frames: int = 50_000
    max_grad_norm: float | None = 10.0
    #: torchrl: one member on DQNLoss/EGreedyModule/ReplayBuffer (runners/dqn.py); stacked: P members
    #: in one process (learners/dqn_population.py); auto: torchrl at population=1, else stacked
    learner: str = "auto"
    #: self-imitation (Oh et al. 2018) from the introspective queue: each gradient step adds
    #: sil_weight * mean ½·max(R − Q(s, a), 0)² over batch_size stored (s, a, R); 0 is off
    sil_weight: float = 0.0

    def __post_init__(self):
        _check(self.sil_weight >= 0.0, f"agent.sil_weight must be >= 0, got {self.sil_weight}")
        _check(0.0 <= self.gamma <= 1.0, f"agent.gamma must be in [0, 1], got {self.gamma}")
        _check(self.learner in ("auto", "torchrl", "stacked"),
               f"agent.learner must be auto, torchrl or stacked, got {self.learner}")
        _check(self.lr > 0.0, f"agent.lr must be > 0, got {self.lr}")
        _check(self.buffer_size >= 1, f"agent.buffer_size must be >= 1, got {self.buffer_size}")
        _check(self.batch_size >= 1, f"agent.batch_size must be >= 1, got {self.batch_size}")
        _check(self.learning_starts >= 0, f"agent.learning_starts must be >= 0, got {self.learning_starts}")
        _check(self.train_frequency >= 2, f"agent.train_frequency must be >= 2, got {self.train_frequency}")
        _check(self.gradient_steps >= 1, f"agent.gradient_steps must be >= 1, got {self.gradient_steps}")
        _check(self.target_update >= 1, f"agent.target_update must be >= 1, got {self.target_update}")
        _check(0.0 < self.tau <= 1.0, f"agent.tau must be in (0, 1], got {self.tau}")
        _check(0.0 <= self.eps_end <= self.eps_start <= 1.0,
               f"agent.eps_start/eps_end must satisfy 0 <= eps_end <= eps_start <= 1, got {self.eps_start}, {self.eps_end}")
        _check(0.0 < self.exploration_fraction <= 1.0,
               f"agent.exploration_fraction must be in (0, 1], got {self.exploration_fraction}")
        _check(self.estimator in ("td0", "td_lambda"), f"agent.estimator must be td0|td_lambda, got {self.estimator}")
        _check(0.0 <= self.lmbda <= 1.0, f"agent.lmbda must be in [0, 1], got {self.lmbda}")
        _check(self.slice_len >= 2, f"agent.slice_len must be >= 2, got {self.slice_len}")
        _check(self.estimator != "td_lambda" or self.batch_size % self.slice_len == 0,
               f"agent.batch_size must be a multiple of agent.slice_len for td_lambda, got {self.batch_size}, {self.slice_len}")
        _check(self.total_frames >= 1, f"agent.total_frames must be >= 1, got {self.total_frames}")
        _check(self.max_grad_norm is None or self.max_grad_norm > 0,
               f"agent.max_grad_norm must be > 0 or null, got {self.max_grad_norm}")


# --------------------------------------------------------------- qfunction
@dataclass
class TileConfig:
    name: str = "tile"
    n_tilings: int = 16
    bins: int = 10
    #: fold tiles into a table of this size (None: one weight per tile)
    hash_size: int | None = None
    #: grid: n_tilings grids over all dims (bins per dim) | pairs: n_tilings 2-D bins × bins grids
    #: per variable pair (docs/deviations.md, "Calibrating the baseline")
    layout: str = "grid"
    #: Q₀(s, a) of every state and action (each weight starts at init / n_active); Alg. 1: 0
    init: float = 0.0

    def __post_init__(self):
        _check(self.n_tilings >= 1, f"qfunction.n_tilings must be >= 1, got {self.n_tilings}")
        _check(self.layout in ("grid", "pairs"), f"qfunction.layout must be grid or pairs, got {self.layout!r}")
        _check(abs(self.init) < float("inf"), f"qfunction.init must be finite, got {self.init}")
        _check(self.bins >= 1, f"qfunction.bins must be >= 1, got {self.bins}")
        _check(self.hash_size is None or self.hash_size >= 1, f"qfunction.hash_size must be >= 1, got {self.hash_size}")


@dataclass
class MLPConfig:
    """Q-network obs → hidden… → A (ReLU); the last hidden layer is the embedding h(s)."""

    name: str = "mlp"
    hidden: list[int] = field(default_factory=lambda: [120, 84])
    #: neural Q(λ) only: step size of the semi-gradient trace update (Adam's learning rate, or SGD's α)
    alpha: float = 1e-3
    #: neural Q(λ) only: adam (Adam on the step −δe) | sgd (θ ← θ + αδe, Sutton & Barto §12.10)
    optimizer: str = "adam"

    def __post_init__(self):
        _check(len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
               f"qfunction.hidden needs >= 1 layer sizes >= 1, got {self.hidden}")
        _check(self.alpha > 0.0, f"qfunction.alpha must be > 0, got {self.alpha}")
        _check(self.optimizer in ("adam", "sgd"), f"qfunction.optimizer must be adam|sgd, got {self.optimizer!r}")


# ----------------------------------------------------------------- shaping
@dataclass
class ShapingConfig:
    #: none | introspective | rlfd
    name: str = "none"
    #: ρ, the potential's scale (paper CartPole: 0.2)
    rho: float = 0.2
    #: priority-queue capacity qs (the paper gives none; see docs/deviations.md)
    capacity: int = 1000
    #: max_product (eq. 4 as printed) | nearest (§3.2's text)
    mode: str = "max_product"
    #: a' in F = γΦ(s', a') − Φ(s, a) for the TorchRL transform: taken (the next action
    #: actually taken) | greedy (argmax Q(s', ·) at collection time); see transforms.py
    next_action: str = "taken"
    #: ρ over a member's episodes e (paper §5 future work): constant | linear | exponential.
    #: linear: ρ + (rho_end − ρ)·min(1, e/rho_decay_episodes);
    #: exponential: rho_end + (ρ − rho_end)·exp(−e/rho_decay_episodes)
    rho_schedule: str = "constant"
    rho_end: float = 0.0
    rho_decay_episodes: int = 500
    #: DQN (agent.learner=stacked): where F enters the replayed reward. collection: F under the
    #: queue at collection time, stored with the transition; sample: F = γΦ(s', â)(1 − terminal)
    #: − Φ(s, a) under the current queue at each replay sample (â greedy under the online net)
    shape_at: str = "collection"
    #: the γ of F = γΦ(s′, a′) − Φ(s, a); null: the agent's γ (the only choice that keeps the
    #: optimal policy, Ng et al. 1999). An ablation knob: 1.0 drops the −(1 − γ)Φ(s, a) that
    #: F adds per step when γ < 1
    gamma: float | None = None
    #: introspective Φ's scale: none (eq. 4) | q_range (eq. 4 divided by the member's queue q
    #: range, max q − min q over its entries, so Φ stays within about ρ whatever the returns' scale)
    normalize: str = "none"
    #: introspective Φ's zero for q: none (eq. 4 as printed, Φ = ρ·max g·q) | queue_min (q minus the
    #: member's lowest queued q) | env_min (q minus the worst return the env allows). With q < 0
    #: (−1 a step) eq. 4's max goes to far entries, where g·q ≈ 0; a floor keeps the best states
    #: attractive (docs/deviations.md, "Negative returns")
    q_floor: str = "none"
    #: what a time-limited (truncated) episode offers the queue: offer (eq. 3 on its steps, as for any
    #: episode) | drop (only episodes that terminate are offered). On a −1-a-step task the cut hides
    #: the rest of the episode, so the last steps of a failed episode get q ≈ −1, the best in the
    #: queue (docs/deviations.md, "Truncated episodes in the queue"). Also the self-imitation queue's
    truncated: str = "offer"

    def __post_init__(self):
        _check(self.truncated in ("offer", "drop"), f"shaping.truncated must be offer|drop, got {self.truncated}")
        _check(self.q_floor in ("none", "queue_min", "env_min"),
               f"shaping.q_floor must be none|queue_min|env_min, got {self.q_floor}")
        _check(self.gamma is None or 0.0 <= self.gamma <= 1.0, f"shaping.gamma must be in [0, 1] or null, got {self.gamma}")
        _check(self.normalize in ("none", "q_range"), f"shaping.normalize must be none|q_range, got {self.normalize}")
        _check(self.normalize == "none" or self.name != "rlfd",
               f"shaping.normalize={self.normalize} is for shaping=introspective (RLfD's Φ has no q)")
        _check(self.shape_at in ("collection", "sample"),
               f"shaping.shape_at must be collection|sample, got {self.shape_at}")
        _check(self.name in ("none", "introspective", "rlfd"),
               f"shaping.name must be none|introspective|rlfd, got {self.name}")
        _check(self.rho >= 0.0, f"shaping.rho must be >= 0, got {self.rho}")
        _check(self.capacity >= 1, f"shaping.capacity must be >= 1, got {self.capacity}")
        _check(self.mode in ("max_product", "nearest"), f"shaping.mode must be max_product|nearest, got {self.mode}")
        _check(self.next_action in ("taken", "greedy"), f"shaping.next_action must be taken|greedy, got {self.next_action}")
        _check(self.rho_schedule in ("constant", "linear", "exponential"),
               f"shaping.rho_schedule must be constant|linear|exponential, got {self.rho_schedule}")
        _check(self.rho_end >= 0.0, f"shaping.rho_end must be >= 0, got {self.rho_end}")
        _check(self.rho_decay_episodes >= 1, f"shaping.rho_decay_episodes must be >= 1, got {self.rho_decay_episodes}")

    def f_gamma(self, agent_gamma):
        """The γ of F: ``shaping.gamma`` if set, else the agent's (a float or the members' ``[P]`` γ)."""
        return agent_gamma if self.gamma is None else float(self.gamma)


@dataclass
class SimilarityConfig:
    #: raw (Gaussian on the observation, eq. 1) | embedding (Gaussian on the Q-network's
    #: penultimate activations, qfunction=mlp) | tile (fraction of shared tiles)
    name: str = "raw"
    #: raw: per-dimension std of the Gaussian (None: the env's default)
    sigma: list[float] | None = None
    #: embedding: isotropic bandwidth (None: median heuristic, re-estimated at each refresh)
    bandwidth: float | None = None
    #: embedding: re-embed the queue every N gradient updates (None: at each target sync)
    refresh_every: int | None = None
    #: embedding: a factor on the median-heuristic bandwidth (ignored with a fixed bandwidth)
    bandwidth_scale: float = 1.0

    def __post_init__(self):
        _check(self.name in ("raw", "embedding", "tile"), f"similarity.name must be raw|embedding|tile, got {self.name}")
        _check(self.sigma is None or all(s > 0 for s in self.sigma), f"similarity.sigma must be > 0, got {self.sigma}")
        _check(self.bandwidth is None or self.bandwidth > 0, f"similarity.bandwidth must be > 0, got {self.bandwidth}")
        _check(self.bandwidth_scale > 0, f"similarity.bandwidth_scale must be > 0, got {self.bandwidth_scale}")
        _check(self.refresh_every is None or self.refresh_every >= 1,
               f"similarity.refresh_every must be >= 1, got {self.refresh_every}")


# ------------------------------------------------------------------- train
@dataclass
class TrainConfig:
    #: episodes per member (the run stops when every member has finished this many)
    episodes: int | None = 200
    #: or env steps per member (whichever comes first when both are set)
    frames: int | None = None
    #: write checkpoint.pt (atomically) every this many env steps per member (None: only on
    #: a signal and at the end)
    checkpoint_every: int | None = None
    #: tile Q(λ): when at most half of a population's rows are members still training, rebuild it
    #: for those alone (runners/compaction.py; the same rows either way). false: keep every row
    compact: bool = True

    def __post_init__(self):
        _check(self.checkpoint_every is None or self.checkpoint_every >= 1,
               f"train.checkpoint_every must be >= 1, got {self.checkpoint_every}")
        _check(self.episodes is not None or self.frames is not None, "set train.episodes or train.frames")
        _check(self.episodes is None or self.episodes >= 1, f"train.episodes must be >= 1, got {self.episodes}")
        _check(self.frames is None or self.frames >= 1, f"train.frames must be >= 1, got {self.frames}")


@dataclass
class LoggingConfig:
    tensorboard: bool = True
    #: a progress bar on a terminal (refreshed at most twice a second)
    progress: bool = True
    #: also when stderr is not a terminal (a log file, a batch job); off, a non-TTY log stays quiet
    progress_non_tty: bool = False
    #: env steps between TensorBoard scalar summaries (losses, SPS, queue)
    log_every: int = 1000

    def __post_init__(self):
        _check(self.log_every >= 1, f"logging.log_every must be >= 1, got {self.log_every}")


@dataclass
class Config:
    env: Any = MISSING
    agent: Any = MISSING
    qfunction: Any = MISSING
    shaping: Any = MISSING
    similarity: Any = MISSING
    train: TrainConfig = field(default_factory=TrainConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    seed: int = 0
    #: P independent members trained as one batch; member k uses seed + k
    population: int = 1
    device: str = "cpu"
    #: torch intra-op threads; 1 is fastest for the small per-step tensors (and avoids
    #: OpenMP spin-waits when several runs share the cores)
    threads: int = 1
    #: demonstration file (docs/demo-format.md) or None
    demos: str | None = None
    #: resume from checkpoint.pt in the run directory if there is one
    resume: bool = True
    #: with resume=false, allow reusing a run directory that already holds a run
    overwrite: bool = False
    #: key of the run summary returned to Hydra (a float, for sweepers such as Optuna),
    #: e.g. mean_last100_return; None returns the whole summary
    objective: str | None = None

    def __post_init__(self):
        _check(self.population >= 1, f"population must be >= 1, got {self.population}")
        _check(self.threads >= 1, f"threads must be >= 1, got {self.threads}")
        _check(self.seed >= 0, f"seed must be >= 0, got {self.seed}")
        _check(self.device == "cpu" or self.device.startswith("cuda"), f"device must be cpu or cuda[:N], got {self.device}")


def stacked_dqn(cfg: Config) -> bool:
    """Whether ``agent=dqn`` trains on the stacked P-member learner (``agent.learner``; ``auto``:
    the TorchRL one-member learner at ``population=1``, the stacked one above, and the stacked one
    whenever ``agent.sil_weight > 0``: only it has the self-imitation loss)."""
    return cfg.agent.name == "dqn" and (cfg.agent.learner == "stacked" or (
        cfg.agent.learner == "auto" and (cfg.population > 1 or cfg.agent.sil_weight > 0)))


def check_combination(cfg: Config) -> None:
    """The rules *between* config groups, in one place; a :class:`ConfigError` naming the keys.

    Each group's own ranges are checked by its dataclass when the config is built
    (``__post_init__``).  These rules need several groups at once, so they run when a run starts
    (:func:`introspective_dqn.runners.run_training`, once per job).  A component still refuses
    what it cannot build from a valid config (an env it does not know, a compiled backend that
    does not cover a config, a demos file that does not fit the env)."""
    a, q, sh, sim = cfg.agent, cfg.qfunction, cfg.shaping, cfg.similarity
    sil = getattr(a, "sil_weight", 0.0) > 0
    stacked = stacked_dqn(cfg)
    if a.name == "dqn" and not stacked and cfg.population != 1:
        raise ConfigError("agent.learner=torchrl trains one member per process: set population=1, or "
                          "agent.learner=stacked for P members in one process (docs/deviations.md)")
    if stacked and q.name != "mlp":
        raise ConfigError("agent.learner=stacked needs qfunction=mlp")
    if a.name == "dqn" and q.name == "tile" and q.init != 0.0:
        raise ConfigError("qfunction.init is only implemented for agent=q_lambda (the DQN tile head starts at 0)")
    if a.name == "q_lambda" and q.name == "mlp" and cfg.device != "cpu":
        raise ConfigError("agent=q_lambda qfunction=mlp runs on device=cpu")
    if sh.shape_at != "collection" and not stacked:
        raise ConfigError("shaping.shape_at=sample needs agent=dqn agent.learner=stacked (a replay buffer)")
    if sh.truncated != "offer" and not ((a.name == "q_lambda" and q.name == "tile") or stacked):
        raise ConfigError(f"shaping.truncated={sh.truncated} is implemented for the tile Q(λ) loop and the "
                          f"stacked DQN (agent.learner=stacked), not agent={a.name} qfunction={q.name}")
    if sil and a.name == "dqn" and not stacked:
        raise ConfigError("agent.sil_weight > 0 needs agent.learner=stacked or auto (the TorchRL DQNLoss "
                          "learner has no self-imitation loss)")
    if sil and a.name == "q_lambda" and q.name == "mlp":
        raise ConfigError("agent.sil_weight > 0 is implemented for qfunction=tile and agent=dqn, not the neural "
                          "Q(λ) (agent=q_lambda qfunction=mlp)")
    if sil and sh.name == "rlfd":
        raise ConfigError("agent.sil_weight > 0 needs shaping=none or shaping=introspective (shaping=rlfd keeps no queue)")
    if sh.name == "none" and not sil and cfg.demos is not None:
        raise ConfigError("demos= is only used with shaping=introspective or shaping=rlfd (or agent.sil_weight > 0)")
    if sh.name == "rlfd" and cfg.demos is None:
        raise ConfigError("shaping=rlfd needs demos=PATH (Brys et al. 2015 shape from demonstrations)")
    if sh.name != "none" and sim.name == "embedding" and q.name != "mlp":
        raise ConfigError("similarity=embedding needs qfunction=mlp (the Q-network's penultimate layer)")
    if sh.name != "none" and sim.name == "tile" and (q.name != "tile" or not hasattr(cfg.env, "tile_low")):
        raise ConfigError(f"similarity=tile needs qfunction=tile on a tile-coded env (not env={cfg.env.name})")


SCHEMAS = {
    "env": {"cartpole": CartPoleConfig, "mario": MarioConfig, "mountaincar": MountainCarConfig,
            "acrobot": AcrobotConfig},
    "agent": {"q_lambda": QLambdaConfig, "dqn": DQNConfig},
    "qfunction": {"tile": TileConfig, "mlp": MLPConfig},
    "shaping": {"shaping": ShapingConfig},
    "similarity": {"similarity": SimilarityConfig},
}


def register_configs() -> None:
    """Register the schemas as ``<group>/<name>_schema`` for the YAML files to extend."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    for group, options in SCHEMAS.items():
        for name, node in options.items():
            cs.store(group=group, name=f"{name}_schema", node=node)


def to_object(cfg: DictConfig) -> Config:
    """Instantiate the dataclasses, running every range check."""
    return OmegaConf.to_object(cfg)
