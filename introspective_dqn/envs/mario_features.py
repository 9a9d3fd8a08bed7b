"""Pure RAM -> feature code for the 27-feature Super Mario Bros (NES) domain.

Nothing here touches the emulator: every function reads a ``uint8[2048]`` RAM
array (``SuperMarioBrosEnv.ram``), so the code can be unit-tested on
hand-made RAM images. See ``docs/mario.md`` for every choice made here.

Coordinates
-----------
* Cells are the NES's 16x16 metatiles. Columns are absolute level columns.
  Rows are screen metatile rows 0..12 (row r covers tile-map y 32+16r..48+16r).
* Mario's cell: column ``(x + 8) // 16`` (x = level x of his left edge), row
  ``(y - 8) // 16`` with ``y = (ram[0xB5] - 1) * 256 + ram[0xCE]`` (the centre
  of the lower half of his 16x32 box: small Mario's body, big Mario's legs).
  Standing on 1-1's ground that is row 10, the ground being rows 11-12.
* An enemy's cell: column ``(ex + 8) // 16``, row ``(ey - 16) // 16``.
* ``dx = enemy column - Mario column`` (east positive),
  ``dy = Mario row - enemy row`` (UP positive).
"""

from __future__ import annotations

import numpy as np

FEATURE_NAMES: tuple[str, ...] = (
    "can_jump",
    "on_ground",
    "can_shoot",
    "dir_x",
    "dir_y",
    "obstacle_front_0",  # the 4 cells of the column in front, in the order of front_rows
    "obstacle_front_1",
    "obstacle_front_2",
    "obstacle_front_3",
    "enemy_near_N",
    "enemy_near_NE",
    "enemy_near_E",
    "enemy_near_SE",
    "enemy_near_S",
    "enemy_near_SW",
    "enemy_near_W",
    "enemy_near_NW",
    "enemy_mid_N",
    "enemy_mid_NE",
    "enemy_mid_E",
    "enemy_mid_SE",
    "enemy_mid_S",
    "enemy_mid_SW",
    "enemy_mid_W",
    "enemy_mid_NW",
    "closest_enemy_dx",
    "closest_enemy_dy",
)
N_FEATURES = len(FEATURE_NAMES)
assert N_FEATURES == 27

# Indices into the 27-vector.
I_CAN_JUMP, I_ON_GROUND, I_CAN_SHOOT, I_DIR_X, I_DIR_Y = 0, 1, 2, 3, 4
I_OBSTACLE = 5  # 5..8
I_NEAR = 9  # 9..16, order N, NE, E, SE, S, SW, W, NW
I_MID = 17  # 17..24, same order
I_DX, I_DY = 25, 26

DIRECTIONS = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
# (sign dx, sign dy) -> direction index; dy is up-positive.
_DIR_INDEX = {
    (0, 1): 0,
    (1, 1): 1,
    (1, 0): 2,
    (1, -1): 3,
    (0, -1): 4,
    (-1, -1): 5,
    (-1, 0): 6,
    (-1, 1): 7,
}

# Default choices (documented in docs/mario.md).
DEFAULT_FRONT_ROWS = (2, 1, 0, -1)  # up-positive row offsets from Mario's cell, top to bottom
NO_ENEMY_VALUE = 11  # closest dx = dy = 11 means "no enemy within +-10 cells"
ENEMY_RANGE = 10
OWN_CELL_MODES = ("pixel", "all", "ignore")

# --- RAM addresses (SMB1) ---
RAM_FLOAT_STATE = 0x1D  # 0 on ground, 1 jumping, 2 falling, 3 flag pole
RAM_PLAYER_STATE = 0x0E  # 8 normal, 0x0B dying, 0x06 dead
RAM_X_PAGE, RAM_X = 0x6D, 0x86
RAM_Y, RAM_Y_VIEWPORT = 0xCE, 0xB5
RAM_POWERUP = 0x756  # 0 small, 1 big, 2 fire
RAM_FIREBALL = (0x24, 0x25)
RAM_JOYPAD_PREV = 0x74A  # saved joypad bits, game order: A = 0x80
RAM_ENEMY_ACTIVE, RAM_ENEMY_TYPE, RAM_ENEMY_STATE = 0x0F, 0x16, 0x1E
RAM_ENEMY_X_PAGE, RAM_ENEMY_X, RAM_ENEMY_Y, RAM_ENEMY_Y_VIEWPORT = 0x6E, 0x87, 0xCF, 0xB6
RAM_TILES = 0x500
N_ENEMY_SLOTS = 5

ENEMY_STATE_STOMPED = 0x04  # a stomped Goomba (flattened) / a stomped Koopa
ENEMY_STATE_KNOCKED = 0x20  # bit set when killed by fireball, shell or block bump

# Enemy-slot types that are not enemies (lifts, flag, springs, ...): 0x24-0x2C, 0x30-0x35.
NON_ENEMY_TYPES = frozenset(list(range(0x24, 0x2D)) + list(range(0x30, 0x36)))
_IS_ENEMY_TYPE = np.ones(256, dtype=bool)
_IS_ENEMY_TYPE[list(NON_ENEMY_TYPES)] = False

# Metatiles that are not solid: empty 0x00, coins 0xC2/0xC3, flag pole 0x24/0x25,
# 0x26, 0x89, 0x5F, 0x60 (background decorations).
NON_SOLID_TILES = (0x00, 0xC2, 0xC3, 0x24, 0x25, 0x26, 0x89, 0x5F, 0x60)
SOLID_TILE = np.ones(256, dtype=bool)
SOLID_TILE[list(NON_SOLID_TILES)] = False
_SOLID_LIST = SOLID_TILE.tolist()


def feature_bounds(no_enemy_value: int = NO_ENEMY_VALUE) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature integer (low, high) bounds, inclusive."""
    low = np.zeros(N_FEATURES, dtype=np.int64)
    high = np.ones(N_FEATURES, dtype=np.int64)
    low[I_DIR_X] = low[I_DIR_Y] = -1
    lo = min(-ENEMY_RANGE, no_enemy_value)
    hi = max(ENEMY_RANGE, no_enemy_value)
    low[I_DX] = low[I_DY] = lo
    high[I_DX] = high[I_DY] = hi
    return low, high


def mario_x(ram: np.ndarray) -> int:
    return int(ram[RAM_X_PAGE]) * 256 + int(ram[RAM_X])


def mario_y(ram: np.ndarray) -> int:
    """Mario's y in tile-map pixels, growing downwards, continuous across the viewport."""
    return (int(ram[RAM_Y_VIEWPORT]) - 1) * 256 + int(ram[RAM_Y])


def mario_cell(ram: np.ndarray) -> tuple[int, int]:
    return (mario_x(ram) + 8) // 16, (mario_y(ram) - 8) // 16


def tile_at(ram: np.ndarray, col: int, row: int) -> int:
    """Metatile id at absolute column ``col``, screen row ``row`` (0 outside rows 0..12)."""
    if row < 0 or row > 12:
        return 0
    return int(ram[RAM_TILES + ((col >> 4) & 1) * 208 + row * 16 + (col & 15)])


def tile_grid(ram: np.ndarray) -> np.ndarray:
    """The loaded 13 x 32 metatile buffer as (row, column mod 32) -- for debugging and tests."""
    m = np.asarray(ram[RAM_TILES : RAM_TILES + 416]).reshape(2, 13, 16)
    return np.concatenate([m[0], m[1]], axis=1)


def enemy_alive(state: int) -> bool:
    """An enemy slot state that is neither stomped nor knocked out."""
    return not (state & (ENEMY_STATE_KNOCKED | ENEMY_STATE_STOMPED))


def live_enemies(ram: np.ndarray) -> list[tuple[int, int, int, int]]:
    """(slot, type, x, y) of active, on-screen, live enemies (pixels, x = left edge)."""
    out = []
    for i in range(N_ENEMY_SLOTS):
        if not ram[RAM_ENEMY_ACTIVE + i]:
            continue
        t = int(ram[RAM_ENEMY_TYPE + i])
        if not _IS_ENEMY_TYPE[t] or ram[RAM_ENEMY_Y_VIEWPORT + i] != 1:
            continue
        if not enemy_alive(int(ram[RAM_ENEMY_STATE + i])):
            continue
        ex = int(ram[RAM_ENEMY_X_PAGE + i]) * 256 + int(ram[RAM_ENEMY_X + i])
        out.append((i, t, ex, int(ram[RAM_ENEMY_Y + i])))
    return out


def _sign(v: int) -> int:
    return (v > 0) - (v < 0)


def extract_features(
    ram: np.ndarray,
    dir_x: int,
    dir_y: int,
    out: np.ndarray | None = None,
    front_rows: tuple[int, ...] = DEFAULT_FRONT_ROWS,
    front_cols: int = 1,
    own_cell: str = "pixel",
    no_enemy_value: int = NO_ENEMY_VALUE,
) -> np.ndarray:
    """Fill and return the 27-vector (float32, integer-valued) from one RAM image.

    ``dir_x``/``dir_y`` are Mario's movement directions in {-1,0,1} (up positive);
    the env computes them from the position change over the last agent step.
    """
    if out is None:
        out = np.zeros(N_FEATURES, dtype=np.float32)
    else:
        out.fill(0.0)
    # One bulk read of the zero-page/low RAM we need (0x00..0xFF) is cheaper than
    # ~40 separate numpy scalar reads.
    zp = ram[0:0x100].tolist()
    float_state = zp[RAM_FLOAT_STATE]
    on_ground = float_state == 0
    a_held = bool(ram[RAM_JOYPAD_PREV] & 0x80)
    out[I_CAN_JUMP] = on_ground and not a_held
    out[I_ON_GROUND] = on_ground
    out[I_CAN_SHOOT] = ram[RAM_POWERUP] == 2 and (zp[RAM_FIREBALL[0]] == 0 or zp[RAM_FIREBALL[1]] == 0)
    out[I_DIR_X] = dir_x
    out[I_DIR_Y] = dir_y

    mx = zp[RAM_X_PAGE] * 256 + zp[RAM_X]
    my = (zp[RAM_Y_VIEWPORT] - 1) * 256 + zp[RAM_Y]
    mcol = (mx + 8) >> 4
    mrow = (my - 8) >> 4  # floor division, also for negative values

    # --- obstacles: the column `front_cols` ahead (to the right), rows from front_rows ---
    fcol = mcol + front_cols
    base = RAM_TILES + ((fcol >> 4) & 1) * 208 + (fcol & 15)
    for k, off in enumerate(front_rows):
        row = mrow - off
        if 0 <= row <= 12 and _SOLID_LIST[ram[base + row * 16]]:
            out[I_OBSTACLE + k] = 1.0

    # --- enemies ---
    best = None
    for i in range(N_ENEMY_SLOTS):
        if not zp[RAM_ENEMY_ACTIVE + i]:
            continue
        t = zp[RAM_ENEMY_TYPE + i]
        if not _IS_ENEMY_TYPE[t] or zp[RAM_ENEMY_Y_VIEWPORT + i] != 1:
            continue
        if zp[RAM_ENEMY_STATE + i] & (ENEMY_STATE_KNOCKED | ENEMY_STATE_STOMPED):
            continue
        ex = zp[RAM_ENEMY_X_PAGE + i] * 256 + zp[RAM_ENEMY_X + i]
        ey = zp[RAM_ENEMY_Y + i]
        dx = ((ex + 8) >> 4) - mcol
        dy = mrow - ((ey - 16) >> 4)
        adx, ady = abs(dx), abs(dy)
        if adx > ENEMY_RANGE or ady > ENEMY_RANGE:
            continue
        cheb = adx if adx > ady else ady
        # pixel distance between centres (Mario: lower-half centre, enemy: body centre)
        pdx = ex - mx
        pdy = (my + 24) - (ey + 16)  # up positive
        key = (cheb, pdx * pdx + pdy * pdy)
        if best is None or key < best[0]:
            best = (key, dx, dy)
        if cheb == 0:
            if own_cell == "ignore":
                continue
            sx, sy = _sign(pdx), _sign(pdy)
            if own_cell == "all" or (sx == 0 and sy == 0):
                out[I_NEAR : I_NEAR + 8] = 1.0
            else:
                out[I_NEAR + _DIR_INDEX[(sx, sy)]] = 1.0
        elif cheb == 1:
            out[I_NEAR + _DIR_INDEX[(_sign(dx), _sign(dy))]] = 1.0
        elif cheb <= 3:
            out[I_MID + _DIR_INDEX[(_sign(dx), _sign(dy))]] = 1.0
    if best is None:
        out[I_DX] = out[I_DY] = no_enemy_value
    else:
        out[I_DX] = best[1]
        out[I_DY] = best[2]
    return out
