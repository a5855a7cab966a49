r"""Leader–follower formation with robot bodies, obstacles and layouts as a PettingZoo parallel env (v1).

:mod:`pbc_envs.formation_v0` plus bodies: every robot is a disc, static disc obstacles stand in the plane, the
followers sense their neighbours and the obstacles, and named layouts set the scene. The physics, rewards,
episode ends, starts and infos of ``formation_v0`` hold unchanged (this env is a subclass of
:class:`pbc_envs.formation_v0.FormationParallelEnv`: one piece of code serves both); what follows is what v1 adds.

Usage::

    from pbc_envs import formation_v1
    env = formation_v1.parallel_env(mode="track", layout="narrow-passage")   # PettingZoo ParallelEnv
    aec = formation_v1.env(layout="obstacle-field")                            # AEC (parallel_to_aec)

## Bodies

Robot i is a disc of radius R_i centred at its mass centre ``(x, y)`` (the state's position). The default
radius is derived from the robot's own :class:`~pbc_envs.dynamics.RobotParams`: the smallest disc centred at
the mass centre that holds both wheels' ground contacts, which sit at ``(−d, ±l/2)`` in the body frame (the
wheel axle is d behind the mass centre, paper (24); the wheels are l apart, ``u₂ = l(τ_R − τ_L)/(2r)``):

.. math::

    R_i = \sqrt{d_i^2 + (l_i/2)^2}, \qquad \text{paper robot } (d = l = 1.2\ \text{m}):\ R = 1.342\ \text{m}.

(:func:`body_radius`; ``robot_radius=`` overrides it with one radius or one per robot.) With the paper's
formation offsets the slots are 2.83 m (stabilize) and 4.24 m (track) from the leader, so the paper's
stabilizing formation leaves 0.15 m between the leader's and a follower's bodies.

Per step, at the end of the control period, every robot's **clearance** to robot j is
``|p_i − p_j| − R_i − R_j`` and to obstacle k ``|p_i − o_k| − ρ_k − R_i`` (surface to surface, m; negative
while overlapping); a robot **collides** when its smallest clearance is < 0.

## Obstacles

Static discs ``(x, y, ρ)`` (m): ``obstacles=`` gives them explicitly (replacing the layout's; ``()`` for none),
else the layout's (fixed, or drawn from the env's generator at every reset: ``"obstacle-field"``). A random
start is redrawn while any two robots' discs overlap, a robot overlaps a fixed obstacle or a robot's disc leaves
the arena (``|x| + R_i > arena_size`` or ``|y| + R_i > arena_size``) (up to :data:`MAX_START_DRAWS` tries, then
``RuntimeError``); given states (``options["states"]``) are taken as given, overlapping or outside or not.
Seeded obstacles are drawn after the robots' starts, plants and delays and never overlap a start.

## Layouts (argument ``layout``)

* ``"paper"`` (default): formation_v0's scenario of the mode (:data:`~pbc_envs.formation_v0.PAPER_OFFSETS`,
  the circle in track mode), no obstacles.
* ``"crossing"``: as ``"paper"``, but each follower's random start is centred on ``q_L(0) − r_i``, the mirror
  of its slot through the leader: the followers must swap sides.
* ``"narrow-passage"`` (track mode only): the leader on the line ``p_d(t) = (−6 + 0.5 t, 0)`` m and two
  obstacles of radius 1 m at ``x = 0`` on either side of its path, their surfaces ``2 R_max + 1`` m apart
  (3.68 m): one robot fits through the gap, the formation (3 m + 2 R across the path) does not; it must
  deform and re-form. Its default episode is :data:`PASSAGE_SECONDS` (22 s, ``max_cycles = round(22 / dt)``;
  ``max_cycles=`` or ``episode_seconds=`` given explicitly override it): on the line, follower_1's target
  ``q_L + (3, −3)`` is then at x = 8 m, 2 m from the arena's edge (more than a robot radius, 1.34 m), so the
  episode ends by truncation before any target comes within a radius of the edge (follower_1's target reaches
  x = 10 − R at t ≈ 23.3 s, and x = 10, the env's own truncation, at t ≈ 26 s, in the same step in which the
  follower leaves the arena: a failure). At t = 22 s the leader is 5 m past the gap and follower_0 about 2 m
  past it. With the default start spread about two thirds of the draws are redrawn by the arena rule above:
  follower_0's slot is at x = −9 m at t = 0, so its disc reaches past x = −10 m unless it starts right of
  x = −8.66 m.
* ``"obstacle-field"``: as ``"paper"``, plus :data:`FIELD_OBSTACLES` (6) discs drawn at every reset: radius
  ``U(0.3, 0.8)`` m, centred on a random point of the leader's path (track: ``q_d(t)`` at a step uniform over
  the episode; stabilize: the segment from the leader's start to the origin) plus an offset uniform in a disc
  of radius 3 m; redrawn while it overlaps a robot's start or another obstacle or leaves the arena.
* ``"heterogeneous"``: as ``"paper"``, with the followers' mass and body inertia (m, I) scaled by 1.5 (even
  followers) and 0.6 (odd ones) from ``params`` (the leader keeps ``params``); the radii stay (same d, l). The
  controllers still know only ``nominal_params``: a model mismatch for the followers.

The named mismatch scenarios of :mod:`pbc_envs.scenarios` (``damping``, ``params``, ``randomization``,
``observation_noise``, ``control_delay``, …) apply on top of every layout: every argument of
``formation_v0`` is taken.

## Observations (float32, finite bounds, clipped to them)

The leader's observation is formation_v0's (the single-robot observation). A follower's is formation_v0's
with a sensing block inserted after its own task block, so that the leader block stays last:

| Entries | Content |
|---|---|
| own block | formation_v0's (8 in stabilize, 20 in track) |
| sensing block, robots | ``max_neighbours`` rows ``[x_b, y_b, c, valid]`` |
| sensing block, obstacles | ``max_obstacles`` rows ``[x_b, y_b, c, valid]`` |
| ``[v̇_L, ω̇_L]`` | ``follower_observation="leader_state"`` only, as formation_v0 |
| leader block | formation_v0's ``[Δx, Δy, cos Δθ, sin Δθ, v_L, ω_L, r_x, r_y]`` (last 8) |

The robot rows are the other robots (the leader included) whose clearance c is at most ``sensing_radius``,
nearest (smallest c) first; the obstacle rows the obstacles likewise. ``(x_b, y_b)`` is the other body's
centre relative to the follower in the follower's body frame (x_b ahead, y_b to its left; m) and c its
clearance (m); unused rows are zeros with ``valid = 0``. Bounds: ``x_b, y_b`` ± (``sensing_radius`` + R_i + R_j)
over all pairs, c in ``[−(R_i + R_j), sensing_radius]``, valid in [0, 1]. The sensing block
is exact (``observation_noise`` perturbs the own block only, as in formation_v0).
:meth:`FormationV1ParallelEnv.v0_observations` removes the sensing block, so controllers written for
formation_v0 (``baselines.PBCFormation.for_env(env)``) act on a v1 env.

## Rewards

formation_v0's per-agent ``1 − tanh(c / b)`` (in [0, 1]) minus ``collision_cost`` (default 1) in every step in
which the agent's robot collides: rewards lie in ``[−collision_cost, 1]``. A failure (divergence, arena, speed
bound) ends the episode as in formation_v0. With ``terminate_on_collision=True`` a collision of any robot ends
the episode for all agents like a failure: every agent's formation_v0 reward of that step is 0, the colliding
agents' is ``−collision_cost``, and the steps left are forfeited.

## Episode end

As formation_v0; with ``terminate_on_collision=True`` also when any robot collides (all agents terminate,
``info["collision_terminated"]`` True).

## Infos

formation_v0's, plus per agent ``"collision"`` (bool), ``"min_clearance"`` (m, its smallest clearance to any
other robot or obstacle) and ``"collision_terminated"`` (bool); at reset for the starting state.

## Arguments (keyword-only, besides formation_v0's; an unknown one raises ``TypeError``)

* ``layout``: one of :data:`LAYOUTS` (default ``"paper"``); ``reference`` (default None: the layout's, the circle
  except for ``"narrow-passage"``) and ``robot_params``/``obstacles`` given explicitly override the layout's.
* ``robot_radius``: None (each robot's :func:`body_radius`), a radius (m) for all, or one per robot (leader
  first), each in (0, 1e3].
* ``robot_params``: None (every robot ``params``) or one :class:`~pbc_envs.dynamics.RobotParams` per robot
  (leader first): heterogeneous robots, each integrated with its own plant (randomized around it with
  ``randomization``); not with ``traction``.
* ``obstacles``: None (the layout's) or a sequence of ``(x, y, radius)`` rows (m, radius > 0, centre in the arena).
* ``sensing_radius`` (default 3 m, in (0, 2 arena_size]), ``max_neighbours`` (default: every other robot, in
  [0, n_robots − 1]), ``max_obstacles`` (default 4, in [0, 1000]).
* ``collision_cost`` (default 1, in [0, 1e6]) and ``terminate_on_collision`` (default False).

## Example

    >>> from pbc_envs import formation_v1
    >>> env = formation_v1.parallel_env(mode="track", layout="narrow-passage", dt=0.05)
    >>> observations, infos = env.reset(seed=0)
    >>> env.observation_space("follower_0").shape   # 20 own + 4·(2 robots + 4 obstacles) + 8 leader
    (52,)
    >>> round(float(env.robot_radii[0]), 3), env.obstacle_array.shape
    (1.342, (2, 3))

## Version history

* v1 (revised, same version): a random start also keeps every robot's disc inside the arena (redrawn like an
  overlap; before, about one ``"narrow-passage"`` start in eight (14 of seeds 0–99) put follower_0's centre
  outside it, a failure after one step, and two in three its disc partly; the other layouts' starts never left
  it, so their draws are unchanged); ``"narrow-passage"``'s default
  episode is :data:`PASSAGE_SECONDS` (22 s; before, 60 s, which every episode failed to reach at t ≈ 26 s).
* v1: robot bodies (collision, clearance, collision cost and termination), obstacles (explicit and seeded),
  the followers' sensing block, layouts, heterogeneous robots (``robot_params``).
* v0: :mod:`pbc_envs.formation_v0` (reward v2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray
from pettingzoo.utils.conversions import parallel_to_aec, parallel_to_aec_wrapper

from pbc_envs import perturbations, validation
from pbc_envs.dynamics import RobotParams
from pbc_envs.formation_v0 import LEADER, FormationParallelEnv
from pbc_envs.references import LineReference, Reference

__all__ = [
    "FormationV1ParallelEnv",
    "parallel_env",
    "env",
    "raw_env",
    "LAYOUTS",
    "SENSING_ROW_DIM",
    "MAX_START_DRAWS",
    "PASSAGE_SECONDS",
    "FIELD_OBSTACLES",
    "HETEROGENEOUS_SCALES",
    "body_radius",
    "validate_obstacles",
    "clearances",
    "smallest_clearances",
    "sensing_rows",
    "sensing_block",
    "collision_outcome",
]

#: The named layouts (argument ``layout``).
LAYOUTS = ("paper", "crossing", "narrow-passage", "obstacle-field", "heterogeneous")
#: Entries per sensed body: ``[x_b, y_b, clearance, valid]``.
SENSING_ROW_DIM = 4
#: Tries to draw non-overlapping starts (and each seeded obstacle) before ``reset`` gives up.
MAX_START_DRAWS = 1000
#: Obstacles of the ``"obstacle-field"`` layout, their radius range (m) and their spread around the path (m).
FIELD_OBSTACLES = 6
FIELD_RADII = (0.3, 0.8)
FIELD_SPREAD = 3.0
#: Scales of (m, I) of the ``"heterogeneous"`` layout's followers: even followers the first, odd the second.
HETEROGENEOUS_SCALES = (1.5, 0.6)
#: The ``"narrow-passage"`` layout: the leader's line, the obstacles' radius (m) and the gap's margin (m).
PASSAGE_START = (-6.0, 0.0)
PASSAGE_SPEED = 0.5
PASSAGE_OBSTACLE_RADIUS = 1.0
PASSAGE_MARGIN = 1.0
#: The ``"narrow-passage"`` layout's default episode (s): truncated before follower_1's target on the line,
#: ``(−3 + 0.5 t, −3)``, comes within a robot radius of the arena's edge (x = 8 m at 22 s; 10 − R at 23.3 s).
PASSAGE_SECONDS = 22.0
#: Largest robot radius and obstacle radius (m); largest ``max_obstacles``.
MAX_RADIUS = 1e3
MAX_OBSTACLES = 1000


def body_radius(params: RobotParams) -> float:
    """The default body radius (m) of a robot: ``sqrt(d² + (l/2)²)``, the smallest disc centred at the mass centre
    that holds both wheels' ground contacts ``(−d, ±l/2)`` (body frame); 1.342 m for the paper's robot."""
    return float(math.hypot(params.d, params.l / 2.0))


def validate_obstacles(obstacles: ArrayLike, arena_size: float = math.inf) -> NDArray[np.float64]:
    """``obstacles`` as a ``(k, 3)`` float array of rows ``(x, y, radius)``; ``()`` gives ``(0, 3)``.

    Raises:
        ValueError: Wrong shape, non-finite, a radius not in (0, 1e3] or a centre beyond ``arena_size``.
        TypeError: Non-numeric.
    """
    array = validation.real_array(obstacles, "obstacles", "rows (x, y, radius)")
    if array.size == 0:
        return np.zeros((0, 3))
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] > MAX_OBSTACLES:
        raise ValueError(
            f"obstacles must have shape (k, 3), rows (x, y, radius) in m, k <= {MAX_OBSTACLES}, got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"obstacles must be finite, got {array.tolist()!r}")
    if np.any(array[:, 2] <= 0.0) or np.any(array[:, 2] > MAX_RADIUS):
        raise ValueError(
            f"obstacles' radii (third column) must lie in (0, {MAX_RADIUS:g}] m, got {array[:, 2].tolist()!r}"
        )
    if np.max(np.abs(array[:, :2])) > arena_size:
        raise ValueError(
            f"obstacles' centres must satisfy |x|, |y| <= arena_size = {arena_size}, got {array.tolist()!r}"
        )
    return array.copy()


def clearances(
    positions: NDArray, radii: NDArray, obstacles: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Pairwise geometry of n robot discs and k obstacle discs, by broadcasting (batched over leading axes).

    Args:
        positions: Robot centres (..., n, 2) (m). radii: Robot radii (n,). obstacles: Rows ``(x, y, ρ)``
            (k, 3) or one set per formation (..., k, 3).

    Returns:
        ``(robot_delta (..., n, n, 2), robot_clearance (..., n, n), obstacle_delta (..., n, k, 2),
        obstacle_clearance (..., n, k))``: ``delta[i, j] = centre_j − p_i`` (world frame), clearance surface to
        surface (a robot's to itself +inf).
    """
    robot_delta = positions[..., None, :, :] - positions[..., :, None, :]
    robot_clearance = np.hypot(robot_delta[..., 0], robot_delta[..., 1]) - radii[:, None] - radii[None, :]
    diagonal = np.arange(positions.shape[-2])
    robot_clearance[..., diagonal, diagonal] = np.inf
    obstacle_delta = obstacles[..., None, :, :2] - positions[..., :, None, :]
    obstacle_clearance = np.hypot(obstacle_delta[..., 0], obstacle_delta[..., 1]) - obstacles[..., None, :, 2]
    obstacle_clearance -= radii[:, None]
    return robot_delta, robot_clearance, obstacle_delta, obstacle_clearance


def smallest_clearances(
    positions: NDArray, radii: NDArray, obstacles: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Each robot's smallest clearance (m) to any other robot or obstacle and whether it collides (< 0), (..., n)
    (arguments as :func:`clearances`)."""
    _, robot, _, obstacle = clearances(positions, radii, obstacles)
    smallest = np.minimum(robot.min(axis=-1), obstacle.min(axis=-1, initial=np.inf))
    return smallest, smallest < 0.0


def sensing_rows(
    headings: NDArray, delta: NDArray, clearance: NDArray, sensing_radius: float, count: int
) -> NDArray[np.float64]:
    """The ``count`` nearest sensed bodies of each robot as rows ``[x_b, y_b, c, valid]``, (..., n, count, 4).

    Args:
        headings: θ of the n observing robots (..., n). delta: Centres relative to them, world frame (..., n, m, 2).
        clearance: Their clearances (..., n, m) (+inf: never sensed). sensing_radius: Largest sensed clearance (m).
        count: Rows per robot; bodies beyond ``sensing_radius`` and unused rows are zeros with valid 0.
    """
    m = clearance.shape[-1]
    rows = np.zeros(clearance.shape[:-1] + (count, SENSING_ROW_DIM))
    used = min(count, m)
    if used == 0:
        return rows
    order = np.argsort(clearance, axis=-1, kind="stable")[..., :used]
    picked = np.take_along_axis(clearance, order, axis=-1)
    offsets = np.take_along_axis(delta, order[..., None], axis=-2)
    cos, sin = np.cos(headings)[..., None], np.sin(headings)[..., None]
    valid = picked <= sensing_radius
    rows[..., :used, 0] = np.where(valid, cos * offsets[..., 0] + sin * offsets[..., 1], 0.0)
    rows[..., :used, 1] = np.where(valid, -sin * offsets[..., 0] + cos * offsets[..., 1], 0.0)
    rows[..., :used, 2] = np.where(valid, picked, 0.0)
    rows[..., :used, 3] = valid
    return rows


def sensing_block(
    states: NDArray,
    radii: NDArray,
    obstacles: NDArray,
    sensing_radius: float,
    max_neighbours: int,
    max_obstacles: int,
    low: NDArray,
    high: NDArray,
) -> NDArray[np.float64]:
    """The followers' sensing blocks (..., n_followers, 4 (max_neighbours + max_obstacles)), clipped to
    ``[low, high]``: their sensed robots' rows, then their sensed obstacles' (:func:`sensing_rows`).

    Args:
        states: (..., n_robots, state_dim), leader first (batched over leading axes, one formation each).
        radii, obstacles: As :func:`clearances`. sensing_radius, max_neighbours, max_obstacles: The env's.
    """
    robot_delta, robot, obstacle_delta, obstacle = clearances(states[..., :2], radii, obstacles)
    headings = states[..., 1:, 2]
    blocks = [
        sensing_rows(headings, robot_delta[..., 1:, :, :], robot[..., 1:, :], sensing_radius, max_neighbours),
        sensing_rows(headings, obstacle_delta[..., 1:, :, :], obstacle[..., 1:, :], sensing_radius, max_obstacles),
    ]
    block = np.concatenate([rows.reshape(rows.shape[:-2] + (-1,)) for rows in blocks], axis=-1)
    return np.clip(block, low, high)


def collision_outcome(
    rewards: NDArray,
    terminated: NDArray,
    collided: NDArray,
    any_collision: NDArray,
    terminate_on_collision: bool,
    collision_cost: float,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The rewards after the collision cost and whether a collision ended the episode, for F formations.

    Args:
        rewards: (F, n) formation_v0's rewards of the step, one column per agent. terminated: (F,) whether
            formation_v0 terminated the episode (a failure). collided: (F, n) whether each agent's robot collides.
        any_collision: (F,) whether any robot of the formation collides (a scripted leader's too).
        terminate_on_collision, collision_cost: The env's.

    Returns:
        ``(rewards (F, n), collision_terminated (F,))``: with ``terminate_on_collision`` a collision in a formation
        not already terminated sets every reward to 0; then every colliding agent pays ``collision_cost``.
    """
    if terminate_on_collision:
        ended = any_collision & ~terminated
    else:
        ended = np.zeros(np.shape(terminated), dtype=np.bool_)
    rewards = np.where(ended[..., None], 0.0, rewards)
    return np.where(collided, rewards - collision_cost, rewards), ended


class FormationV1ParallelEnv(FormationParallelEnv):
    """The formation env with robot bodies, obstacles and layouts; see the module docstring.

    Args (keyword-only): ``layout``, ``robot_radius``, ``robot_params``, ``obstacles``, ``sensing_radius``,
    ``max_neighbours``, ``max_obstacles``, ``collision_cost``, ``terminate_on_collision`` (module docstring) and
    every argument of :class:`pbc_envs.formation_v0.FormationParallelEnv` (``reference=None``: the layout's).

    Attributes:
        robot_params: Each robot's plant parameters (leader first). robot_radii: Each robot's radius (m), (n,).
        obstacle_array: The obstacles of the episode ``(x, y, ρ)`` (k, 3).
    """

    metadata = {**FormationParallelEnv.metadata, "name": "formation_v1"}

    def __init__(
        self,
        *,
        mode: str = "stabilize",
        layout: str = "paper",
        reference: str | Reference | None = None,
        robot_radius: ArrayLike | None = None,
        robot_params: Sequence[RobotParams] | None = None,
        obstacles: ArrayLike | None = None,
        sensing_radius: float = 3.0,
        max_neighbours: int | None = None,
        max_obstacles: int = 4,
        collision_cost: float = 1.0,
        terminate_on_collision: bool = False,
        **kwargs: Any,
    ) -> None:
        if not isinstance(layout, str) or layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        if layout == "narrow-passage" and mode != "track":
            raise ValueError(f"layout='narrow-passage' needs mode='track' (a path through the gap), got mode={mode!r}")
        self.layout = layout
        self._passage = layout == "narrow-passage"
        if reference is None:
            if self._passage:
                nominal = kwargs.get("nominal_params") or kwargs.get("params") or RobotParams()
                d = nominal.d if isinstance(nominal, RobotParams) else RobotParams().d  # a bad one is refused below
                reference = LineReference(speed=PASSAGE_SPEED, start=PASSAGE_START, d=d)
            else:
                reference = "circle"
        if self._passage and kwargs.get("max_cycles") is None and "episode_seconds" not in kwargs:
            kwargs["episode_seconds"] = PASSAGE_SECONDS  # the layout's episode (module docstring)
        super().__init__(mode=mode, reference=reference, **kwargs)
        cfg, n_robots = self.config, len(self.robots)

        if robot_params is None and layout == "heterogeneous":
            scales = [1.0] + [HETEROGENEOUS_SCALES[index % 2] for index in range(self.n_followers)]
            robot_params = [cfg.params.scaled(m=scale, I=scale) for scale in scales]
        self._heterogeneous = robot_params is not None
        self.robot_params: tuple[RobotParams, ...] = self._validate_robot_params(robot_params)

        if robot_radius is None:
            radii = np.array([body_radius(params) for params in self.robot_params])
        else:
            radii = validation.real_array(robot_radius, "robot_radius", "one radius or one per robot (m)")
            if radii.ndim > 1 or (radii.ndim == 1 and radii.shape[0] != n_robots):
                raise ValueError(
                    f"robot_radius must be a number or have one entry per robot ({n_robots}), got shape {radii.shape}"
                )
            if not np.all(np.isfinite(radii)) or np.any(radii <= 0.0) or np.any(radii > MAX_RADIUS):
                raise ValueError(f"robot_radius must lie in (0, {MAX_RADIUS:g}] m, got {radii.tolist()!r}")
            radii = np.broadcast_to(radii, (n_robots,)).astype(np.float64)
        self.robot_radii: NDArray[np.float64] = radii
        radius_max = float(radii.max())

        self._seeded = obstacles is None and layout == "obstacle-field"
        if obstacles is None:
            obstacles = self._passage_obstacles(radius_max) if self._passage else ()
        self._fixed_obstacles = validate_obstacles(obstacles, cfg.arena_size)
        self.obstacle_array: NDArray[np.float64] = self._fixed_obstacles
        obstacle_max = FIELD_RADII[1] if self._seeded else float(self._fixed_obstacles[:, 2].max(initial=0.0))

        self.sensing_radius = validation.check_positive(
            sensing_radius, "sensing_radius", "m", maximum=2.0 * cfg.arena_size
        )
        if max_neighbours is None:
            max_neighbours = n_robots - 1
        self.max_neighbours = validation.check_integer(max_neighbours, "max_neighbours", 0, n_robots - 1, "robots")
        self.max_obstacles = validation.check_integer(max_obstacles, "max_obstacles", 0, MAX_OBSTACLES, "obstacles")
        self.collision_cost = validation.check_non_negative(
            collision_cost, "collision_cost", "reward units per step", maximum=validation.MAX_REWARD_WEIGHT
        )
        if not isinstance(terminate_on_collision, bool | np.bool_):
            raise validation.ArgumentTypeError(
                f"terminate_on_collision must be a bool, got {type(terminate_on_collision).__name__}"
            )
        self.terminate_on_collision = bool(terminate_on_collision)

        # The sensing block's bounds and the follower spaces: formation_v0's with the block after the own block.
        reach = self.sensing_radius + radius_max
        robot_row = np.array([reach + radius_max, reach + radius_max, self.sensing_radius, 1.0])
        robot_low = np.array([-(reach + radius_max), -(reach + radius_max), -2.0 * radius_max, 0.0])
        obstacle_row = np.array([reach + obstacle_max, reach + obstacle_max, self.sensing_radius, 1.0])
        obstacle_low = np.array([-(reach + obstacle_max), -(reach + obstacle_max), -(radius_max + obstacle_max), 0.0])
        self._sense_low = np.concatenate(
            [np.tile(robot_low, self.max_neighbours), np.tile(obstacle_low, self.max_obstacles)]
        )
        self._sense_high = np.concatenate(
            [np.tile(robot_row, self.max_neighbours), np.tile(obstacle_row, self.max_obstacles)]
        )
        self.sensing_dim = self._sense_low.shape[0]
        own = self._leader_low.shape[0]
        low = np.concatenate([self._follower_low[:own], self._sense_low, self._follower_low[own:]]).astype(np.float32)
        high = np.concatenate([self._follower_high[:own], self._sense_high, self._follower_high[own:]]).astype(
            np.float32
        )
        for name in self.followers:
            self._observation_spaces[name] = spaces.Box(low, high, dtype=np.float32)
        self._own_dim = own

    # --- arguments --------------------------------------------------------------------------------
    def _validate_robot_params(self, robot_params: Sequence[RobotParams] | None) -> tuple[RobotParams, ...]:
        cfg, n_robots = self.config, len(self.robots)
        if robot_params is None:
            return (cfg.params,) * n_robots
        if isinstance(robot_params, RobotParams) or not isinstance(robot_params, Sequence):
            raise validation.ArgumentTypeError(
                f"robot_params must be None or a sequence of {n_robots} pbc_envs.RobotParams (leader first), "
                f"got {robot_params!r}"
            )
        if len(robot_params) != n_robots:
            raise ValueError(f"robot_params must give one RobotParams per robot ({n_robots}), got {len(robot_params)}")
        for index, params in enumerate(robot_params):
            if not isinstance(params, RobotParams):
                raise validation.ArgumentTypeError(
                    f"robot_params[{index}] must be a pbc_envs.RobotParams, got {type(params).__name__}"
                )
            perturbations.check_randomized_plants(params, cfg.damping, cfg.randomization)
        if cfg.traction is not None:
            raise ValueError("robot_params cannot be combined with traction (its slip steps are sized for params)")
        return tuple(robot_params)

    def _passage_obstacles(self, radius_max: float) -> NDArray[np.float64]:
        """The two obstacles of ``"narrow-passage"``: radius 1 m at x = 0, their surfaces ``2 R_max + 1`` m apart
        around the leader's line y = 0."""
        half_gap = radius_max + PASSAGE_MARGIN / 2.0
        centre = half_gap + PASSAGE_OBSTACLE_RADIUS
        rho = PASSAGE_OBSTACLE_RADIUS
        return np.array([[0.0, centre, rho], [0.0, -centre, rho]])

    # --- geometry -----------------------------------------------------------------------------------
    def clearances(self, states: NDArray | None = None) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Each robot's smallest clearance (m) to any other robot or obstacle and whether it collides, (n,)."""
        states = self.states if states is None else states
        return smallest_clearances(states[:, :2], self.robot_radii, self.obstacle_array)

    def _sensing_block(self) -> NDArray[np.float64]:
        return sensing_block(
            self.states,
            self.robot_radii,
            self.obstacle_array,
            self.sensing_radius,
            self.max_neighbours,
            self.max_obstacles,
            self._sense_low,
            self._sense_high,
        )

    # --- formation_v0's hooks ---------------------------------------------------------------------------
    def _start_slots(self) -> NDArray[np.float64]:
        return -self.offsets if self.layout == "crossing" else self.offsets

    def _draw_states(self, rng: np.random.Generator, given: Mapping[str, NDArray]) -> NDArray[np.float64]:
        fixed = np.array([name in given for name in self.robots])
        positions_given = fixed[:, None] & fixed[None, :]
        radii, obstacles, arena = self.robot_radii, self._fixed_obstacles, self.config.arena_size
        for _ in range(MAX_START_DRAWS):
            states = super()._draw_states(rng, given)
            _, robot, _, obstacle = clearances(states[:, :2], radii, obstacles)
            robot_ok = (robot >= 0.0) | positions_given
            obstacle_ok = (obstacle >= 0.0) | fixed[:, None]
            inside = (np.abs(states[:, :2]).max(axis=1) + radii <= arena) | fixed
            if robot_ok.all() and obstacle_ok.all() and inside.all():
                return states
        raise RuntimeError(
            f"reset: no start without overlapping bodies or a body outside the arena in {MAX_START_DRAWS} draws "
            f"(layout={self.layout!r}, robot radii {self.robot_radii.tolist()}, arena_size {arena}); lower "
            "robot_radius or widen init_position_range"
        )

    def _sample_coefficients(self, rng: np.random.Generator) -> NDArray[np.float64] | None:
        if not self._heterogeneous:
            return super()._sample_coefficients(rng)
        return self.task.sample_plants((rng,) * len(self.robots), list(self.robot_params))[1]

    def _observations(self) -> dict[str, NDArray[np.float32]]:
        observations = super()._observations()
        block = self._sensing_block().astype(np.float32)
        own = self._own_dim
        for index, name in enumerate(self.followers):
            obs = observations[name]
            observations[name] = np.concatenate([obs[:own], block[index], obs[own:]])
        return observations

    def v0_observations(self, observations: Mapping[str, ArrayLike]) -> dict[str, NDArray[np.float32]]:
        """The observations without the followers' sensing block: formation_v0's layout, which v0 controllers
        (``baselines.PBCFormation.for_env(env).act``) read."""
        own, end = self._own_dim, self._own_dim + self.sensing_dim
        out = {}
        for name, obs in observations.items():
            array = np.asarray(obs, dtype=np.float32)
            out[name] = array if name == LEADER else np.concatenate([array[..., :own], array[..., end:]], axis=-1)
        return out

    # --- episodes -------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        observations, infos = super().reset(seed=seed, options=options)
        self._add_collision_infos(infos, ended=False)
        return observations, infos

    def _place_scene(self, rng: np.random.Generator) -> None:
        if self._seeded:
            self.obstacle_array = self._draw_field(rng)

    def _draw_field(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """The ``"obstacle-field"`` obstacles, drawn after the starts (see the module docstring)."""
        cfg, states = self.config, self.states
        field = np.zeros((0, 3))
        for _ in range(FIELD_OBSTACLES):
            for _ in range(MAX_START_DRAWS):
                fraction, angle, spread, rho = rng.uniform(size=4)
                if self.mode == "track":
                    anchor = self._reference_sample(int(fraction * self.max_cycles))[0][:2]
                else:
                    anchor = (1.0 - fraction) * states[0, :2]
                rho = FIELD_RADII[0] + (FIELD_RADII[1] - FIELD_RADII[0]) * rho
                centre = anchor + FIELD_SPREAD * math.sqrt(spread) * np.array(
                    [math.cos(2 * math.pi * angle), math.sin(2 * math.pi * angle)]
                )
                if np.max(np.abs(centre)) + rho > cfg.arena_size:
                    continue
                robots = np.hypot(*(states[:, :2] - centre).T) - self.robot_radii - rho
                others = np.hypot(*(field[:, :2] - centre).T) - field[:, 2] - rho
                if robots.min() > 0.0 and others.min(initial=np.inf) > 0.0:
                    field = np.concatenate([field, [[centre[0], centre[1], rho]]])
                    break
            else:
                raise RuntimeError(
                    f"reset: could not place obstacle {len(field)} of 'obstacle-field' in {MAX_START_DRAWS} draws"
                )
        return field

    def step(self, actions: Mapping[str, ArrayLike]):
        live = list(self.agents)
        observations, rewards, terminations, truncations, infos = super().step(actions)
        _, collided = self.clearances()
        names = list(rewards)
        row, ended_rows = collision_outcome(
            np.array([[rewards[name] for name in names]]),
            np.array([any(terminations.values())]),
            collided[None, [self._robot_index[name] for name in names]],
            np.asarray(collided.any(keepdims=True)),
            self.terminate_on_collision,
            self.collision_cost,
        )
        ended = bool(ended_rows[0])
        rewards = dict(zip(names, row[0].tolist(), strict=True))
        if ended:
            terminations = dict.fromkeys(live, True)
            truncations = dict.fromkeys(live, False)
            self.agents = []
        self._add_collision_infos(infos, ended)
        return observations, rewards, terminations, truncations, infos

    def _add_collision_infos(self, infos: dict[str, dict[str, Any]], ended: bool) -> None:
        smallest, collided = self.clearances()
        smallest_list, collided_list = smallest.tolist(), collided.tolist()
        for name, info in infos.items():
            index = self._robot_index[name]
            info["collision"] = collided_list[index]
            info["min_clearance"] = smallest_list[index]
            info["collision_terminated"] = ended

    def _view_reach(self) -> float:
        # formation_v0's view, widened to hold the obstacles and every body where it stands when the first frame is
        # drawn (the view is fixed from then on): a layout's robots may start far from the origin (narrow-passage)
        reach = float(np.max(np.abs(self.states[:, :2]) + self.robot_radii[:, None])) + 1.0
        if len(self.obstacle_array):
            reach = max(reach, float(np.max(np.abs(self.obstacle_array[:, :2]) + self.obstacle_array[:, 2:3])) + 1.0)
        return max(super()._view_reach(), reach)

    def _frame(self) -> dict[str, Any]:
        return {**super()._frame(), "bodies": self.robot_radii, "obstacles": self.obstacle_array}


def parallel_env(**kwargs: Any) -> FormationV1ParallelEnv:
    """The formation_v1 env as a PettingZoo ``ParallelEnv`` (keyword arguments: :class:`FormationV1ParallelEnv`)."""
    return FormationV1ParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> parallel_to_aec_wrapper:
    """The AEC form without PettingZoo's order-enforcing wrapper."""
    return parallel_to_aec_wrapper(FormationV1ParallelEnv(**kwargs))


def env(**kwargs: Any):
    """The AEC form, through PettingZoo's ``parallel_to_aec`` (order-enforcing wrapper applied)."""
    return parallel_to_aec(FormationV1ParallelEnv(**kwargs))


def _register() -> None:
    """Register ``pbc_envs/Formation-v1`` in PettingZoo's AEC and parallel registries (pettingzoo >= 1.27)."""
    try:
        from pettingzoo.env_registry.registration import aec_registry, parallel_registry, register
    except ImportError:  # pragma: no cover - older PettingZoo has no registry
        return
    env_id = "pbc_envs/Formation-v1"
    if env_id not in parallel_registry:
        register("parallel", env_id, entry_point="pbc_envs.formation_v1:parallel_env")
    if env_id not in aec_registry:
        register("aec", env_id, entry_point="pbc_envs.formation_v1:env")


_register()
