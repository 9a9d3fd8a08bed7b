"""Super Mario Bros (NES) with the paper's 27 discrete features (§4.2).

``MarioFeaturesEnv`` drives the real NES emulator of ``gym-super-mario-bros`` /
``nes-py`` directly (one level, one life), reads the game's RAM after every agent
step, and returns

* observation: the 27-vector of :mod:`introspective_dqn.envs.mario_features`
  (float32, integer-valued, exact integer bounds in ``feature_low``/``feature_high``);
* action: ``Discrete(12)`` = (none, right, left) x (A jump) x (B run/fire), see ``ACTIONS``;
* reward: Mario AI benchmark-style points computed from RAM deltas (``RewardWeights``).

The emulator is not installed with the project's core dependencies; run
``scripts/install_mario.sh PYTHON`` (see ``docs/mario.md``). All choices are documented
in ``docs/mario.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np

from introspective_dqn.envs import mario_features as mf
from introspective_dqn.envs.faults import RestartOnError
from introspective_dqn.envs.retire import Retirable

ENV_ID = "introspective_dqn/MarioFeatures-v0"

# The paper's 12 actions, as NES button lists (JoypadSpace names), in this exact order.
ACTIONS: tuple[tuple[str, ...], ...] = (
    ("NOOP",),
    ("B",),
    ("A",),
    ("A", "B"),
    ("right",),
    ("right", "B"),
    ("right", "A"),
    ("right", "A", "B"),
    ("left",),
    ("left", "B"),
    ("left", "A"),
    ("left", "A", "B"),
)
# nes-py controller bitmask (its bit order, not the game's): right 0x80, left 0x40,
# down 0x20, up 0x10, start 0x08, select 0x04, B 0x02, A 0x01.
_BUTTON_BITS = {"right": 0x80, "left": 0x40, "B": 0x02, "A": 0x01, "NOOP": 0x00}
ACTION_BYTES: tuple[int, ...] = tuple(sum(_BUTTON_BITS[b] for b in a) for a in ACTIONS)
ACTION_NAMES: tuple[str, ...] = tuple("+".join(a) for a in ACTIONS)
N_ACTIONS = len(ACTIONS)

# RAM addresses used by the reward / termination code (features: mario_features.py).
RAM_SCORE = slice(0x7DD, 0x7E3)  # 6 decimal digits, x10 = displayed score
RAM_COINS = slice(0x7ED, 0x7EF)  # 2 decimal digits
RAM_TIME = slice(0x7F8, 0x7FB)  # 3 decimal digits
RAM_WORLD, RAM_STAGE = 0x75F, 0x75C
RAM_LIVES = 0x75A
RAM_GAME_MODE = 0x770  # 2 = end of world
FLAG_OR_BOWSER_TYPES = (0x31, 0x2D)  # enemy-slot types present at a stage end


@dataclass(frozen=True)
class RewardWeights:
    """Points per event. Defaults: Mario AI benchmark ``SystemOfValues`` (Karakovskiy);
    ``hurt``/``death`` are this project's choice (the benchmark has none); ``score`` (NES
    game points, off by default) lets one use the NES's own point system instead."""

    distance: float = 1.0  # per pixel of level-x change (signed: walking left costs)
    win: float = 1024.0  # reaching the flag pole (or the axe)
    mode: float = 32.0  # per power-up level gained (+) or lost (-): small 0, big 1, fire 2
    coin: float = 16.0  # per coin (coin counter increase, incl. ? block coins)
    kill: float = 42.0  # per enemy killed (any way)
    kill_by_fire: float = 4.0  # extra, killed while a fireball exploded
    kill_by_shell: float = 17.0  # extra, knocked out without a fireball (shell, block bump)
    kill_by_stomp: float = 12.0  # extra, stomped
    mushroom: float = 58.0  # power-up 0 -> 1
    fire_flower: float = 64.0  # power-up -> 2
    time_left: float = 8.0  # per in-game time unit left, paid at the flag
    hurt: float = -32.0  # per hit that costs a power-up level (on top of `mode`)
    death: float = -128.0  # dying (enemy, pit, time-out); ends the episode
    score: float = 0.0  # per NES game-score point (0 = not used)

    @classmethod
    def from_any(cls, value: RewardWeights | Mapping[str, float] | None) -> RewardWeights:
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        unknown = set(value) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown reward weight(s): {sorted(unknown)}")
        return cls(**dict(value))


EVENT_NAMES = (
    "distance",
    "win",
    "mode",
    "coin",
    "kill",
    "kill_by_fire",
    "kill_by_shell",
    "kill_by_stomp",
    "mushroom",
    "fire_flower",
    "time_left",
    "hurt",
    "death",
    "score",
)


def _digits(values: list[int]) -> int:
    n = 0
    for d in values:
        n = n * 10 + d
    return n


def _require_emulator():
    try:
        import gym_super_mario_bros  # noqa: F401
        from gym_super_mario_bros import SuperMarioBrosEnv
    except ImportError as exc:  # pragma: no cover - exercised only without the emulator
        raise ImportError(
            "MarioFeaturesEnv needs gym-super-mario-bros and nes-py; install them with "
            "`scripts/install_mario.sh <python>` (see docs/mario.md)"
        ) from exc
    return SuperMarioBrosEnv


class MarioFeaturesEnv(gym.Env):
    """One level of Super Mario Bros (NES), 27 features, 12 actions, points reward.

    Args:
        world, stage: the level (1..8, 1..4).
        frame_skip: NES frames (1/60 s) per agent step, the action held throughout.
        reward_weights: ``RewardWeights`` or a dict of some of its fields.
        max_steps: truncate after this many agent steps (None: never).
        front_rows: up-positive row offsets from Mario's cell of the 4 "obstacle in front"
            cells, in feature order (default (2, 1, 0, -1): top to bottom, the last one is the
            ground in front, so a gap reads as 0 there).
        front_cols: how many columns to the right of Mario's the obstacle column is.
        own_cell: how an enemy in Mario's own cell sets the within-1 bits: "pixel" (the
            direction of its pixel offset; all 8 when exactly centred), "all", or "ignore".
        no_enemy_value: value of closest-enemy dx and dy when no enemy is within +-10 cells.
        noop_max: if > 0, reset() runs a seeded random number in [0, noop_max] of NOOP
            agent steps, the only use of the seed (default 0: the seed changes nothing).
        seed: default seed of the first reset() (handy for vector envs).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(
        self,
        world: int = 1,
        stage: int = 1,
        frame_skip: int = 4,
        reward_weights: RewardWeights | Mapping[str, float] | None = None,
        max_steps: int | None = None,
        front_rows: Sequence[int] = mf.DEFAULT_FRONT_ROWS,
        front_cols: int = 1,
        own_cell: str = "pixel",
        no_enemy_value: int = mf.NO_ENEMY_VALUE,
        noop_max: int = 0,
        seed: int | None = None,
        render_mode: str | None = None,
    ):
        super().__init__()
        if frame_skip < 1:
            raise ValueError("frame_skip must be >= 1")
        if len(tuple(front_rows)) != 4:
            raise ValueError("front_rows must have 4 row offsets")
        if own_cell not in mf.OWN_CELL_MODES:
            raise ValueError(f"own_cell must be one of {mf.OWN_CELL_MODES}")
        if -mf.ENEMY_RANGE <= no_enemy_value <= mf.ENEMY_RANGE:
            raise ValueError("no_enemy_value must lie outside -10..10")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}")
        self.world, self.stage = int(world), int(stage)
        self.frame_skip = int(frame_skip)
        self.reward_weights = RewardWeights.from_any(reward_weights)
        self.max_steps = max_steps
        self.front_rows = tuple(int(r) for r in front_rows)
        self.front_cols = int(front_cols)
        self.own_cell = own_cell
        self.no_enemy_value = int(no_enemy_value)
        self.noop_max = int(noop_max)
        self.render_mode = render_mode
        self._default_seed = seed
        self.metadata = dict(self.metadata, render_fps=60 // self.frame_skip or 1)

        self.feature_names = mf.FEATURE_NAMES
        self.feature_low, self.feature_high = mf.feature_bounds(self.no_enemy_value)
        self.observation_space = gym.spaces.Box(
            low=self.feature_low.astype(np.float32),
            high=self.feature_high.astype(np.float32),
            dtype=np.float32,
        )
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.action_names = ACTION_NAMES
        self._w_by_name = dataclasses.asdict(self.reward_weights)

        SuperMarioBrosEnv = _require_emulator()
        self._nes = SuperMarioBrosEnv(target=(self.world, self.stage))
        self._native = self._nes._env
        self.ram = self._nes.ram  # live uint8[2048] view
        self._obs = np.zeros(mf.N_FEATURES, dtype=np.float32)
        self._done = True
        self._t = 0
        self._first_reset = True
        self._episode_return = 0.0

    # ------------------------------------------------------------------ RAM reads
    def _score(self) -> int:
        return _digits(self.ram[RAM_SCORE].tolist()) * 10

    def _coins(self) -> int:
        return _digits(self.ram[RAM_COINS].tolist())

    def _time(self) -> int:
        return _digits(self.ram[RAM_TIME].tolist())

    def _is_dying(self) -> bool:
        ps = self.ram[mf.RAM_PLAYER_STATE]
        return ps == 0x0B or ps == 0x06 or self.ram[mf.RAM_Y_VIEWPORT] > 1

    def _flag_get(self) -> bool:
        ram = self.ram
        if ram[RAM_GAME_MODE] == 2:
            return True
        if ram[mf.RAM_FLOAT_STATE] != 3:
            return False
        types = ram[mf.RAM_ENEMY_TYPE : mf.RAM_ENEMY_TYPE + mf.N_ENEMY_SLOTS].tolist()
        return any(t in FLAG_OR_BOWSER_TYPES for t in types)

    def _enemy_status(self) -> list[tuple[int, int]]:
        """Per slot: (type, state) of an active enemy, or (-1, -1)."""
        zp = self.ram[0:0x30].tolist()
        out = []
        for i in range(mf.N_ENEMY_SLOTS):
            t = zp[mf.RAM_ENEMY_TYPE + i]
            if zp[mf.RAM_ENEMY_ACTIVE + i] and t not in mf.NON_ENEMY_TYPES:
                out.append((t, zp[mf.RAM_ENEMY_STATE + i]))
            else:
                out.append((-1, -1))
        return out

    def _snapshot(self) -> None:
        ram = self.ram
        self._x = mf.mario_x(ram)
        self._y = mf.mario_y(ram)
        self._score_v = self._score()
        self._coins_v = self._coins()
        self._power = int(ram[mf.RAM_POWERUP])
        self._enemies = self._enemy_status()

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is None and self._first_reset:
            seed = self._default_seed
        self._first_reset = False
        super().reset(seed=seed)
        self._nes.reset()  # restores the emulator snapshot taken at the level start
        n_noop = int(self.np_random.integers(0, self.noop_max + 1)) if self.noop_max > 0 else 0
        for _ in range(n_noop * self.frame_skip):
            self._native.frame_advance(0)
        self._t = 0
        self._done = False
        self._episode_return = 0.0
        self._snapshot()
        self._x0, self._score0, self._coins0 = self._x, self._score_v, self._coins_v
        self._events = dict.fromkeys(EVENT_NAMES, 0.0)
        mf.extract_features(self.ram, 0, 0, self._obs, self.front_rows, self.front_cols,
                            self.own_cell, self.no_enemy_value)
        info = self._info(False, False, "")
        info["noop_steps"] = n_noop
        return self._obs.copy(), info

    def step(self, action):
        if self._done:
            # Stepping a finished episode (e.g. a vector env with autoreset disabled whose
            # caller has not reset this member yet): no emulation, no reward.
            return self._obs.copy(), 0.0, self._terminal, self._truncated, self._info(
                self._terminal_reason == "flag", self._terminal_reason == "death",
                self._terminal_reason)
        byte = ACTION_BYTES[int(action)]
        ram = self.ram
        native = self._native
        nes = self._nes
        dying = flag = False
        fire_hit = False
        for _ in range(self.frame_skip):
            native.frame_advance(byte)
            if ram[0x24] & 0x80 or ram[0x25] & 0x80:  # a fireball is exploding
                fire_hit = True
            if ram[mf.RAM_PLAYER_STATE] == 0x0B or ram[mf.RAM_Y_VIEWPORT] > 1 or ram[mf.RAM_PLAYER_STATE] == 0x06:
                dying = True
                break
            if ram[mf.RAM_FLOAT_STATE] == 3 or ram[RAM_GAME_MODE] == 2:
                if self._flag_get():
                    flag = True
                    break
            # the package's own per-frame housekeeping: skip area-change timers and the
            # "busy" states (pipes, level entry) the way SuperMarioBrosEnv.step does
            nes._skip_change_area()
            nes._skip_occupied_states()
        self._t += 1

        # ---- reward from RAM deltas
        w = self._w_by_name
        ev = {}
        x = mf.mario_x(ram)
        y = mf.mario_y(ram)
        ev["distance"] = x - self._x
        score = self._score()
        ev["score"] = score - self._score_v
        coins = self._coins()
        ev["coin"] = (coins - self._coins_v) % 100  # the counter wraps 99 -> 0 (1-up)
        power = int(ram[mf.RAM_POWERUP])
        dp = power - self._power
        ev["mode"] = dp
        ev["hurt"] = 1 if dp < 0 and not dying else 0
        ev["mushroom"] = 1 if self._power == 0 and power == 1 else 0
        ev["fire_flower"] = 1 if power == 2 and self._power != 2 else 0
        kills = stomps = knocks = 0
        enemies = self._enemy_status()
        for (t0, s0), (t1, s1) in zip(self._enemies, enemies, strict=False):
            if t0 < 0 or t1 != t0 or not mf.enemy_alive(s0) or mf.enemy_alive(s1):
                continue
            kills += 1
            if s1 & mf.ENEMY_STATE_KNOCKED:
                knocks += 1
            else:
                stomps += 1
        ev["kill"] = kills
        ev["kill_by_stomp"] = stomps
        ev["kill_by_fire"] = knocks if fire_hit else 0
        ev["kill_by_shell"] = 0 if fire_hit else knocks
        ev["death"] = 1 if dying else 0
        ev["win"] = 1 if flag else 0
        ev["time_left"] = self._time() if flag else 0
        reward = 0.0
        for k, v in ev.items():
            if v:
                reward += w[k] * v
                self._events[k] += v
        self._episode_return += reward

        # ---- observation
        dir_x = (x > self._x) - (x < self._x)
        dir_y = (y < self._y) - (y > self._y)  # up positive
        mf.extract_features(ram, dir_x, dir_y, self._obs, self.front_rows, self.front_cols,
                            self.own_cell, self.no_enemy_value)
        self._x, self._y, self._score_v, self._coins_v, self._power = x, y, score, coins, power
        self._enemies = enemies

        terminated = dying or flag
        truncated = (not terminated) and self.max_steps is not None and self._t >= self.max_steps
        reason = "flag" if flag else ("death" if dying else ("max_steps" if truncated else ""))
        if dying and self._time() == 0:
            reason = "time"
        self._done = terminated or truncated
        self._terminal, self._truncated, self._terminal_reason = terminated, truncated, reason
        info = self._info(flag, dying, reason)
        info["events"] = ev
        return self._obs.copy(), float(reward), terminated, truncated, info

    def _info(self, flag: bool, dying: bool, reason: str) -> dict[str, Any]:
        ram = self.ram
        return {
            "x_pos": self._x,
            "y_pos": self._y,
            "score": self._score_v,
            "coins": self._coins_v,
            "time": self._time(),
            "flag_get": bool(flag),
            "dead": bool(dying),
            "world": int(ram[RAM_WORLD]) + 1,
            "stage": int(ram[RAM_STAGE]) + 1,
            "powerup": self._power,
            "step": self._t,
            "end_reason": reason,
            "episode_return": self._episode_return,
            "episode_events": dict(self._events),
            "start_x": self._x0,
            "start_score": self._score0,
            "start_coins": self._coins0,
        }

    def render(self):
        if self.render_mode == "rgb_array":
            return np.array(self._nes.screen, copy=True)
        return None

    def close(self):
        nes = getattr(self, "_nes", None)
        if nes is not None and nes._env is not None:
            nes.close()
        self._nes = None

    # For tests / tools: direct RAM access and emulator snapshots.
    def dump_state(self):
        return self._nes.dump_state()


def _retirable(make_env):
    return Retirable(make_env())


def make_mario_vector_env(
    num_envs: int,
    seeds: Sequence[int | None] | int | None = None,
    mode: str = "sync",
    **env_kwargs,
) -> gym.vector.VectorEnv:
    """A population of ``MarioFeaturesEnv`` with autoreset DISABLED.

    The caller resets finished members itself:
    ``venv.reset(options={"reset_mask": done_mask})``. A finished member that is
    stepped before being reset returns its last observation, reward 0 and its
    terminal flags again (no emulation). ``seeds`` (a list, or an int s giving
    s, s+1, ...) become each member's default seed for its first reset.
    ``mode``: "sync" (one process) or "async" (one process per member, fork).
    Each member is wrapped in :class:`~introspective_dqn.envs.faults.RestartOnError`: an
    exception in one emulator restarts that member (a truncation with
    ``info["emulator_restart"]``), the others carry on; and in
    :class:`~introspective_dqn.envs.retire.Retirable`, so that a member past its episodes stops
    emulating (``set_attr("retired", ...)``, :func:`~introspective_dqn.envs.retire.retire_members`).
    """
    if isinstance(seeds, int):
        seeds = [seeds + i for i in range(num_envs)]
    if seeds is None:
        seeds = [None] * num_envs
    if len(seeds) != num_envs:
        raise ValueError(f"got {len(seeds)} seeds for {num_envs} envs")
    # each member's emulator restarts on its own if it raises (envs/faults.py), and stops once
    # its member has retired (envs/retire.py)
    fns = [partial(_retirable, partial(RestartOnError, partial(MarioFeaturesEnv, seed=s, **env_kwargs)))
           for s in seeds]
    disabled = gym.vector.AutoresetMode.DISABLED
    if mode == "sync":
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=disabled)
    if mode == "async":
        return gym.vector.AsyncVectorEnv(fns, autoreset_mode=disabled, context="fork")
    raise ValueError("mode must be 'sync' or 'async'")


__all__ = [
    "ACTIONS",
    "ACTION_BYTES",
    "ACTION_NAMES",
    "ENV_ID",
    "MarioFeaturesEnv",
    "RewardWeights",
    "make_mario_vector_env",
]
