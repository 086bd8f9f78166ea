"""Functional API: shapes, dtypes, one compilation for every topology, batching, bad input."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acdzero_jax.envs.cc4 import CC4Env, actions as A, constants as C
from acdzero_jax.envs.cc4.state import FIRST, LAST, MID
from acdzero_jax.envs.cc4.wrappers import VecCC4

from .helpers import NO_MSG, SLEEP


def _shapes(tree):
    return jax.tree.map(lambda x: (x.shape, x.dtype), tree)


class TestStepAPI(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_reset_and_step_shapes(self):
        env = CC4Env()
        state, ts = self.variant(env.reset)(jax.random.key(0))
        chex.assert_shape(ts.observation.action_mask, (5, A.MAX_ACTIONS))
        chex.assert_shape(ts.observation.proc_event, (C.N_HOSTS,))
        chex.assert_type(ts.reward, jnp.float32)
        assert int(ts.step_type) == FIRST
        state2, ts2 = self.variant(env.step)(state, SLEEP, NO_MSG, jax.random.key(1))
        assert _shapes(state2) == _shapes(state)
        assert int(ts2.step_type) == MID and int(state2.t) == 1
        chex.assert_trees_all_equal_shapes_and_dtypes(ts.observation, ts2.observation)

    def test_one_compile_for_all_topologies(self):
        env = CC4Env()
        reset = jax.jit(env.reset)

        @jax.jit
        @chex.assert_max_traces(n=1)
        def step(state, actions, key):
            return env.step(state, actions, NO_MSG, key)

        for seed in range(6):
            state, ts = reset(jax.random.key(seed))
            actions = jax.random.randint(jax.random.key(100 + seed), (5,), 0, A.MAX_ACTIONS)
            for i in range(3):
                state, ts = step(state, actions, jax.random.key(i))
        chex.clear_trace_counter()


def test_bad_shapes_give_clear_errors():
    env = CC4Env()
    state, _ = env.reset(jax.random.key(0))
    with pytest.raises(ValueError, match="`actions` must have shape"):
        env.step(state, jnp.zeros(4, jnp.int32), NO_MSG, jax.random.key(0))
    with pytest.raises(ValueError, match="`messages` must have shape"):
        env.step(state, SLEEP, jnp.zeros((5, 7), bool), jax.random.key(0))
    with pytest.raises(TypeError, match="`actions` must have dtype"):
        env.step(state, jnp.zeros(5, jnp.float32), NO_MSG, jax.random.key(0))


def test_out_of_range_and_masked_actions_execute_sleep():
    env = CC4Env()
    state, ts = env.reset(jax.random.key(3))
    mask = np.asarray(ts.observation.action_mask)
    masked = int(np.where(~mask[0])[0][0])  # an absent host slot or padding
    actions = jnp.array([masked, -7, 10_000, A.SLEEP_INDEX[3], A.SLEEP_INDEX[4]], jnp.int32)
    s2, ts2 = jax.jit(env.step)(state, actions, NO_MSG, jax.random.key(1))
    np.testing.assert_array_equal(ts2.extras.invalid_actions, [True, True, True, False, False])
    np.testing.assert_array_equal(ts2.extras.blue_exec_verb, [C.B_SLEEP] * 5)
    assert np.isfinite(float(ts2.reward))


def test_episode_length_and_step_types():
    env = CC4Env()
    state, ts = env.reset(jax.random.key(0))

    def body(c, k):
        s, _ = c
        s, ts = env.step(s, SLEEP, NO_MSG, k)
        return (s, ts), (ts.step_type, ts.discount)

    (_, last), (types, disc) = jax.jit(lambda s, ts: jax.lax.scan(body, (s, ts), jax.random.split(jax.random.key(1), 499)))(state, ts)
    types = np.asarray(types)
    assert (types[:-1] == MID).all() and types[-1] == LAST
    assert np.asarray(disc)[-1] == 0.0 and (np.asarray(disc)[:-1] == 1.0).all()


def test_vec_env_vmaps_steps_and_auto_resets():
    vec = VecCC4(CC4Env(), n_envs=3)
    states, ts = vec.reset(jax.random.key(0))
    states = states.replace(t=jnp.array([497, 498, 10], jnp.int32))
    step = jax.jit(vec.step)
    s1, ts1 = step(states, jnp.tile(SLEEP, (3, 1)), jnp.zeros((3, 5, 8), bool), jax.random.key(1))
    chex.assert_shape(ts1.reward, (3,))
    # VecCC4 is a vmap of the step over environments, each with its own topology
    assert len({int(x) for x in states.topo.host_exists.sum(1)}) > 1
    np.testing.assert_array_equal(ts1.step_type, [MID, LAST, MID])
    np.testing.assert_array_equal(s1.t, [498, 0, 11])
    assert int(ts1.observation.t[1]) == 0  # observation of the fresh episode
    assert int(s1.red.active[1].sum()) == 1 and int(s1.red.sess_alive[1].sum()) == 1  # a fresh red team
