"""The port-Hamiltonian model against scipy's solve_ivp, analytic cases and its own energy balance."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pbc_envs import dynamics
from pbc_envs.dynamics import RobotParams

PARAMS = RobotParams()


def reference_zoh(state, inputs_at, dt, steps, damping=0.0):
    """Integrate with solve_ivp (rtol 1e-10) holding the input constant over each period."""
    state = np.array(state, dtype=float)
    for k in range(steps):
        u = inputs_at(k * dt)
        state = solve_ivp(
            lambda _t, s, u=u: dynamics.vector_field(s, u, PARAMS, damping),
            (0.0, dt),
            state,
            method="DOP853",
            rtol=1e-10,
            atol=1e-12,
        ).y[:, -1]
    return state


def test_paper_parameters():
    assert PARAMS.mass_tilde == pytest.approx(33.0)
    assert PARAMS.inertia_tilde == pytest.approx(24.68)
    np.testing.assert_allclose(PARAMS.inertia_matrix, np.diag([33.0, 24.68]))


def test_vector_field_matches_eq_24_and_ph_form():
    rng = np.random.default_rng(1)
    state, u = rng.normal(size=5), rng.normal(size=2)
    x, y, theta, v, omega = state
    expected = [
        v * np.cos(theta) - PARAMS.d * omega * np.sin(theta),
        v * np.sin(theta) + PARAMS.d * omega * np.cos(theta),
        omega,
        (PARAMS.m * PARAMS.d * omega**2 + u[0]) / 33.0,
        (-PARAMS.m * PARAMS.d * omega * v + u[1]) / 24.68,
    ]
    np.testing.assert_allclose(dynamics.vector_field(state, u, PARAMS), expected, rtol=1e-14)
    # The same field from the port-Hamiltonian matrices: q̇ = J12 ν, p̄ dynamics M ν̇ = J22 ν + u.
    j12 = dynamics.kinematic_matrix(theta, PARAMS.d)
    j22 = dynamics.interconnection_matrix(omega, PARAMS)
    np.testing.assert_allclose(j22, -j22.T)
    nu_dot = np.linalg.solve(PARAMS.inertia_matrix, j22 @ state[3:] + u)
    np.testing.assert_allclose(dynamics.vector_field(state, u, PARAMS), np.concatenate([j12 @ state[3:], nu_dot]))


@pytest.mark.parametrize(
    "inputs_at",
    [lambda t: np.array([3.0, -1.0]), lambda t: np.array([10.0 * np.sin(t), 5.0 * np.cos(2.0 * t)])],
    ids=["constant", "time-varying"],
)
@pytest.mark.parametrize("substeps", [1, 2])  # 1 is the envs' default: errors ~6e-10 (constant), ~5e-9 (varying)
def test_rk4_matches_solve_ivp_over_10_seconds(inputs_at, substeps):
    dt, steps = 0.05, 200
    state = np.array([0.3, -0.2, 0.5, 0.4, -0.3])
    reference = state.copy()
    worst = 0.0
    for k in range(steps):
        u = inputs_at(k * dt)
        state = dynamics.rk4_step(state, u, PARAMS, dt, substeps=substeps)
        reference = reference_zoh(reference, lambda _t, u=u: u, dt, 1)
        worst = max(worst, float(np.max(np.abs(state - reference))))
    assert worst <= 1e-8


def test_straight_line_analytic():
    force, t_end, dt = 2.0, 5.0, 0.05
    state = np.array([1.0, 2.0, 0.0, 0.5, 0.0])
    for _ in range(int(t_end / dt)):
        state = dynamics.rk4_step(state, [force, 0.0], PARAMS, dt)
    acceleration = force / PARAMS.mass_tilde
    np.testing.assert_allclose(
        state,
        [1.0 + 0.5 * t_end + 0.5 * acceleration * t_end**2, 2.0, 0.0, 0.5 + acceleration * t_end, 0.0],
        atol=1e-12,
    )


def test_turning_in_place_about_the_axle():
    # v = 0 needs u1 = −m d ω² (centripetal); then ω is constant and the mass centre circles the fixed axle.
    omega, t_end, dt = 0.8, 4.0, 0.01
    state = np.array([0.0, 0.0, 0.3, 0.0, omega])
    u = [-PARAMS.m * PARAMS.d * omega**2, 0.0]
    for _ in range(int(round(t_end / dt))):
        state = dynamics.rk4_step(state, u, PARAMS, dt)
    theta = 0.3 + omega * t_end
    axle = -PARAMS.d * np.array([np.cos(0.3), np.sin(0.3)])
    expected_position = axle + PARAMS.d * np.array([np.cos(theta), np.sin(theta)])
    np.testing.assert_allclose(state, [*expected_position, theta, 0.0, omega], atol=1e-9)


def test_batched_step_equals_loop():
    rng = np.random.default_rng(2)
    states, inputs = rng.normal(size=(7, 5)), rng.normal(size=(7, 2))
    damping = np.abs(rng.normal(size=(7, 2)))
    batched = dynamics.rk4_step(states, inputs, PARAMS, 0.05, 3, damping)
    looped = np.stack(
        [dynamics.rk4_step(s, u, PARAMS, 0.05, 3, b) for s, u, b in zip(states, inputs, damping, strict=True)]
    )
    np.testing.assert_array_equal(batched, looped)


def test_per_robot_parameters_broadcast():
    rng = np.random.default_rng(3)
    states, inputs = rng.normal(size=(3, 5)), rng.normal(size=(3, 2))
    masses = np.array([0.5, 1.0, 2.0])
    batched = dynamics.vector_field(states, inputs, RobotParams(m=masses))
    looped = np.stack(
        [dynamics.vector_field(s, u, RobotParams(m=m)) for s, u, m in zip(states, inputs, masses, strict=True)]
    )
    np.testing.assert_allclose(batched, looped, rtol=1e-15)


def test_energy_balance():
    rng = np.random.default_rng(4)
    state, u, damping = rng.normal(size=5), rng.normal(size=2), np.array([0.3, 0.7])
    derivative = dynamics.vector_field(state, u, PARAMS, damping)
    power = PARAMS.mass_tilde * state[3] * derivative[3] + PARAMS.inertia_tilde * state[4] * derivative[4]
    nu = state[3:]
    assert power == pytest.approx(nu @ u - nu @ (damping * nu), rel=1e-12)
    # Unforced and undamped, the energy is conserved (J22 skew); damped, it never increases.
    free = np.array([0.0, 0.0, 0.0, 1.0, 0.5])
    energies = []
    for _ in range(200):
        free = dynamics.rk4_step(free, [0.0, 0.0], PARAMS, 0.05, 2)
        energies.append(float(dynamics.hamiltonian(free, PARAMS)))
    assert np.ptp(energies) < 1e-8
    damped, previous = np.array([0.0, 0.0, 0.0, 1.0, 0.5]), np.inf
    for _ in range(200):
        damped = dynamics.rk4_step(damped, [0.0, 0.0], PARAMS, 0.05, 2, damping)
        energy = float(dynamics.hamiltonian(damped, PARAMS))
        assert energy <= previous
        previous = energy


def test_wheel_torque_map_roundtrip():
    torques = np.array([[1.0, 2.0], [-0.5, 0.3]])
    inputs = dynamics.wheel_torques_to_inputs(torques, PARAMS)
    np.testing.assert_allclose(inputs[0], [3.0 / 0.25, 1.2 * 1.0 / 0.5])
    np.testing.assert_allclose(dynamics.inputs_to_wheel_torques(inputs, PARAMS), torques)


@pytest.mark.parametrize("field", ["d", "l", "r", "m", "I"])
@pytest.mark.parametrize("value", [0.0, -1.0, np.nan])
def test_invalid_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"RobotParams.{field} must"):
        RobotParams(**{field: value})


def test_invalid_wheel_inertia_and_step_arguments():
    with pytest.raises(ValueError, match="RobotParams.J must be >= 0"):
        RobotParams(J=-0.1)
    with pytest.raises(ValueError, match="dt must be"):
        dynamics.rk4_step(np.zeros(5), np.zeros(2), PARAMS, 0.0)
    with pytest.raises(ValueError, match="substeps must be"):
        dynamics.rk4_step(np.zeros(5), np.zeros(2), PARAMS, 0.05, substeps=0)
    with pytest.raises(ValueError, match="damping"):
        dynamics.validate_damping([-1.0, 0.0])
    with pytest.raises(TypeError, match="no field"):
        PARAMS.scaled(mass=2.0)
