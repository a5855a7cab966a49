"""Seeded fuzz suite: hostile actions, reset options, constructor arguments, vector batches, formation action dicts.

Every case must be either refused with a ``TypeError``/``ValueError`` whose message names the argument, or accepted
with finite outputs inside the spaces; after every refusal the env must continue bit-identically to a twin (same
seed) that never saw it; no call may take longer than :data:`CALL_LIMIT_S` (a "hang").

Hypothesis runs derandomized (a fixed seed per test), so the cases are the same on every run. The default profile
takes well under a minute; ``pytest -m fuzz_long tests/test_fuzz.py`` runs the long profile (>= 10,000 cases). The
outcome counts are printed at the end of the module (``-s`` not needed).
"""

from __future__ import annotations

import collections
import contextlib
import math
import signal

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from pbc_envs import formation_v0
from pbc_envs.dynamics import RobotParams
from pbc_envs.envs.stabilize import DiffDriveStabilizeEnv
from pbc_envs.envs.track import DiffDriveTrackEnv
from pbc_envs.vector import DiffDriveStabilizeVectorEnv

#: Wall-clock limit of one env call (s); exceeding it counts as a hang and fails the case.
CALL_LIMIT_S = 30

#: Examples per test: (default profile, long profile).
BUDGETS = {
    "single_action": (150, 2500),
    "single_reset": (120, 2000),
    "constructor": (60, 900),
    "track_constructor": (4, 40),
    "vector": (100, 2000),
    "formation_action": (100, 2000),
    "formation_reset": (60, 1000),
}
PROFILES = ["default", pytest.param("long", marks=pytest.mark.fuzz_long)]

COUNTS: collections.Counter = collections.Counter()


class Hang(Exception):
    pass


@contextlib.contextmanager
def time_limit(seconds: float = CALL_LIMIT_S):
    def handler(signum, frame):
        raise Hang(f"call took longer than {seconds} s")

    previous = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@pytest.fixture(scope="module", autouse=True)
def report(request):
    yield
    total = sum(COUNTS[key] for key in ("accepted", "ValueError", "TypeError"))
    line = (
        f"fuzz: {total} cases: {COUNTS['accepted']} accepted, {COUNTS['ValueError']} ValueError, "
        f"{COUNTS['TypeError']} TypeError; {COUNTS['hang']} hangs, {COUNTS['non_finite']} non-finite, "
        f"{COUNTS['state_change']} state changes after refusals"
    )
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    with capture.global_and_fixture_disabled() if capture is not None else contextlib.nullcontext():
        print("\n" + line)


def fuzz_settings(name: str, profile: str):
    examples = BUDGETS[name][0 if profile == "default" else 1]
    return settings(
        max_examples=examples,
        derandomize=True,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
        print_blob=True,
    )


# --- hostile values ------------------------------------------------------------------------------------------
class Opaque:
    def __repr__(self) -> str:
        return "Opaque()"


weird_scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10.0, 10.0),
    st.integers(-(10**6), 10**6),
    st.sampled_from([10**400, -(10**400), 1e300, -1e300, 1e-300, 0, 1, -1, 0.05, 2.0, 1e6, 1e12]),
    st.booleans(),
    st.text(max_size=3),
    st.complex_numbers(max_magnitude=10.0),
    st.none(),
    st.sampled_from([np.float32(0.5), np.int64(3), np.bool_(True), np.nan, "0.05", b"1", Opaque()]),
)


def arrays(shapes):
    dtypes = st.sampled_from([np.float64, np.float32, np.int64, np.bool_, np.complex128])
    return dtypes.flatmap(
        lambda dtype: hnp.arrays(
            dtype,
            st.sampled_from(shapes),
            elements=hnp.from_dtype(np.dtype(dtype), allow_nan=True, allow_infinity=True)
            if np.dtype(dtype).kind in "fc"
            else None,
        )
    )


def hostile_vectors(length: int, valid: st.SearchStrategy):
    """Mostly near-valid vectors of ``length``, plus wrong shapes, wrong types, non-finite and huge values."""
    return st.one_of(
        valid,
        valid,
        st.lists(weird_scalars, min_size=length, max_size=length),
        st.lists(weird_scalars, max_size=length + 2),
        arrays([(length,), (1, length), (length + 1,), (), (length, 1)]),
        weird_scalars,
        st.lists(st.lists(st.floats(-2, 2), min_size=1, max_size=3), max_size=3),
        st.dictionaries(st.text(max_size=2), st.floats(), max_size=2),
    )


valid_actions = st.lists(st.floats(-3.0, 3.0), min_size=2, max_size=2)
hostile_actions = hostile_vectors(2, valid_actions)
valid_states = st.lists(st.floats(-12.0, 12.0), min_size=5, max_size=5)
hostile_states = hostile_vectors(5, valid_states)


# --- checks -----------------------------------------------------------------------------------------------------
def equal(first, second) -> bool:
    if isinstance(first, dict):
        return (
            isinstance(second, dict)
            and first.keys() == second.keys()
            and all(equal(first[k], second[k]) for k in first)
        )
    if isinstance(first, (tuple, list)):
        return len(first) == len(second) and all(equal(a, b) for a, b in zip(first, second, strict=True))
    if isinstance(first, np.ndarray) or isinstance(second, np.ndarray):
        return np.asarray(first).dtype == np.asarray(second).dtype and np.array_equal(first, second)
    return type(first) is type(second) and first == second


def all_finite(value) -> bool:
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    if isinstance(value, (tuple, list)):
        return all(all_finite(v) for v in value)
    if isinstance(value, np.ndarray):
        return value.dtype.kind not in "fc" or bool(np.all(np.isfinite(value)))
    if isinstance(value, (float, np.floating)):
        return math.isfinite(value)
    return True


def attempt(call, names: tuple[str, ...]):
    """Run ``call``; return ``(accepted, result)``. A refusal must name one of ``names``; anything else fails."""
    try:
        with time_limit():
            result = call()
    except Hang:
        COUNTS["hang"] += 1
        raise
    except (TypeError, ValueError) as error:
        kind = "TypeError" if isinstance(error, TypeError) else "ValueError"
        COUNTS[kind] += 1
        message = str(error)
        assert any(name in message for name in names), f"{kind} does not name any of {names}: {message}"
        return False, None
    COUNTS["accepted"] += 1
    return True, result


def check_finite(result, spaces=None) -> None:
    if not all_finite(result):
        COUNTS["non_finite"] += 1
        raise AssertionError(f"non-finite output: {result!r}")
    if spaces is not None:
        for space, observation in spaces:
            assert space.contains(observation), f"observation outside its space: {observation!r}"


def check_twins(result, twin_result) -> None:
    if not equal(result, twin_result):
        COUNTS["state_change"] += 1
        raise AssertionError("the env diverged from its twin after a refused call")


# --- single-robot envs ------------------------------------------------------------------------------------------
_ENV_CACHE: dict = {}


def twins(key: str, factory):
    if key not in _ENV_CACHE:
        _ENV_CACHE[key] = (factory(), factory())
    return _ENV_CACHE[key]


SINGLE = {
    "stabilize": lambda: DiffDriveStabilizeEnv(),
    "perturbed": lambda: DiffDriveStabilizeEnv(
        observation_noise=0.05, control_delay=2, randomization={"m": (0.8, 1.2)}, init_velocity_range=1.0
    ),
    "track": lambda: DiffDriveTrackEnv(),
    "delay_range": lambda: DiffDriveTrackEnv(
        control_delay=(0, 3), randomization={"I": (0.9, 1.1)}, cost_bound=2.0, episode_seconds=0.1
    ),
}


def single_step_obs(env, step):
    observation, reward, terminated, truncated, info = step
    check_finite((observation, reward, info), [(env.observation_space, observation)])


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("task", list(SINGLE))
def test_single_env_actions(task, profile):
    env, twin = twins(task, SINGLE[task])

    @fuzz_settings("single_action", profile)
    @given(seed=st.integers(0, 2**16), warmup=st.integers(0, 3), action=hostile_actions, follow=valid_actions)
    def run(seed, warmup, action, follow):
        for e in (env, twin):
            e.reset(seed=seed)
            for _ in range(warmup):
                e.step(np.array([0.3, -0.2]))
        accepted, result = attempt(lambda: env.step(action), ("action",))
        if accepted:
            single_step_obs(env, result)
            check_twins(result, twin.step(action))
        check_twins(env.step(follow), twin.step(follow))

    run()


options_strategy = st.one_of(
    st.none(),
    st.fixed_dictionaries({"state": hostile_states}),
    st.fixed_dictionaries({"state": valid_states}),
    st.dictionaries(st.sampled_from(["state", "sate", "states", "reset_mask", 1]), hostile_states, max_size=2),
    weird_scalars,
    st.lists(weird_scalars, max_size=2),
)
seed_strategy = st.one_of(st.none(), st.integers(-5, 2**20), weird_scalars)


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("task", list(SINGLE))
def test_single_env_reset_options(task, profile):
    env, twin = twins(task, SINGLE[task])

    @fuzz_settings("single_reset", profile)
    @given(start=st.integers(0, 2**16), seed=seed_strategy, options=options_strategy, follow=valid_actions)
    def run(start, seed, options, follow):
        for e in (env, twin):
            e.reset(seed=start)
            e.step(np.array([0.5, 0.5]))
        accepted, result = attempt(lambda: env.reset(seed=seed, options=options), ("options", "seed"))
        if accepted:
            check_finite(result, [(env.observation_space, result[0])])
            check_twins(result, twin.reset(seed=seed, options=options))
        check_twins(env.step(follow), twin.step(follow))

    run()


# --- constructor arguments ----------------------------------------------------------------------------------------
def param_values():
    return st.one_of(
        weird_scalars, st.lists(st.floats(0.1, 3.0), min_size=1, max_size=2), hostile_vectors(2, valid_actions)
    )


KWARGS = {
    "dt": st.one_of(st.floats(1e-5, 2.0), weird_scalars),
    "substeps": st.one_of(st.integers(0, 20), st.sampled_from([1000, 1001, 10**12, 1e20]), weird_scalars),
    "arena_size": st.one_of(st.floats(0.5, 50.0), weird_scalars),
    "velocity_limits": param_values(),
    "action_limits": param_values(),
    "damping": param_values(),
    "heading_weight": weird_scalars,
    "effort_weight": weird_scalars,
    "cost_bound": st.one_of(st.floats(0.0, 100.0), st.sampled_from([1e12, 1e12 * (1 + 1e-15), 1e13]), weird_scalars),
    "episode_seconds": st.one_of(
        st.floats(0.0, 120.0), st.sampled_from([1e-300, 1e3, 1e4, 5e5, 1e6, 1e300]), weird_scalars
    ),
    "observation_noise": st.one_of(st.floats(0.0, 2.0), param_values()),
    "control_delay": st.one_of(
        st.integers(0, 5),
        st.sampled_from([10_000, 10_001, (0, 10_000), (0, 10_001), (3, 3), [1, 2], (2, 1), (0, 1, 2), ()]),
        st.tuples(st.integers(-1, 5), st.integers(-1, 5)),
        st.lists(weird_scalars, min_size=2, max_size=2),
        weird_scalars,
    ),
    "init_position_range": st.one_of(st.floats(0.0, 5.0), weird_scalars),
    "init_heading_range": weird_scalars,
    "init_velocity_range": st.one_of(st.floats(0.0, 20.0), weird_scalars),
    "phase_frequency": weird_scalars,
    "randomization": st.one_of(
        st.none(),
        weird_scalars,
        st.dictionaries(st.sampled_from(["m", "I", "J", "d", "damping", "mass"]), param_values(), max_size=2),
    ),
    "params": st.dictionaries(st.sampled_from(["d", "l", "r", "m", "I", "J"]), weird_scalars, max_size=2),
    "nominal_params": st.one_of(weird_scalars, st.just(RobotParams())),
}
FORMATION_KWARGS = {
    **KWARGS,  # the formation env takes every single-env argument, perturbations included
    "max_cycles": st.one_of(st.integers(0, 50), st.sampled_from([10**7, 10**7 + 1, 10**12, 1e300]), weird_scalars),
    "n_followers": st.one_of(st.none(), st.integers(0, 3), weird_scalars),
    "offsets": st.one_of(st.none(), st.lists(hostile_vectors(2, valid_actions), max_size=3)),
    "mode": st.sampled_from(["stabilize", "orbit", 5, None, ["track"]]),
    "scripted_leader": st.sampled_from([False, True, "yes", None, 1]),
}


def kwargs_strategy(table, names=None):
    names = list(table) if names is None else names
    return st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True).flatmap(
        lambda keys: st.fixed_dictionaries({key: table[key] for key in keys})
    )


def build(factory, kwargs):
    kwargs = dict(kwargs)
    for key in ("params",):
        if isinstance(kwargs.get(key), dict):
            kwargs[key] = RobotParams(**kwargs[key])
    return factory(**kwargs)


def roll(env, steps: int = 6) -> None:
    """Reset and step an accepted env: every output finite and inside the spaces."""
    with time_limit():
        observation, info = env.reset(seed=0)
        check_finite((observation, info), [(env.observation_space, observation)])
        rng = np.random.default_rng(0)
        for _ in range(steps):
            result = env.step(rng.uniform(-1.0, 1.0, 2))
            single_step_obs(env, result)
            if result[2] or result[3]:
                break


def constructor_names(kwargs) -> tuple[str, ...]:
    return (*kwargs, "RobotParams")


@pytest.mark.parametrize("profile", PROFILES)
def test_stabilize_constructor_kwargs(profile):
    @fuzz_settings("constructor", profile)
    @given(kwargs=kwargs_strategy(KWARGS))
    def run(kwargs):
        accepted, env = attempt(lambda: build(DiffDriveStabilizeEnv, kwargs), constructor_names(kwargs))
        if accepted:
            roll(env)

    run()


@pytest.mark.parametrize("profile", PROFILES)
def test_track_constructor_kwargs(profile):
    table = {**KWARGS, "reference": st.sampled_from(["circle", "line", "spiral", ["circle"], None, 3])}
    names = ["dt", "substeps", "reference", "init_position_range", "init_velocity_range", "arena_size", "params"]

    @fuzz_settings("track_constructor", profile)
    @given(kwargs=kwargs_strategy(table, names))
    def run(kwargs):
        accepted, env = attempt(lambda: build(DiffDriveTrackEnv, kwargs), constructor_names(kwargs))
        if accepted:
            roll(env)

    run()


@pytest.mark.parametrize("profile", PROFILES)
def test_formation_constructor_kwargs(profile):
    @fuzz_settings("constructor", profile)
    @given(kwargs=kwargs_strategy(FORMATION_KWARGS, [k for k in FORMATION_KWARGS if k != "reference"]))
    def run(kwargs):
        if kwargs.get("mode") == "track":  # pragma: no cover - not drawn (the reference costs ~1 s)
            return
        accepted, env = attempt(lambda: build(formation_v0.parallel_env, kwargs), constructor_names(kwargs))
        if accepted:
            with time_limit():
                observations, infos = env.reset(seed=0)
                check_finite((observations, infos, env.state()))
                for _ in range(4):
                    if not env.agents:
                        break
                    result = env.step({agent: np.array([0.5, -0.5]) for agent in env.agents})
                    check_finite((*result, env.state()))
                    for agent, observation in result[0].items():
                        assert env.observation_space(agent).contains(observation)
                    assert env.state_space.contains(env.state())

    run()


# --- vector env batches -------------------------------------------------------------------------------------------
N_VECTOR = 3
valid_batches = st.lists(valid_actions, min_size=N_VECTOR, max_size=N_VECTOR)
hostile_batches = st.one_of(
    valid_batches,
    hostile_vectors(N_VECTOR, valid_batches),
    arrays([(N_VECTOR, 2), (N_VECTOR,), (2,), (N_VECTOR + 1, 2), (N_VECTOR, 3), (1, N_VECTOR, 2)]),
)
vector_options = st.one_of(
    st.none(),
    weird_scalars,
    st.fixed_dictionaries(
        {},
        optional={
            "state": st.one_of(
                valid_states,
                hostile_states,
                st.lists(valid_states, min_size=N_VECTOR, max_size=N_VECTOR),
                arrays([(4,), (N_VECTOR, 5), (2, 5), (1, 5), (N_VECTOR, 4)]),
            ),
            "reset_mask": st.one_of(
                st.lists(st.booleans(), min_size=N_VECTOR, max_size=N_VECTOR).map(np.array),
                hostile_vectors(N_VECTOR, st.lists(st.booleans(), min_size=N_VECTOR, max_size=N_VECTOR)),
            ),
            "bogus": weird_scalars,
        },
    ),
)


@pytest.mark.parametrize("profile", PROFILES)
def test_vector_env_batches(profile):
    env, twin = twins(
        "vector",
        lambda: DiffDriveStabilizeVectorEnv(
            num_envs=N_VECTOR, max_episode_steps=5, observation_noise=0.05, control_delay=(0, 2)
        ),
    )
    follow = np.full((N_VECTOR, 2), 0.4)

    @fuzz_settings("vector", profile)
    @given(
        seed=st.integers(0, 2**16),
        reset_first=st.booleans(),
        actions=hostile_batches,
        options=vector_options,
        reset_seed=st.one_of(st.none(), st.integers(-2, 100), weird_scalars, st.lists(st.integers(0, 9), max_size=4)),
    )
    def run(seed, reset_first, actions, options, reset_seed):
        for e in (env, twin):
            e.reset(seed=seed)
            e.step(follow)
        if reset_first:
            accepted, result = attempt(
                lambda: env.reset(seed=reset_seed, options=options), ("options", "seed", "reset_mask")
            )
            if accepted:
                check_finite(result, [(env.observation_space, result[0])])
                check_twins(result, twin.reset(seed=reset_seed, options=options))
        else:
            accepted, result = attempt(lambda: env.step(actions), ("action",))
            if accepted:
                check_finite(result, [(env.observation_space, result[0])])
                check_twins(result, twin.step(actions))
        check_twins(env.step(follow), twin.step(follow))

    run()


# --- formation action dicts -----------------------------------------------------------------------------------------
AGENTS = ["leader", "follower_0", "follower_1"]
formation_actions = st.one_of(
    st.fixed_dictionaries({agent: valid_actions for agent in AGENTS}),
    st.fixed_dictionaries({agent: hostile_actions for agent in AGENTS}),
    st.dictionaries(st.sampled_from([*AGENTS, "ghost", 0, None]), hostile_actions, max_size=4),
    weird_scalars,
    st.lists(hostile_actions, max_size=3),
)


def formation_step_check(env, result):
    check_finite((*result, env.state()))
    for agent, observation in result[0].items():
        assert env.observation_space(agent).contains(observation)


@pytest.mark.parametrize("profile", PROFILES)
def test_formation_action_dicts(profile):
    env, twin = twins("formation", lambda: formation_v0.parallel_env(max_cycles=8))

    @fuzz_settings("formation_action", profile)
    @given(seed=st.integers(0, 2**16), warmup=st.integers(0, 8), actions=formation_actions)
    def run(seed, warmup, actions):
        for e in (env, twin):
            e.reset(seed=seed)
            for _ in range(warmup):
                if e.agents:
                    e.step({agent: np.array([0.2, 0.1]) for agent in e.agents})
        if not env.agents:
            with pytest.raises(RuntimeError):
                env.step(actions)
            return
        accepted, result = attempt(lambda: env.step(actions), ("actions",))
        if accepted:
            formation_step_check(env, result)
            check_twins(result, twin.step(actions))
        if env.agents:
            follow = {agent: np.array([-0.3, 0.2]) for agent in env.agents}
            check_twins(env.step(follow), twin.step(follow))
        check_twins((env.agents, env.state()), (twin.agents, twin.state()))

    run()


formation_options = st.one_of(
    st.none(),
    weird_scalars,
    st.dictionaries(st.sampled_from(["states", "state", "options", 1]), weird_scalars, max_size=2),
    st.fixed_dictionaries(
        {"states": st.dictionaries(st.sampled_from([*AGENTS, "ghost", 3]), hostile_states, max_size=3)}
    ),
)


@pytest.mark.parametrize("profile", PROFILES)
def test_formation_reset_options(profile):
    env, twin = twins("formation", lambda: formation_v0.parallel_env(max_cycles=8))

    @fuzz_settings("formation_reset", profile)
    @given(start=st.integers(0, 2**16), finish=st.booleans(), seed=seed_strategy, options=formation_options)
    def run(start, finish, seed, options):
        for e in (env, twin):
            e.reset(seed=start)
            for _ in range(8 if finish else 1):  # finish: the episode is over (agents == [])
                if e.agents:
                    e.step({agent: np.array([0.2, 0.1]) for agent in e.agents})
        accepted, result = attempt(lambda: env.reset(seed=seed, options=options), ("options", "seed"))
        if accepted:
            check_finite(result)
            check_twins(result, twin.reset(seed=seed, options=options))
        check_twins((env.agents, env.state(), env.time), (twin.agents, twin.state(), twin.time))
        if env.agents:
            follow = {agent: np.array([-0.3, 0.2]) for agent in env.agents}
            check_twins(env.step(follow), twin.step(follow))

    run()
