r"""B leader–follower formations stepped together: the formation env as a vector env (batched physics).

:class:`FormationVectorEnv` runs ``num_formations`` independent copies of one formation env
(:mod:`pbc_envs.formation_v1`, or :mod:`pbc_envs.formation_v0` with ``version="v0"``), all built from the same
keyword arguments, and steps them in one batched call per step: the robot states of all formations are one
``(B, n_robots, state_dim)`` array; the task's fused step (:meth:`pbc_envs.robot_tasks.RobotTaskConfig.transition`)
integrates the B leaders in one call and then the B·N followers in another (their reward targets q_L + r_i need
the leaders' new poses, as in the single env), and the observations, rewards, flags and infos are assembled with
the same batched functions the single envs call (:func:`pbc_envs.formation_v0.own_blocks`,
:func:`~pbc_envs.formation_v0.follower_tail`, :func:`~pbc_envs.formation_v0.episode_outcome`,
:func:`pbc_envs.formation_v1.sensing_block`, :func:`~pbc_envs.formation_v1.smallest_clearances`,
:func:`~pbc_envs.formation_v1.collision_outcome`). Nothing here restates an equation: the vector env is a shell
over the same task object and functions, so formation i steps exactly (bit for bit) as a single env would.

Usage::

    from pbc_envs.formation_vector import FormationVectorEnv
    envs = FormationVectorEnv(256, version="v1", mode="track", layout="paper")
    observations, infos = envs.reset(seed=0)            # (256, 3, 52): leader (zero-padded) and 2 followers
    actions = np.zeros((256, envs.n_agents, 2), np.float32)
    observations, rewards, terminations, truncations, infos = envs.step(actions)

## Spaces

* Actions: ``(B, n_agents, 2)`` normalized to [−1, 1] (clipped), agents in ``possible_agents`` order (the
  leader first unless it is scripted), scaled to ``u = a ⊙ action_limits`` (N, N·m) as in the single env
  (:attr:`FormationVectorEnv.action_space`; one agent's: :attr:`single_action_space`).
* Observations: float32 ``(B, n_agents, obs_dim)``, row ``[i, k]`` agent k's observation of formation i, exactly
  the single env's (units and bounds: the formation_v0/v1 module docstrings), with ``obs_dim`` the followers'
  entries. The leader's observation (8 or 20 entries, when the leader is an agent) is zero-padded at the end to
  ``obs_dim``, as ``supersuit.pad_observations_v0`` does; :attr:`leader_obs_dim` gives its length.
  :attr:`single_observation_space` is the followers' Box (the leader's own Box: :meth:`observation_space_of`).
* Rewards ``(B, n_agents)`` float64, terminations and truncations ``(B,)`` bool: every agent of a formation
  terminates or is truncated together (the single env's flags are equal for all its agents).

## Infos (a dict of arrays, leading axis B)

Per agent, shape ``(B, n_agents, ...)``: ``"state"`` (float64 (…, state_dim)), ``"energy"`` (J), ``"target"``
((…, 3)), ``"pose_error"`` (m), ``"heading_error"`` (rad), ``"diverged"``, ``"out_of_arena"``,
``"speed_limit"``; v1 also ``"collision"`` and ``"min_clearance"`` (m). Per formation, ``(B,)``: ``"time"``
(s), ``"max_formation_error"`` (m), ``"target_out_of_arena"``, and v1 ``"collision_terminated"``; per follower,
``(B, n_followers)``: ``"formation_error"`` (m). These are the single env's info entries (the leader's
``max_formation_error`` is per formation here; every follower's ``formation_error`` is its ``pose_error``).

## Episodes and autoreset (Gymnasium's ``AutoresetMode.NEXT_STEP``)

A formation whose episode ends at step k (any robot fails, collides with ``terminate_on_collision``, or the
episode is truncated) reports it at step k with its final observation; at step k + 1 it is reset instead of
stepped: its actions are ignored and it returns its first observation with reward 0, both flags False and its
reset infos. A diverged (non-finite) state ends its formation's episode with ``infos["diverged"]`` set, as in
the single env; the other formations go on.

## Seeding

``reset(seed=s)`` gives formation i exactly the episode of ``formation_v1.parallel_env(**kwargs).reset(seed=s + i)``
(``seed`` may also be a list of B seeds); each formation keeps its own generator (starts, plants, delays, seeded
obstacles, sensor noise), so later resets (autoresets and ``reset()`` without a seed) continue it, as repeated
``reset()`` calls of one single env do. ``reset(options={"reset_mask": mask})`` resets only the formations where
the bool array ``mask`` (B,) is True (the others keep their state and observation).

## Scripted leader

With ``scripted_leader=<policy>`` (as the single env) only the followers act. A policy with an SB3-style
``predict`` (the ``baselines`` PBC controllers) is called once per step on all B leader observations; a plain
callable obs → action once per formation.

## Not supported

``render_mode`` (render a single env instead) and the single env's ``reset`` option ``"states"`` are refused
with a ``ValueError`` naming them. Every other argument of the single env is taken (and validated by it:
an unknown keyword raises ``TypeError``).

## Example

    >>> import numpy as np
    >>> from pbc_envs.formation_vector import FormationVectorEnv
    >>> envs = FormationVectorEnv(3, mode="stabilize", layout="paper", max_cycles=5)
    >>> observations, infos = envs.reset(seed=0)
    >>> observations.shape, envs.possible_agents
    ((3, 3, 40), ['leader', 'follower_0', 'follower_1'])
    >>> _, rewards, terminations, truncations, infos = envs.step(np.zeros((3, 3, 2)))
    >>> rewards.shape, truncations.shape, infos["min_clearance"].shape
    ((3, 3), (3,), (3, 3))

## Version history

* v0 (this module): the first release; steps formation_v0 (reward v2) and formation_v1.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from numpy.typing import ArrayLike, NDArray

from pbc_envs import _kernels, dynamics, formation_v0, formation_v1, perturbations, validation
from pbc_envs.formation_v0 import FormationParallelEnv, _PolicyActor
from pbc_envs.robot_tasks import TrackTask

__all__ = ["FormationVectorEnv", "VERSIONS"]

#: The formation envs this vector env steps (argument ``version``).
VERSIONS = ("v0", "v1")


class FormationVectorEnv:
    """``num_formations`` copies of one formation env stepped together (see the module docstring).

    Args:
        num_formations: Number of formations B, in [1, 100000].
        version: ``"v1"`` (default, :class:`pbc_envs.formation_v1.FormationV1ParallelEnv`) or ``"v0"``
            (:class:`pbc_envs.formation_v0.FormationParallelEnv`).
        **formation_kwargs: The keyword arguments of ``formation_v1.parallel_env`` (or ``formation_v0``'s),
            the same for every formation (``render_mode`` is refused).

    Attributes:
        single_env: The single env built from ``formation_kwargs`` (its task, reference and controller-facing
            attributes, e.g. for ``PBCFormation.for_env``; the vector env resets formations through it).
        states: (B, n_robots, state_dim) robot states, leader first. steps: (B,) steps since each reset.
        obstacles: (B, k, 3) each formation's obstacles (v1; (B, 0, 3) for v0).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": [], "name": "formation_vector"}

    def __init__(self, num_formations: int, version: str = "v1", **formation_kwargs: Any) -> None:
        self.num_formations = validation.check_integer(
            num_formations, "num_formations", 1, validation.MAX_ROBOTS, "formations"
        )
        if not isinstance(version, str) or version not in VERSIONS:
            raise ValueError(f"version must be one of {VERSIONS}, got {version!r}")
        if formation_kwargs.get("render_mode") is not None:
            raise ValueError("render_mode is not supported by FormationVectorEnv (render a single formation env)")
        module = formation_v1 if version == "v1" else formation_v0
        env: FormationParallelEnv = module.parallel_env(**formation_kwargs)  # validates every argument
        self.single_env = env
        self.version = version
        self._v1 = isinstance(env, formation_v1.FormationV1ParallelEnv)
        self.task, self.config = env.task, env.config
        self.mode, self.offsets, self.max_cycles = env.mode, env.offsets, env.max_cycles
        self.robots, self.followers = list(env.robots), list(env.followers)
        self.possible_agents = list(env.possible_agents)
        self.agents = list(self.possible_agents)
        self.n_robots, self.n_followers, self.n_agents = len(self.robots), env.n_followers, len(self.possible_agents)
        self.scripted_leader = env.scripted_leader
        self._agent_rows = np.array([env.robots.index(name) for name in self.possible_agents])

        follower_space = env.observation_space(self.followers[0])
        self.obs_dim = int(follower_space.shape[0])
        self.leader_obs_dim = int(env._leader_low.shape[0])
        self.single_observation_space = follower_space
        self.single_action_space = spaces.Box(-1.0, 1.0, (dynamics.ACTION_DIM,), np.float32)
        shape = (self.num_formations, self.n_agents)
        self.observation_space = spaces.Box(
            np.broadcast_to(self._agent_bounds(follower_space.low, env._leader_low), shape + (self.obs_dim,)),
            np.broadcast_to(self._agent_bounds(follower_space.high, env._leader_high), shape + (self.obs_dim,)),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape + (dynamics.ACTION_DIM,), np.float32)

        cfg, batch = self.config, self.num_formations
        self.states = np.zeros((batch, self.n_robots, cfg.state_dim))
        self.steps = np.zeros(batch, dtype=np.int64)
        self.obstacles = np.zeros((batch, 0, 3))
        self._coefficients: NDArray[np.float64] | None = None  # (B, n_robots, ·) when plants differ per robot
        self._delay = perturbations.ActionDelay(cfg.control_delay, (batch, self.n_robots, dynamics.ACTION_DIM))
        self._leader_accelerations = np.zeros((batch, dynamics.ACTION_DIM))
        self._leader_observations = np.zeros((batch, self.leader_obs_dim), np.float32)
        self._observations = np.zeros(shape + (self.obs_dim,), np.float32)
        self._rngs: list[np.random.Generator] | None = None
        self._autoreset = np.zeros(batch, dtype=np.bool_)
        self._was_reset = False
        self._communicates = env._communicates_acceleration
        self._unbounded = np.full(self.leader_obs_dim, np.inf, dtype=np.float32)
        leader = env._leader_act
        self._leader_policy = leader.policy if isinstance(leader, _PolicyActor) else None
        self._leader_act = leader

    # --- spaces -------------------------------------------------------------------------------------------
    def _agent_bounds(self, follower: NDArray, leader: NDArray) -> NDArray[np.float32]:
        """One bound per agent (n_agents, obs_dim): the followers', and the leader's own bound zero-padded."""
        rows = np.tile(np.asarray(follower, np.float32), (self.n_agents, 1))
        if not self.scripted_leader:
            rows[0] = 0.0
            rows[0, : self.leader_obs_dim] = leader
        return rows

    def observation_space_of(self, agent: str) -> spaces.Box:
        """The single env's observation space of ``agent`` (the leader's is shorter than ``obs_dim``)."""
        return self.single_env.observation_space(agent)

    # --- controller-facing attributes (as the single env's, for ``Policy.for_env``) ---------------------------
    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name == "single_env":
            raise AttributeError(name)
        return getattr(self.single_env, name)

    # --- seeding and resets -----------------------------------------------------------------------------
    def _seed(self, seed: Any) -> None:
        if seed is None or isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            first = validation.check_seed(seed)
            seeds: list[int | None] = [None if first is None else first + i for i in range(self.num_formations)]
        elif isinstance(seed, Sequence) and not isinstance(seed, str) and len(seed) == self.num_formations:
            seeds = [validation.check_seed(entry, f"seed[{index}]") for index, entry in enumerate(seed)]
        else:
            raise ValueError(f"seed must be an int, None or a list of {self.num_formations} seeds, got {seed!r}")
        self._rngs = [np.random.default_rng(entry) for entry in seeds]

    def _reset_rows(self, rows: NDArray[np.intp]) -> None:
        """Reset formations ``rows`` through the single env, each with its own generator: the single env's exact
        reset (starts, plants, delays, obstacles, first observation with its sensor noise)."""
        assert self._rngs is not None
        env, agents = self.single_env, self.possible_agents
        delays = np.empty((rows.size, self.n_robots), dtype=np.int64)
        for position, row in enumerate(rows.tolist()):
            env._rng = self._rngs[row]
            observations, _ = env.reset()
            self.states[row] = env.states
            if env._coefficients is not None:
                if self._coefficients is None:
                    self._coefficients = np.zeros((self.num_formations,) + env._coefficients.shape)
                self._coefficients[row] = env._coefficients
            delays[position] = env._action_delay.delays
            if self._v1:
                obstacles = env.obstacle_array
                if self.obstacles.shape[1] != obstacles.shape[0]:
                    self.obstacles = np.zeros((self.num_formations,) + obstacles.shape)
                self.obstacles[row] = obstacles
            self._leader_accelerations[row] = env._leader_acceleration
            for column, name in enumerate(agents):
                observation = observations[name]
                self._observations[row, column, : observation.shape[0]] = observation
            if self.scripted_leader:
                self._leader_observations[row] = env._leader_observation
        env.agents = []
        self.steps[rows] = 0
        mask = np.zeros(self.num_formations, dtype=np.bool_)
        mask[rows] = True
        self._delay.reset(mask)
        self._delay.set_delays(delays, mask)

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        """Reset every formation (or those of ``options["reset_mask"]``): ``(observations, infos)``.

        ``seed``: formation i is seeded ``seed + i`` (or ``seed[i]``); None continues each formation's generator
        (fresh entropy at the first reset)."""
        options = validation.reset_options(options, ("reset_mask",))
        mask = options.get("reset_mask")
        if mask is None:
            mask = np.ones(self.num_formations, dtype=np.bool_)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_formations,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_formations},), "
                    f"got {mask.dtype} shape {mask.shape}"
                )
        if seed is not None or self._rngs is None:
            self._seed(seed)
        rows = np.flatnonzero(mask)
        self._reset_rows(rows)
        self._autoreset[rows] = False
        self._was_reset = True
        batch = self.num_formations
        flags = np.zeros((batch, self.n_robots, 4), dtype=np.bool_)
        infos = self._infos(self._reward_targets(), flags, self._energies(), np.zeros(batch, np.bool_))
        if self._v1:
            infos["collision_terminated"] = np.zeros(batch, dtype=np.bool_)
        return self._observations.copy(), infos

    # --- stepping -------------------------------------------------------------------------------------------
    def leader_targets(self, steps: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
        """Each leader's goal pose q* (B, 3) at its formation's step (default: each formation's current step): the
        origin or q_d(t)."""
        steps = self.steps if steps is None else steps
        if not isinstance(self.task, TrackTask):
            return np.zeros((steps.shape[0], 3))
        return self.task.reference_rows(steps)[0].copy()

    def _reward_targets(self) -> NDArray[np.float64]:
        """Every robot's reward target (B, n_robots, 3) now: the leader's q*, each follower's q_L + r_i."""
        targets = np.empty((self.num_formations, self.n_robots, 3))
        targets[:, 0] = self.leader_targets(self.steps)
        targets[:, 1:] = self.states[:, :1, :3] + self.offsets
        return targets

    def _plant_rows(self, robots: slice) -> NDArray[np.float64]:
        """Coefficient rows of robots ``robots`` of every formation, flattened (·, 14), or the shared (14,) row."""
        if self._coefficients is None:
            return self.config.transition_coefficients
        rows = self._coefficients[:, robots]
        return np.ascontiguousarray(rows.reshape(-1, rows.shape[-1]))

    def _energies(self) -> NDArray[np.float64]:
        flat = self.states.reshape(-1, self.config.state_dim)
        return self.task.energies(flat, self._plant_rows(slice(None))).reshape(self.num_formations, self.n_robots)

    def _scripted_actions(self) -> NDArray[np.float64]:
        """The scripted leaders' actions (B, 2): one batched ``predict``, or the callable per formation."""
        observations = self._leader_observations
        if self._leader_policy is not None:
            actions = self._leader_policy.predict(observations, deterministic=True)[0]
        else:
            assert self._leader_act is not None
            actions = np.stack([np.asarray(self._leader_act(row), dtype=np.float64) for row in observations])
        return validation.validate_action(actions, (self.num_formations,), name="the scripted leader's actions")

    def scripted_leader_actions(self) -> NDArray[np.float64]:
        """The scripted leaders' normalized actions (B, 2) that the next :meth:`step` applies (before any control
        delay), from the current leader observations: what a centralized safety filter of the followers needs.

        Raises:
            RuntimeError: The leader is not scripted, or ``reset`` was not called.
        """
        if not self.scripted_leader or not self._was_reset:
            raise RuntimeError("scripted_leader_actions() needs a scripted leader and a reset() first")
        return self._scripted_actions()

    def step(self, actions: ArrayLike):
        """Step every formation (formations that ended at the previous step are reset instead; their actions are
        ignored): ``(observations, rewards, terminations, truncations, infos)``.

        Raises:
            ValueError: ``actions`` not of shape (B, n_agents, 2) or not finite (the message names ``actions``).
            TypeError: Non-numeric actions.
            RuntimeError: ``step`` before ``reset``.
        """
        if not self._was_reset:
            raise RuntimeError("FormationVectorEnv.step() before reset(); call reset() first")
        batch, n_robots, cfg = self.num_formations, self.n_robots, self.config
        commanded = validation.validate_action(actions, (batch, self.n_agents), name="actions")
        joint = np.empty((batch, n_robots, dynamics.ACTION_DIM))
        joint[:, self._agent_rows] = commanded
        if self.scripted_leader:
            joint[:, 0] = self._scripted_actions()
        applied = self._delay.push(joint)

        # The task's fused step: all leaders, then all followers (their targets q_L + r_i need the new leader poses).
        steps = self.steps + 1
        targets = np.empty((batch, n_robots, 3))
        targets[:, 0] = self.leader_targets(steps)
        states = self.states
        lead = cfg.transition(
            np.ascontiguousarray(states[:, 0]),
            np.ascontiguousarray(applied[:, 0]),
            np.ascontiguousarray(joint[:, 0]),
            targets[:, 0].copy(),
            self._plant_rows(slice(0, 1)),
        )
        targets[:, 1:] = lead[0][:, None, :3] + self.offsets
        rest = cfg.transition(
            states[:, 1:].reshape(-1, cfg.state_dim),
            applied[:, 1:].reshape(-1, dynamics.ACTION_DIM),
            joint[:, 1:].reshape(-1, dynamics.ACTION_DIM),
            targets[:, 1:].reshape(-1, 3),
            self._plant_rows(slice(1, None)),
        )
        new_states = np.concatenate([lead[0][:, None], rest[0].reshape(batch, self.n_followers, -1)], axis=1)
        rewards_all = np.concatenate([lead[1][:, None], rest[1].reshape(batch, -1)], axis=1)
        flags = np.concatenate([lead[2][:, None], rest[2].reshape(batch, self.n_followers, -1)], axis=1)
        energies = np.concatenate([lead[3][:, None], rest[3].reshape(batch, -1)], axis=1)
        self.states, self.steps = new_states, steps
        if self._communicates:
            self._leader_accelerations = _kernels.body_accelerations(
                np.ascontiguousarray(new_states[:, 0]),
                np.ascontiguousarray(applied[:, 0]),
                self._plant_rows(slice(0, 1)),
            )
        rewards_all, terminated, truncated, target_out = formation_v0.episode_outcome(
            rewards_all, flags[..., 0], targets, steps, self.max_cycles, cfg.arena_size, self.mode == "track"
        )
        rewards = rewards_all[:, self._agent_rows]
        collided: NDArray[np.bool_] | None = None
        ended = np.zeros(batch, dtype=np.bool_)
        if self._v1:
            env = self.single_env
            assert isinstance(env, formation_v1.FormationV1ParallelEnv)
            _, collided = formation_v1.smallest_clearances(new_states[..., :2], env.robot_radii, self.obstacles)
            rewards, ended = formation_v1.collision_outcome(
                rewards,
                terminated,
                collided[:, self._agent_rows],
                np.asarray(collided.any(axis=-1)),
                env.terminate_on_collision,
                env.collision_cost,
            )
            terminated = terminated | ended
        truncated = truncated & ~terminated

        # Formations that ended at the previous step start over instead (NEXT_STEP autoreset).
        reset_rows = np.flatnonzero(self._autoreset)
        live_rows = np.flatnonzero(~self._autoreset)
        if reset_rows.size:
            self._reset_rows(reset_rows)
            rewards[reset_rows] = 0.0
            flags[reset_rows] = False
            terminated[reset_rows] = False
            truncated[reset_rows] = False
            target_out[reset_rows] = False
            ended[reset_rows] = False
            targets[reset_rows] = self._reward_targets()[reset_rows]
            energies[reset_rows] = self._energies()[reset_rows]
        self._autoreset = terminated | truncated
        self._observe(live_rows)
        infos = self._infos(targets, flags, energies, target_out)
        if self._v1:
            infos["collision_terminated"] = ended
        return self._observations.copy(), rewards, terminated, truncated, infos

    # --- observations and infos ---------------------------------------------------------------------------
    def _observe(self, rows: NDArray[np.intp]) -> None:
        """Write the observations of formations ``rows`` (after a step) into ``self._observations``."""
        if rows.size == 0:
            return
        env, task = self.single_env, self.task
        everyone = rows.size == self.num_formations
        states = self.states if everyone else self.states[rows]
        steps = self.steps if everyone else self.steps[rows]
        low, high = (-self._unbounded, self._unbounded) if task.noisy else (env._leader_low, env._leader_high)
        own = formation_v0.own_blocks(task, states, steps, self.offsets, low, high)
        if task.noisy:
            assert self._rngs is not None
            own = np.stack(
                [task.perturb(block, [self._rngs[row]] * self.n_robots) for row, block in zip(rows, own, strict=True)]
            )
        accelerations = None
        if self._communicates:
            accelerations = self._leader_accelerations if everyone else self._leader_accelerations[rows]
        tail = formation_v0.follower_tail(states, self.offsets, accelerations, env._block_low, env._block_high)
        parts = [own[:, 1:]]
        if self._v1:
            assert isinstance(env, formation_v1.FormationV1ParallelEnv)
            obstacles = self.obstacles if everyone else self.obstacles[rows]
            sense = formation_v1.sensing_block(
                states,
                env.robot_radii,
                obstacles,
                env.sensing_radius,
                env.max_neighbours,
                env.max_obstacles,
                env._sense_low,
                env._sense_high,
            )
            parts.append(sense.astype(np.float32))
        parts.append(tail)
        followers = np.concatenate(parts, axis=-1)
        first = self.n_agents - self.n_followers
        if everyone:
            self._observations[:, first:] = followers
        else:
            self._observations[rows, first:] = followers
        if self.scripted_leader:
            self._leader_observations[rows] = own[:, 0]
        else:
            self._observations[rows, 0, : self.leader_obs_dim] = own[:, 0]

    def _infos(
        self, targets: NDArray, flags: NDArray, energies: NDArray, target_out: NDArray[np.bool_]
    ) -> dict[str, NDArray]:
        """The infos (module docstring) of the current states against ``targets`` (B, n_robots, 3)."""
        states = self.states.copy()
        errors, heading_errors = formation_v0.target_errors(states, targets)
        agents = self._agent_rows
        infos: dict[str, NDArray] = {
            "state": states[:, agents],
            "time": self.steps * self.config.dt,
            "energy": energies[:, agents],
            "target": targets[:, agents],
            "pose_error": errors[:, agents],
            "heading_error": heading_errors[:, agents],
            "diverged": flags[:, agents, 1],
            "out_of_arena": flags[:, agents, 2],
            "speed_limit": flags[:, agents, 3],
            "formation_error": errors[:, 1:],
            "max_formation_error": errors[:, 1:].max(axis=-1),
            "target_out_of_arena": target_out,
        }
        if self._v1:
            env = self.single_env
            assert isinstance(env, formation_v1.FormationV1ParallelEnv)
            smallest, collided = formation_v1.smallest_clearances(states[..., :2], env.robot_radii, self.obstacles)
            infos["collision"] = collided[:, agents]
            infos["min_clearance"] = smallest[:, agents]
        return infos

    def close(self) -> None:
        self.single_env.close()
