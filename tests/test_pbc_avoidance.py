"""The avoidance follower (baselines.pbc_avoidance): barrier derivatives, the storage along solve_ivp, the env."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from baselines import PBCFormation
from baselines.pbc_avoidance import (
    CLEARANCE_FLOOR,
    AvoidanceFollower,
    AvoidanceGains,
    avoidance_input,
    avoidance_storage,
    barrier_derivatives,
    barrier_field,
    pair_barrier,
    slot_fade,
)
from baselines.pbc_position_follower import point_acceleration, point_velocity, position_tracking_input
from baselines.pbc_stabilizer import StabilizerGains, stabilizer_input
from baselines.pbc_tracker import TrackerGains, tracker_input
from pbc_envs import dynamics, formation_v1
from pbc_envs.references import CircleReference

PARAMS = dynamics.RobotParams()
GAINS = AvoidanceGains()
#: The barrier before the slot fade (and the stronger barrier it allowed): the earlier laws' tests pin it.
BEFORE_FADE = {"barrier_weight": 0.1, "slot_fade_radius": None}
RADIUS = formation_v1.body_radius(PARAMS)


def test_barrier_is_c2_vanishes_beyond_detection_and_blows_up_at_contact():
    delta = GAINS.detection_distance
    g = np.linspace(0.01, 0.8, 4001)
    value, first, second = barrier_derivatives(g, GAINS)
    step = g[1] - g[0]
    np.testing.assert_allclose(np.gradient(value, step)[5:-5], first[5:-5], rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(np.gradient(first, step)[5:-5], second[5:-5], rtol=2e-3, atol=1e-4)
    beyond = g >= delta
    assert np.all(value[beyond] == 0) and np.all(first[beyond] == 0) and np.all(second[beyond] == 0)
    edge = barrier_derivatives(np.array([delta * (1 - 1e-6)]), GAINS)
    assert max(abs(float(x[0])) for x in edge) < 1e-6 * GAINS.barrier_weight  # β, β', β'' → 0 at g = δ: C²
    assert np.all(np.diff(value[~beyond]) < 0)
    near = barrier_derivatives(np.array([2e-3, 4e-3]) * delta, GAINS)[0]
    assert near[0] > 1e4 and near[0] / near[1] > 7.5  # ~ (δ/g)³ as g → 0


@pytest.mark.parametrize("field", ["detection_distance", "barrier_weight"])
@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, 1e7])
def test_gains_are_validated(field, bad):
    with pytest.raises(ValueError, match=field):
        AvoidanceGains(**{field: bad})


# --- the closed loop along solve_ivp: the leader under its law, every follower under the avoidance law ------------


def _closed_loop(offsets, obstacles, leader_law, avoid=True, fade=False):
    """``f(t, x)`` of n = 1 + len(offsets) robots; the followers sense every other robot and every obstacle
    (``fade``: the leader's row, first of every follower's, fades at the follower's slot)."""
    n = 1 + len(offsets)
    stab, track, reference = StabilizerGains(), TrackerGains(), CircleReference()

    def leader_input(t, states):
        q, nu = states[:1, :3], states[:1, 3:]
        if leader_law == "rest":
            return np.zeros((1, 2))
        if leader_law == "stabilize":
            return stabilizer_input(q, nu, np.sin(t), np.cos(t), stab, PARAMS)
        sample = reference(t)
        return tracker_input(q, nu, sample.pose, sample.velocity, sample.acceleration, track, PARAMS)

    def bodies(states):
        p = states[:, :2]
        velocity = point_velocity(states[:, 2], states[:, 3:], PARAMS.d)
        rows, centres, velocities, contact = [], [], [], []
        for i in range(1, n):
            others = [j for j in range(n) if j != i]
            centres.append(np.concatenate([p[others], obstacles[:, :2]]))
            velocities.append(np.concatenate([velocity[others], np.zeros((len(obstacles), 2))]))
            contact.append(np.concatenate([np.full(n - 1, 2 * RADIUS), RADIUS + obstacles[:, 2]]))
            rows.append(i)
        valid = np.ones((n - 1, n - 1 + len(obstacles)), dtype=bool)
        return np.array(centres), np.array(velocities), np.array(contact), valid

    slots = None
    if fade:
        slots = np.full((n - 1, n - 1 + len(obstacles), 2), np.nan)
        slots[:, 0] = offsets  # the leader is every follower's first body

    def field(t, x):
        states = x.reshape(n, 5)
        u = np.empty((n, 2))
        u[:1] = leader_input(t, states)
        leader_rate = dynamics.vector_field(states[:1], u[:1], PARAMS)[0]
        theta_l, nu_l = states[0, 2], states[0, 3:]
        target = states[0, :2] + offsets
        velocity = np.broadcast_to(point_velocity(theta_l, nu_l, PARAMS.d), target.shape)
        acceleration = np.broadcast_to(point_acceleration(theta_l, nu_l, leader_rate[3:], PARAMS.d), target.shape)
        q, nu = states[1:, :3], states[1:, 3:]
        if avoid:
            u[1:] = avoidance_input(q, nu, target, velocity, acceleration, *bodies(states), GAINS, PARAMS, slots=slots)
        else:
            u[1:] = position_tracking_input(q, nu, target, velocity, acceleration, GAINS, PARAMS)
        return dynamics.vector_field(states, u, PARAMS).ravel()

    def joint_storage(x):
        """S = Σ_i Ĥ_i with each follower pair counted once (module docstring): Ĥ_i holds every pair of i."""
        states = x.reshape(n, 5)
        theta_l, nu_l = states[0, 2], states[0, 3:]
        target = states[0, :2] + offsets
        velocity = np.broadcast_to(point_velocity(theta_l, nu_l, PARAMS.d), target.shape)
        centres, _, contact, valid = bodies(states)
        own = avoidance_storage(
            states[1:, :3], states[1:, 3:], target, velocity, centres, contact, valid, GAINS, PARAMS, slots=slots
        )
        pairs = pair_barrier(states[1:, :2], np.full(n - 1, RADIUS), GAINS)
        return float(own.sum() - GAINS.position_weight * np.triu(pairs, 1).sum())

    return field, joint_storage


def _clearance(x, n, obstacles):
    states = x.reshape(n, 5)
    _, robot, _, obstacle = formation_v1.clearances(states[:, :2], np.full(n, RADIUS), obstacles)
    return float(min(robot.min(), obstacle.min(initial=np.inf)))


def _integrate(start, offsets, obstacles, leader_law, seconds, avoid=True, fade=False):
    field, storage = _closed_loop(offsets, obstacles, leader_law, avoid, fade)
    times = np.linspace(0.0, seconds, int(seconds * 50) + 1)
    solution = solve_ivp(field, (0.0, seconds), start.ravel(), "DOP853", t_eval=times, rtol=1e-10, atol=1e-10)
    n = len(start)
    clearance = np.array([_clearance(solution.y[:, k], n, obstacles) for k in range(len(times))])
    storages = np.array([storage(solution.y[:, k]) for k in range(len(times))]) if avoid else None
    return solution, clearance, storages


# Head-on: two followers whose slots are each other's starts, 0.4 m of lateral offset; the leader far off.
HEAD_ON_START = np.array([[0.0, -20.0, 0.0, 0.0, 0.0], [-6.0, 0.0, 0.0, 0.0, 0.0], [6.0, 0.4, np.pi, 0.0, 0.0]])
HEAD_ON_OFFSETS = np.array([[6.0, 20.0], [-6.0, 20.4]])
# A follower aimed at an obstacle that stands between it and its slot; the leader at rest.
OBSTACLE = np.array([[0.0, 0.1, 1.0]])
AIMED_START = np.array([[0.0, -20.0, 0.0, 0.0, 0.0], [-6.0, 0.0, 0.0, 0.0, 0.0]])
AIMED_OFFSETS = np.array([[6.0, 20.0]])


@pytest.mark.parametrize(
    ("start", "offsets", "obstacles", "leader_law"),
    [
        (HEAD_ON_START, HEAD_ON_OFFSETS, np.zeros((0, 3)), "rest"),
        (HEAD_ON_START, HEAD_ON_OFFSETS, np.zeros((0, 3)), "stabilize"),  # a moving leader: S still monotone
        (AIMED_START, AIMED_OFFSETS, OBSTACLE, "rest"),
    ],
    ids=["head-on", "head-on-moving-leader", "aimed-at-obstacle"],
)
def test_storage_never_rises_and_no_contact_where_the_plain_law_collides(start, offsets, obstacles, leader_law):
    seconds = 30.0
    _, plain, _ = _integrate(start, offsets, obstacles, leader_law, seconds, avoid=False)
    assert plain[0] > 0 and plain.min() < 0  # the converging follower without barriers collides
    solution, clearance, storages = _integrate(start, offsets, obstacles, leader_law, seconds)
    assert solution.success
    assert np.max(np.diff(storages)) <= 1e-9 * storages[0]
    assert clearance.min() > 0
    assert clearance.min() < GAINS.detection_distance  # the barrier did the work
    # The bound of the storage: k_p β(g) ≤ S(0) for every gap.
    floor = barrier_derivatives(clearance.min(), GAINS)[0]
    assert GAINS.position_weight * floor <= storages[0] * (1 + 1e-9)


@pytest.mark.parametrize("fade", [False, True], ids=["plain-barrier", "slot-fade"])
def test_crossing_under_a_tracking_leader_keeps_the_joint_storage_monotone(fade):
    """No obstacles, the leader on the circle (moving throughout): S never rises for every leader motion, with the
    leader's barrier faded at the slots too (it is still a function of the pair's relative position)."""
    start = np.array([[1.0, 0.0, np.pi / 2, 0.0, 0.0], [4.0, 3.0, 0.0, 0.0, 0.0], [-2.0, 3.0, 0.0, 0.0, 0.0]])
    offsets = np.array([[-3.0, -3.0], [3.0, -3.0]])  # crossing: each follower starts near the other's slot
    _, plain, _ = _integrate(start, offsets, np.zeros((0, 3)), "track", 20.0, avoid=False)
    solution, clearance, storages = _integrate(start, offsets, np.zeros((0, 3)), "track", 20.0, fade=fade)
    assert solution.success
    assert np.max(np.diff(storages)) <= 1e-9 * storages[0]
    assert plain.min() < 0 < clearance.min()  # the plain law collides, this one does not
    states = solution.y[:, -1].reshape(3, 5)
    assert np.all(np.hypot(*(states[1:, :2] - states[0, :2] - offsets).T) < 0.1)  # and the formation forms


# --- the env ------------------------------------------------------------------------------------------------


def test_for_env_reads_the_sensing_block_and_matches_the_state_law():
    env = formation_v1.parallel_env(mode="track", layout="narrow-passage", follower_observation="leader_state", dt=0.05)
    observations, _ = env.reset(seed=3)
    policy = PBCFormation.for_env(env, avoidance=True)
    for _ in range(150):  # into the passage, where the barriers act
        observations, *_ = env.step(policy.act(observations))
    follower = policy.follower
    assert isinstance(follower, AvoidanceFollower)
    name = env.followers[0]
    (q, nu, target, velocity, acceleration, centres, velocities, contact, valid), _ = follower.split(
        np.asarray(observations[name], dtype=np.float64)[None]
    )
    states = env.states
    np.testing.assert_allclose(q[0, :2], states[1, :2], atol=1e-4)
    sensed = centres[0][valid[0]]
    bodies = np.concatenate([states[:, :2], env.obstacle_array[:, :2]])
    for centre in sensed:  # every sensed centre is a robot or an obstacle
        assert np.min(np.hypot(*(bodies - centre).T)) < 1e-3
    radii = contact[0][valid[0]]
    expected = {round(2 * RADIUS, 2), round(RADIUS + formation_v1.PASSAGE_OBSTACLE_RADIUS, 2)}
    assert set(np.round(radii, 2)) <= expected


def test_for_env_refuses_what_it_cannot_do():
    env = formation_v1.parallel_env(mode="track", layout="paper")
    with pytest.raises(ValueError, match="leader_state"):
        PBCFormation.for_env(env, avoidance=True)
    env = formation_v1.parallel_env(mode="track", follower_observation="leader_state", sensing_radius=0.2)
    with pytest.raises(ValueError, match="sensing_radius"):
        PBCFormation.for_env(env, avoidance=True)
    from pbc_envs import formation_v0

    with pytest.raises(TypeError, match="formation_v1"):
        PBCFormation.for_env(formation_v0.parallel_env(follower_observation="leader_state"), avoidance=True)


@pytest.mark.parametrize(
    ("gains", "kept"),
    [
        (AvoidanceGains(keep_slots=True, slot_fade_radius=None), True),
        (AvoidanceGains(), True),  # the slot fade (default)
        (AvoidanceGains(slot_fade_radius=None), False),
    ],
    ids=["keep-slots", "slot-fade", "neither"],
)
def test_keep_slots_and_the_slot_fade_leave_the_formation_equilibrium_alone(gains, kept):
    """The paper's stabilizing slots are 0.15 m from the leader's body: with keep_slots the leader pair's δ is that
    gap, with the slot fade its reach shrinks to it at the slot, and the law at the slot is the leader-tracking law's;
    with neither, the barrier pushes the follower off it."""
    env = formation_v1.parallel_env(mode="stabilize", follower_observation="leader_state")
    offsets = env.offsets
    states = {"leader": np.zeros(5)}
    for name, offset in zip(env.followers, offsets, strict=True):
        states[name] = np.array([offset[0], offset[1], 0.3, 0.0, 0.0])
    observations, infos = env.reset(seed=0, options={"states": states})
    assert 0.1 < infos["follower_0"]["min_clearance"] < 0.2  # the slot's gap: 2√2 − 2R = 0.15 m
    avoiding = PBCFormation.for_env(env, avoidance=True, avoidance_gains=gains)
    tracking = PBCFormation.for_env(env, follower_law="leader-tracking")
    names = env.followers
    batch = np.stack([observations[name] for name in names])
    v0 = env.v0_observations(observations)
    u_avoid = avoiding.follower.control(batch)
    u_track = tracking.follower.control(np.stack([v0[name] for name in names]))
    if kept:
        np.testing.assert_allclose(u_avoid, u_track, atol=1e-9)
    else:
        assert np.max(np.abs(u_avoid - u_track)) > 1.0


def test_the_slot_fades_terms_match_finite_differences_and_vanish_at_the_slot():
    """Φ, ∇Φ and d/dt ∇Φ of barrier_field with faded rows: ∇Φ against central differences of Φ, d/dt ∇Φ against
    those of ∇Φ along the motion (ṗ_i, ċ_j); at the slot the faded pair's terms are 0; beyond E the plain barrier."""
    rng = np.random.default_rng(0)
    n, m = 400, 2
    p, p_dot = rng.uniform(-2.0, 2.0, (n, 2)), rng.normal(size=(n, 2))
    centres, velocities = rng.uniform(-2.0, 2.0, (n, m, 2)), rng.normal(size=(n, m, 2))
    contact, valid = np.full((n, m), 0.5), np.ones((n, m), dtype=bool)
    slots = np.full((n, m, 2), np.nan)  # row 0 faded at a slot near the start's relative position, row 1 plain
    slots[:, 0] = p - centres[:, 0] + rng.normal(scale=0.5, size=(n, 2))

    def field(p, centres):
        return barrier_field(p, p_dot, centres, velocities, contact, valid, GAINS, slots=slots)

    potential, gradient, rate, _ = field(p, centres)
    apart = np.min(np.hypot(*np.moveaxis(p[:, None] - centres, -1, 0)) - contact, axis=1) > 0.05
    eps = 1e-6
    numeric = np.stack(
        [(field(p + eps * e, centres)[0] - field(p - eps * e, centres)[0]) / (2 * eps) for e in np.eye(2)], axis=-1
    )
    np.testing.assert_allclose(numeric[apart], gradient[apart], rtol=1e-6, atol=1e-6)
    ahead, behind = (
        field(p + eps * p_dot, centres + eps * velocities),
        field(p - eps * p_dot, centres - eps * velocities),
    )
    np.testing.assert_allclose(((ahead[1] - behind[1]) / (2 * eps))[apart], rate[apart], rtol=1e-5, atol=1e-5)
    assert np.any(slots[:, 0, 0] != 0) and np.ptp(potential[apart]) > 1.0  # the barrier was active
    # at the slot (a gap of 0.3 m, inside δ) the faded barrier is 0 with its derivatives; 1.5 E away, the plain one
    slot = np.array([[[0.8 + 0.3, 0.0]]])
    one = (np.zeros((1, 1, 2)), np.zeros((1, 1, 2)), np.full((1, 1), 0.8), np.ones((1, 1), dtype=bool), GAINS)
    at_slot = barrier_field(slot[:, 0], np.ones((1, 2)), one[0], *one[1:], slots=slot)
    assert float(at_slot[0][0]) == 0.0 and not np.any(at_slot[1]) and not np.any(at_slot[2])
    far = slot[:, 0] + np.array([[0.0, 1.5 * GAINS.slot_fade_radius]])
    faded, plain = (barrier_field(far, np.ones((1, 2)), *one, slots=s_)[:3] for s_ in (slot, None))
    for a, b in zip(faded, plain, strict=True):
        np.testing.assert_array_equal(a, b)
    value, _, _ = slot_fade(np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [2.0, 0.0]]), np.zeros((4, 2)), 1.0)
    np.testing.assert_allclose(value, [0.0, 1 - 0.75**3, 1.0, 1.0])


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, 1e3, True])
def test_slot_fade_radius_is_validated(bad):
    with pytest.raises(ValueError, match="slot_fade_radius"):
        AvoidanceGains(slot_fade_radius=bad)


def test_slots_without_a_fade_radius_are_refused_by_name():
    one = (np.zeros((1, 1, 2)), np.zeros((1, 1, 2)), np.full((1, 1), 0.8), np.ones((1, 1), dtype=bool))
    with pytest.raises(ValueError, match="slot_fade_radius"):
        barrier_field(
            np.ones((1, 2)), np.ones((1, 2)), *one, AvoidanceGains(slot_fade_radius=None), slots=np.ones((1, 1, 2))
        )


def test_with_obstacles_and_a_moving_leader_the_joint_storage_follows_its_balance():
    """dS/dt = Σ_i[−ȳᵢᵀCȳᵢ − k_p k_e zᵢᵀσ(zᵢ)] + k_p Σ_i ∇Φᵢ^obsᵀ ṗ_L (module docstring), integrated alongside the
    closed loop: the residual is what the guarantee lacks with obstacles and a moving formation."""
    from baselines.pbc_avoidance import avoidance_terms

    start = np.array([[1.0, 0.0, np.pi / 2, 0.0, 0.0], [-2.0, -3.0, 0.0, 0.0, 0.0], [4.0, -3.0, 0.0, 0.0, 0.0]])
    offsets = np.array([[-3.0, -3.0], [3.0, -3.0]])
    obstacles = np.array([[-2.5, -0.5, 0.6], [2.0, 4.5, 0.6]])  # near the followers' paths around the circle
    field, storage = _closed_loop(offsets, obstacles, "track", avoid=True)
    sqrt_m = np.sqrt([PARAMS.mass_tilde, PARAMS.inertia_tilde])
    damping = GAINS.damping_matrix

    def powers(x):
        states = x.reshape(3, 5)
        theta_l, nu_l = states[0, 2], states[0, 3:]
        p_l_dot = point_velocity(theta_l, nu_l, PARAMS.d)
        target = states[0, :2] + offsets
        velocity = np.broadcast_to(p_l_dot, target.shape)
        p = states[:, :2]
        centres = np.array([np.concatenate([p[[j for j in range(3) if j != i]], obstacles[:, :2]]) for i in (1, 2)])
        contact = np.array([np.concatenate([np.full(2, 2 * RADIUS), RADIUS + obstacles[:, 2]])] * 2)
        gamma, _, z, _, _ = avoidance_terms(
            states[1:, :3], states[1:, 3:], target, velocity, np.zeros_like(target), centres,
            np.zeros_like(centres), contact, np.ones((2, 4), dtype=bool), GAINS, PARAMS,
        )  # fmt: skip
        y = states[1:, 3:] + gamma / sqrt_m
        # w − ṗ* = −k_e λ σ(z) (λ the braking governor's factor, 1 without it), read off the law's own ν* = −γ/√M
        wanted = point_velocity(states[1:, 2], -gamma / sqrt_m, PARAMS.d)
        sigma = z / np.sqrt(1 + np.sum(z * z, axis=-1, keepdims=True) / GAINS.approach_radius**2)
        correction = wanted - velocity
        throttle = -np.sum(correction * sigma, axis=-1) / (GAINS.approach_rate * np.sum(sigma * sigma, axis=-1))
        np.testing.assert_allclose(correction, -GAINS.approach_rate * throttle[:, None] * sigma, atol=1e-9)
        dissipation = np.einsum("ni,ij,nj->", y, damping, y) - GAINS.position_weight * np.sum(z * correction)
        offset = p[1:, None, :] - obstacles[None, :, :2]
        distance = np.hypot(offset[..., 0], offset[..., 1])
        first = barrier_derivatives(distance - RADIUS - obstacles[None, :, 2], GAINS)[1]
        gradient = np.sum(first[..., None] * offset / distance[..., None], axis=1)
        residual = GAINS.position_weight * np.sum(gradient @ p_l_dot)
        return -dissipation, residual

    def augmented(t, x):
        dissipation, residual = powers(x[:15])
        return np.concatenate([field(t, x[:15]), [dissipation, residual]])

    seconds = 20.0
    times = np.linspace(0.0, seconds, 1001)
    solution = solve_ivp(
        augmented, (0, seconds), np.concatenate([start.ravel(), [0, 0]]), "DOP853", t_eval=times, rtol=1e-10, atol=1e-10
    )
    assert solution.success
    storages = np.array([storage(solution.y[:15, k]) for k in range(len(times))])
    balance = solution.y[15] + solution.y[16]
    np.testing.assert_allclose(storages - storages[0], balance, atol=1e-6 * storages[0])
    assert np.max(np.abs(solution.y[16])) > 1e-6  # the obstacles' residual really acts here
    assert np.max(np.diff(storages)) > 1e-6 * storages[0]  # and S is not monotone: no guarantee is claimed here


# --- the braking governor ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, np.nan, 1e4, True, "1"])
def test_braking_deceleration_is_validated(bad):
    with pytest.raises(ValueError, match="braking_deceleration"):
        AvoidanceGains(braking_deceleration=bad)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, 1e3])
def test_braking_range_is_validated(bad):
    with pytest.raises(ValueError, match="braking_range"):
        AvoidanceGains(braking_range=bad)


def test_unknown_gain_is_refused_by_name():
    with pytest.raises(TypeError, match="braking_distance"):
        AvoidanceGains(braking_distance=1.0)  # type: ignore[call-arg]


def test_for_env_refuses_a_braking_range_beyond_the_sensing_radius():
    env = formation_v1.parallel_env(mode="track", follower_observation="leader_state", sensing_radius=2.5)
    with pytest.raises(ValueError, match="braking_range"):
        PBCFormation.for_env(env, avoidance=True)
    PBCFormation.for_env(env, avoidance=True, avoidance_gains=AvoidanceGains(braking_range=2.5))
    PBCFormation.for_env(env, avoidance=True, avoidance_gains=AvoidanceGains(braking_deceleration=None))


def _correction(gains, q, target, centres, contact):
    """The law's kinematic correction w − ṗ* (target at rest) and z, one follower, bodies at rest."""
    from baselines.pbc_avoidance import avoidance_terms

    zeros = np.zeros((1, 2))
    valid = np.ones(contact.shape, dtype=bool)
    gamma, _, z, _, _ = avoidance_terms(
        q, zeros, target, zeros, zeros, centres, np.zeros_like(centres), contact, valid, gains, PARAMS
    )
    sqrt_m = np.sqrt([PARAMS.mass_tilde, PARAMS.inertia_tilde])
    return point_velocity(q[:, 2], -gamma / sqrt_m, PARAMS.d), z


@pytest.mark.parametrize("gap", [0.05, 0.3, 0.8, 1.4])
def test_the_governor_caps_the_closing_speed_and_never_slows_an_escape(gap):
    """A body straight between the follower and its slot 6 m off: without the governor the correction closes on it
    at about k_e ρ / √2; with it, at most √(a g) (the braking profile) wherever χ = 1 (g ≤ D/2). Slot and body
    swapped (the follower escaping), the correction is the ungoverned one."""
    governed, free = AvoidanceGains(), AvoidanceGains(braking_deceleration=None)
    q = np.array([[0.0, 0.0, 0.3]])
    centres = np.array([[[gap + 2 * RADIUS, 0.0]]])
    contact = np.array([[2 * RADIUS]])
    ahead = np.array([[6.0 + 2 * RADIUS, 0.5]])
    w_free, z = _correction(free, q, ahead, centres, contact)
    w_gov, _ = _correction(governed, q, ahead, centres, contact)
    closing_free, closing_gov = w_free[0, 0], w_gov[0, 0]  # n = (−1, 0): closing = +x velocity
    assert gap < 0.5 or z[0, 0] < 0  # from 0.8 m on the correction approaches: the cap below is exercised
    if z[0, 0] < 0:  # the formation error still beats the barrier at this gap: the correction approaches
        assert closing_free > np.sqrt(governed.braking_deceleration * gap)
        assert 0 < closing_gov <= np.sqrt(governed.braking_deceleration * gap) * (1 + 1e-9)
        np.testing.assert_allclose(w_gov / np.hypot(*w_gov.T), w_free / np.hypot(*w_free.T), atol=1e-12)  # λ scales
    behind = np.array([[-6.0, 0.5]])
    w_free, _ = _correction(free, q, behind, centres, contact)
    w_gov, _ = _correction(governed, q, behind, centres, contact)
    np.testing.assert_allclose(w_gov, w_free, atol=1e-12)


# Crossing starts (formation_v1 layout "crossing", nominal, dt = 0.05) in which the law as first shipped (no
# governor, C = diag(20, 20)) brought a follower into contact: with the leader (stabilize) or with the other
# follower or the leader (track), first contact within 2.4 s (stabilize) and 6.3 s (track).
CROSSING_COLLIDED = {"stabilize": [9, 12, 15], "track": [2, 9, 10, 11, 12, 13, 14]}


@pytest.mark.parametrize("mode", ["stabilize", "track"])
def test_crossing_starts_that_collided_before_no_longer_collide(mode):
    from agents.formation.followers import formation_episodes

    seeds = CROSSING_COLLIDED[mode]
    kwargs = {"mode": mode, "layout": "crossing", "dt": 0.05, "follower_observation": "leader_state"}
    old = AvoidanceGains(
        braking_deceleration=None,
        damping_gain=(20.0, 20.0),
        safety_margin=0.0,
        prediction_horizon=0.0,
        **BEFORE_FADE,
    )
    before = formation_episodes(
        None, kwargs | {"max_cycles": 160}, seeds, "tuned", version="v1", avoidance=True, avoidance_gains=old
    )
    assert all(before["collided"])  # the old law collides in each, within 8 s
    after = formation_episodes(None, kwargs | {"max_cycles": 1200}, seeds, "tuned", version="v1", avoidance=True)
    assert not any(after["collided"]) and min(after["min_clearance"]) > 0  # the default law in none, over 60 s
    assert after["failures"] == 0


# --- the safety margin and the delay prediction -------------------------------------------------------------------

# Starts (formation_v1, ``combined``, dt = 0.05, ``experiments/avoidance.py``'s seeds) in which the law before the
# margin and the prediction (safety_margin 0, prediction_horizon 0) brought a follower into contact within 3 s:
# follower–leader (crossing) and follower–obstacle or follower–leader in a pocket (obstacle-field), the input
# saturated from g = 0.6 m on; the one-step delay is what breaks them (module docstring, "Safety margin").
# Track mode draws the obstacle field along the episode's reference, so that row runs its full 60 s episodes.
COMBINED_COLLIDED = [
    ("stabilize", "crossing", [46], 3.0),
    ("stabilize", "obstacle-field", [2], 3.0),
    ("track", "crossing", [44], 3.0),
    ("track", "obstacle-field", [4, 37, 55], 60.0),
]


@pytest.mark.parametrize(("mode", "layout", "seeds", "seconds"), COMBINED_COLLIDED, ids=lambda x: str(x))
def test_combined_starts_that_collided_before_the_margin_no_longer_collide(mode, layout, seeds, seconds):
    from agents.formation.followers import formation_episodes
    from experiments.avoidance import env_kwargs

    kwargs = env_kwargs(mode, layout, "combined", 0.05, seconds)
    old = AvoidanceGains(safety_margin=0.0, prediction_horizon=0.0, **BEFORE_FADE)
    before = formation_episodes(None, kwargs, seeds, "tuned", version="v1", avoidance=True, avoidance_gains=old)
    assert all(before["collided"])  # the law without them collides in each, within 3 s
    longer = env_kwargs(mode, layout, "combined", 0.05, max(seconds, 8.0))
    after = formation_episodes(None, longer, seeds, "tuned", version="v1", avoidance=True)
    assert not any(after["collided"]) and min(after["min_clearance"]) > 0  # the default law in none, over 8 s
    assert after["failures"] == 0


# Starts (``experiments/avoidance.py``'s seeds) in which the law before the slot fade (κ = 0.1 m², no fade) brought a
# follower into contact with the leader: track ``crossing`` nominal at dt = 0.01 (seed 69, 33 steps) and
# ``combined`` at dt = 0.05 (seed 28, 4 steps) of the shipped table before this change (the first at 4.1 s, the
# second later in its 60 s episode).
FADE_COLLIDED = [("nominal", 0.01, 69, 8.0), ("combined", 0.05, 28, 60.0)]


@pytest.mark.parametrize(("scenario", "dt", "seed", "seconds"), FADE_COLLIDED, ids=lambda x: str(x))
def test_crossing_starts_that_collided_before_the_slot_fade_no_longer_collide(scenario, dt, seed, seconds):
    from agents.formation.followers import formation_episodes
    from experiments.avoidance import env_kwargs

    kwargs = env_kwargs("track", "crossing", scenario, dt, seconds)
    old = AvoidanceGains(**BEFORE_FADE)
    before = formation_episodes(None, kwargs, [seed], "tuned", version="v1", avoidance=True, avoidance_gains=old)
    after = formation_episodes(None, kwargs, [seed], "tuned", version="v1", avoidance=True)
    assert all(before["collided"]) and not any(after["collided"]) and min(after["min_clearance"]) > 0
    assert after["failures"] == 0


def test_safety_margin_and_prediction_horizon_are_validated_and_zero_is_the_law_before():
    for name, bad in (("safety_margin", -0.1), ("safety_margin", np.inf), ("prediction_horizon", -1.0)):
        with pytest.raises(ValueError, match=name):
            AvoidanceGains(**{name: bad})
    with pytest.raises(ValueError, match="prediction_horizon"):
        AvoidanceGains(prediction_horizon=True)
    g = np.linspace(0.0, 3.0, 301)
    plain = AvoidanceGains(safety_margin=0.0)
    kappa, delta = plain.barrier_weight, plain.detection_distance
    s = np.maximum(g / delta, CLEARANCE_FLOOR)
    a = np.where(s < 1, 1 / s - 1, 0.0)
    before = (kappa / 3 * a**3, -kappa / delta * a**2 / s**2, 2 * kappa / delta**2 * (a / s**4 + a**2 / s**3))
    np.testing.assert_allclose(np.stack(barrier_derivatives(g, plain)), np.stack(before), rtol=1e-12)  # as shipped
    # the margin acts as bodies about μ larger well inside δ and leaves β = 0 beyond δ (for_env's sensing check)
    margin = GAINS.safety_margin
    value, _, _ = barrier_derivatives(g, GAINS)
    assert np.all(value[g >= GAINS.detection_distance] == 0)
    inside = (g > 3 * margin) & (g < 0.5 * GAINS.detection_distance)
    assert np.all(value[inside] > barrier_derivatives(g[inside], plain)[0])
    assert np.all(value[inside] < barrier_derivatives(g[inside] - margin, plain)[0])
