"""Emulator fault tolerance for population vector envs (reliability; not a paper concept).

A population runs P emulators side by side; one of them raising (a corrupted emulator state, a
native crash turned into an exception) must not end the other P − 1 members' runs.
:class:`RestartOnError` wraps one member's env: when ``step`` raises, it logs a warning, builds
a fresh env from the factory, resets it and ends the interrupted episode as a *truncation*
whose ``info`` carries ``emulator_restart=True``. The training loop then skips that
transition's update, drops the half episode from the introspection queue and marks its
``metrics.csv`` row as interrupted.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import gymnasium as gym

log = logging.getLogger(__name__)


class RestartOnError(gym.Wrapper):
    """Rebuild the wrapped env when its ``step`` raises.

    Args:
        make_env: factory of the env (called once now and once per restart).
        max_restarts: more restarts than this re-raise the error (a broken installation
            should fail, not loop forever).
    """

    def __init__(self, make_env: Callable[[], gym.Env], max_restarts: int = 100):
        super().__init__(make_env())
        self._make_env = make_env
        self.max_restarts = int(max_restarts)
        self.restarts = 0
        self._seed: int | None = None

    def reset(self, *, seed: int | None = None, options=None):
        if seed is not None:
            self._seed = seed
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        try:
            return self.env.step(action)
        except Exception as err:  # noqa: BLE001 - any emulator failure restarts the member
            if self.restarts >= self.max_restarts:
                raise
            self.restarts += 1
            log.warning("emulator raised %s: %s; restarting it (restart %d)", type(err).__name__, err,
                        self.restarts)
            try:
                self.env.close()
            except Exception:  # noqa: BLE001 - the broken emulator may not close cleanly
                pass
            self.env = self._make_env()
            obs, info = self.env.reset(seed=self._seed)
            info = dict(info, emulator_restart=True, emulator_error=f"{type(err).__name__}: {err}")
            return obs, 0.0, False, True, info
